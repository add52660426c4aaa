//! The HTML every page of the service shares: escaping and the page around a body (the link to
//! the style sheet [`super::secure`] serves, and the navigation line). Below the pages ([`super::web`], [`super::auth`]).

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

/// A whole page around `body`.
pub fn page(title: &str, body: &str) -> Html<String> {
    Html(format!(
        "<!DOCTYPE html>\n<html lang=\"en\"><head><meta charset=\"utf-8\"><title>{}</title><link rel=\"stylesheet\" href=\"/static/style.css\"></head>\n<body>\n<p><a href=\"/\">fits</a> · <a href=\"/study\">study table</a> · <a href=\"/login\">log in</a></p>\n{body}\n</body></html>\n",
        esc(title)
    ))
}
