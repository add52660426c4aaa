//! The HTML every page of the service shares: escaping and the page around a body (the
//! style sheet and the navigation line). Below the pages ([`super::web`], [`super::auth`]).

use axum::response::Html;

/// Escapes text for HTML content and attribute values.
pub fn esc(s: &str) -> String {
    let mut out = String::with_capacity(s.len());
    for c in s.chars() {
        match c {
            '&' => out.push_str("&amp;"),
            '<' => out.push_str("&lt;"),
            '>' => out.push_str("&gt;"),
            '"' => out.push_str("&quot;"),
            '\'' => out.push_str("&#39;"),
            _ => out.push(c),
        }
    }
    out
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;color:#222}table{border-collapse:collapse;margin:.5em 0}\
td,th{border:1px solid #ccc;padding:.25em .5em;text-align:left;vertical-align:top}th{background:#f3f3f3}\
td.num{text-align:right;font-variant-numeric:tabular-nums}.failed{color:#b00}.done{color:#070}\
img{max-width:100%;border:1px solid #ddd;margin:.3em 0}form{margin:.5em 0}code{background:#f6f6f6}\
.view3d{max-width:1000px}.view3d-canvas{position:relative;border:1px solid #ddd}.view3d-canvas canvas{display:block;width:100%;cursor:crosshair}.view3d-tools{margin:.3em 0}.view3d-tools button{margin:0 .1em}.view3d-range{width:6em}.view3d-labels{position:absolute;left:0;top:0;pointer-events:none}.view3d-label{position:absolute;font-size:12px;background:rgba(255,255,255,.8);padding:0 .2em;white-space:nowrap}.view3d-colourbar{margin:.3em 0;font-variant-numeric:tabular-nums}.view3d-ramp{vertical-align:middle;width:256px;height:14px}.view3d-swatch{display:inline-block;width:1em;height:1em;vertical-align:middle}.view3d-pick{font-variant-numeric:tabular-nums;min-height:1.4em}";

/// A whole page around `body`.
pub fn page(title: &str, body: &str) -> Html<String> {
    Html(format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><style>{STYLE}</style></head>\n<body>\n<p><a href=\"/\">fits</a> · <a href=\"/study\">study table</a> · <a href=\"/login\">log in</a></p>\n{body}\n</body></html>\n",
        esc(title)
    ))
}
