//! The web page: plain server-rendered HTML; the one script is the fit page's 3D view
//! (`/static/view.js`, [`super::viewer`]).
//!
//! - `/` — the list of fits (date, part, status, effects, parameters ± standard errors, RMS
//!   in mm), filterable by part, material and date, a page at a time (`limit`, `offset`),
//!   and a form to post a scan (`POST /fits`, then the fit's page); with a token, the form
//!   asks for the login first (`/login`, a cookie);
//! - `/fits/{id}` — one fit: its parameters, factors, scans, the deviation colour maps, the
//!   profile and residual plots, and links to the fit file and the compensated STL;
//! - `/study` — the parameter table of the study (`warpfit table` of `warpfit regress` on the
//!   stored fits that carry process factors), at the studied settings, with 90 % intervals.

use axum::extract::{Path as UrlPath, Request, State};
use axum::http::{HeaderMap, StatusCode};
use axum::response::{Html, IntoResponse, Redirect, Response};

use super::fits::{find_job, progress_of};
use super::html::{esc, page};
use super::query::Params;
use super::state::{blocking, ApiError, AppState, Shared};
use super::store::{iso_utc, FitSummary, JobRecord, ListFilter, Page, Status};
use super::study::table_csv;
use crate::produce::regression::table::format_sig;

fn error_page(status: StatusCode, message: &str) -> Response {
    (
        status,
        page(
            "warpfit",
            &format!(
                "<h1>{}</h1><p class=\"failed\">{}</p>",
                status,
                esc(message)
            ),
        ),
    )
        .into_response()
}

/// `v ± se` as metrology writes it: the standard error to two significant digits, the value
/// to the same decimal place (`0.42040 ± 0.00088`). A zero or non-finite error falls back to
/// six significant digits for both.
fn with_error(v: f64, se: f64) -> String {
    if !(se.is_finite() && se > 0.0 && v.is_finite()) {
        return format!("{} ± {}", format_sig(v), format_sig(se));
    }
    let decimals = (1 - se.log10().floor() as i32).clamp(0, 15) as usize;
    format!("{v:.decimals$} ± {se:.decimals$}")
}

/// `v ± se unit` of every parameter of a summary, one per line.
fn params_html(summary: &FitSummary) -> String {
    let mut out = String::new();
    for e in &summary.effects {
        let name = e.get("effect").and_then(|v| v.as_str()).unwrap_or("?");
        out.push_str(&format!("<b>{}</b>", esc(name)));
        if let Some(params) = e.get("params").and_then(|v| v.as_object()) {
            let specs = crate::model::effects::effect_by_name(name)
                .map(|e| e.params())
                .unwrap_or(&[]);
            // in the order of EFFECTS.md (the summary's maps are sorted by name)
            let mut names: Vec<&str> = specs.iter().map(|s| s.name).collect();
            for k in params.keys() {
                if !names.contains(&k.as_str()) {
                    names.push(k);
                }
            }
            for k in names {
                let Some(v) = params.get(k) else { continue };
                let se = e
                    .get("std_error")
                    .and_then(|s| s.get(k))
                    .and_then(|v| v.as_f64());
                let unit = specs.iter().find(|s| s.name == k).map_or("", |s| s.unit);
                let text = match (v.as_f64(), se) {
                    (Some(v), Some(se)) => with_error(v, se),
                    (Some(v), None) => format_sig(v),
                    (None, _) => "null".into(),
                };
                out.push_str(&format!("<br>{} = {} {}", esc(k), esc(&text), esc(unit)));
            }
        }
        out.push_str("<br>");
    }
    out
}

fn status_html(s: &AppState, job: &JobRecord) -> String {
    match job.status {
        Status::Running => format!("running {:.0} %", 100.0 * progress_of(&s.jobs, job)),
        st => format!("<span class=\"{0}\">{0}</span>", st.as_str()),
    }
}

/// The query of `/` as typed into the filter form, for the page links.
fn list_query(filter: &ListFilter, since: &str, page: Page) -> String {
    let mut pairs: Vec<(&str, String)> = Vec::new();
    if let Some(p) = &filter.part {
        pairs.push(("part", p.clone()));
    }
    if let Some(m) = &filter.material {
        pairs.push(("material", m.clone()));
    }
    if !since.is_empty() {
        pairs.push(("since", since.to_string()));
    }
    if page.limit != Page::default().limit {
        pairs.push(("limit", page.limit.to_string()));
    }
    pairs.push(("offset", page.offset.to_string()));
    serde_urlencoded::to_string(&pairs).unwrap_or_default()
}

/// The upload form, or the login when the server has a token and the browser has not
/// logged in.
fn post_form(s: &Shared, headers: &HeaderMap) -> String {
    if !super::auth::allowed(s, headers) {
        return format!(
            "<h2>Post a scan</h2>\n<p>This server needs its token to post a scan: log in first.</p>{}",
            super::auth::login_form("/")
        );
    }
    format!(
        "<h2>Post a scan</h2>\n<form method=\"post\" action=\"/fits\" enctype=\"multipart/form-data\" id=\"post\">\
CAD (STL) <input type=\"file\" name=\"cad\"> or reference part <select name=\"part\"><option value=\"\"></option>{}</select><br>\
scan <input type=\"file\" name=\"scan\"> effects <input name=\"effects\" value=\"curling\"> factors <input name=\"factors\" placeholder=\"material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=1\" size=\"50\"> face on the table <input name=\"rest\" placeholder=\"-z\" size=\"6\" title=\"the CAD face each scan lay on (-x, +x, -y, +y, -z, +z), where a symmetric part ties\"> <button>fit</button></form>\n<p>API: <code>curl -F part=tensile-bar -F scan=@SCAN.ply -F effects=curling http://HOST/api/fits</code>, then <code>GET /api/fits/ID</code>.</p>\n",
        crate::model::parts::PART_NAMES
            .iter()
            .map(|p| format!("<option>{p}</option>"))
            .collect::<String>()
    )
}

fn fit_row(s: &AppState, job: &JobRecord) -> String {
    let params = job.summary.as_ref().map(params_html).unwrap_or_default();
    let rms = job
        .summary
        .as_ref()
        .and_then(|s| s.rms)
        .map(|r| format!("{r:.4}"))
        .unwrap_or_default();
    let factors: Vec<String> = job
        .factors
        .iter()
        .map(|(k, v)| format!("{}={}", esc(k), esc(&v.to_string().replace('"', ""))))
        .collect();
    format!(
        "<tr><td><a class=\"fit\" href=\"/fits/{id}\">{date}</a></td><td>{part}</td><td>{status}</td><td>{effects}</td><td>{params}</td><td class=\"num\">{rms}</td><td>{factors}</td></tr>\n",
        id = esc(&job.id),
        date = esc(&iso_utc(job.created)),
        part = esc(&job.part),
        status = status_html(s, job),
        effects = esc(&job.effects.join(", ")),
        factors = factors.join("<br>"),
    )
}

/// `GET /`: a page of the list of fits.
pub async fn index(State(s): State<Shared>, headers: HeaderMap, mut params: Params) -> Response {
    let parsed = (|| {
        let since = params.text("since")?.unwrap_or_default();
        let filter = params.filter()?;
        let page = params.page()?;
        Ok::<_, ApiError>((since, filter, page))
    })();
    let (since, filter, at) = match parsed.and_then(|p| params.finish().map(|_| p)) {
        Ok(p) => p,
        Err(e) => return error_page(e.status, &e.message),
    };
    let store = s.store.clone();
    let f2 = filter.clone();
    let listed = match blocking(move || Ok(store.list(&f2, at)?)).await {
        Ok(l) => l,
        Err(e) => return error_page(e.status, &e.message),
    };
    let v = |o: &Option<String>| esc(o.as_deref().unwrap_or(""));
    let mut body = format!(
        "<h1>warpfit: fits</h1>\n<form method=\"get\" action=\"/\">part <input name=\"part\" value=\"{}\"> material <input name=\"material\" value=\"{}\"> since <input name=\"since\" placeholder=\"YYYY-MM-DD\" value=\"{}\"> <button>filter</button></form>\n",
        v(&filter.part),
        v(&filter.material),
        esc(&since)
    );
    let (first, last) = (at.offset + 1, at.offset + listed.jobs.len());
    body.push_str(&format!(
        "<p id=\"count\">{} fits{}.</p>\n",
        listed.total,
        if listed.jobs.is_empty() {
            String::new()
        } else {
            format!("; {first} to {last} shown")
        }
    ));
    body.push_str("<table id=\"fits\"><tr><th>date (UTC)</th><th>part</th><th>status</th><th>effects</th><th>parameters ± standard error</th><th>RMS (mm)</th><th>factors</th></tr>\n");
    for job in &listed.jobs {
        body.push_str(&fit_row(&s, job));
    }
    body.push_str("</table>\n<p>");
    if at.offset > 0 {
        let prev = Page {
            offset: at.offset.saturating_sub(at.limit),
            ..at
        };
        body.push_str(&format!(
            "<a id=\"newer\" href=\"/?{}\">newer</a> ",
            esc(&list_query(&filter, &since, prev))
        ));
    }
    if last < listed.total {
        let next = Page { offset: last, ..at };
        body.push_str(&format!(
            "<a id=\"older\" href=\"/?{}\">older</a>",
            esc(&list_query(&filter, &since, next))
        ));
    }
    body.push_str("</p>\n");
    body.push_str(&post_form(&s, &headers));
    page("warpfit: fits", &body).into_response()
}

/// `POST /fits`: the upload form; on success to the fit's page.
pub async fn post_fit_form(State(s): State<Shared>, req: Request) -> Response {
    match super::upload::receive(&s, req).await {
        Ok(job) => Redirect::to(&format!("/fits/{}", job.id)).into_response(),
        Err(e) => error_page(e.status, &e.message),
    }
}

/// `GET /fits/{id}`: one fit.
pub async fn fit_page(State(s): State<Shared>, UrlPath(id): UrlPath<String>) -> Response {
    let store = s.store.clone();
    let job = match blocking(move || find_job(&store, &id)).await {
        Ok(j) => j,
        Err(e) => return error_page(e.status, &e.message),
    };
    let mut body = format!(
        "<h1>Fit of {} <small>({})</small></h1>\n",
        esc(&job.part),
        esc(&job.id)
    );
    let refresh = matches!(job.status, Status::Queued | Status::Running);
    body.push_str(&format!(
        "<table><tr><th>status</th><td id=\"status\">{}</td></tr><tr><th>CAD</th><td>{}</td></tr><tr><th>scans</th><td>{}</td></tr><tr><th>effects</th><td>{}</td></tr><tr><th>posted</th><td>{}</td></tr>",
        status_html(&s, &job),
        esc(&job.cad_name),
        job.scans
            .iter()
            .map(|sc| format!("{} ({} points)", esc(&sc.name), sc.points))
            .collect::<Vec<_>>()
            .join("<br>"),
        esc(&job.effects.join(", ")),
        esc(&iso_utc(job.created))
    ));
    for (k, v) in &job.factors {
        body.push_str(&format!(
            "<tr><th>{}</th><td>{}</td></tr>",
            esc(k),
            esc(&v.to_string().replace('"', ""))
        ));
    }
    body.push_str("</table>\n");
    if let Some(err) = &job.error {
        body.push_str(&format!("<p class=\"failed\">{}</p>\n", esc(err)));
    }
    if let Some(sum) = &job.summary {
        body.push_str(&format!(
            "<h2>Parameters</h2><p>{}</p><p>RMS against the fitted warpage {} mm (after rigid registration only: {} mm); {} of {} points inliers.</p>\n",
            params_html(sum),
            sum.rms.map(|r| format!("{r:.4}")).unwrap_or_default(),
            sum.rms_before.map(|r| format!("{r:.4}")).unwrap_or_default(),
            sum.n_inliers.unwrap_or(0),
            sum.n_points.unwrap_or(0)
        ));
        body.push_str(&format!(
            "<p><a href=\"/api/fits/{id}/fit.json\">fit file</a> · <a href=\"/api/fits/{id}/compensated.stl\">compensated STL</a> · <a href=\"/api/fits/{id}\">JSON</a></p>\n",
            id = esc(&job.id)
        ));
        body.push_str(&format!(
            "<h2>3D view</h2><div class=\"view3d\" id=\"view3d\" data-scene=\"/api/fits/{}/view.bin\">loading the 3D view…</div><script src=\"/static/view.js\"></script>\n",
            esc(&job.id)
        ));
        let captions = [
            (
                "deviation",
                "Deviation colour maps: top and side, before and after the fit (mm)",
            ),
            (
                "profile",
                "Deviation along X with the fitted effects' curve",
            ),
            ("histogram", "Residuals with the fit's Gaussian"),
        ];
        for (kind, caption) in captions {
            if job.plots.iter().any(|p| p == kind) {
                body.push_str(&format!(
                    "<h3>{caption}</h3><img class=\"plot\" id=\"{kind}\" alt=\"{kind} plot\" src=\"/api/fits/{}/{kind}.png\">\n",
                    esc(&job.id)
                ));
            }
        }
    }
    let mut html = page(&format!("warpfit: fit of {}", job.part), &body).0;
    if refresh {
        html = html.replacen(
            "<meta charset=\"utf-8\">",
            "<meta charset=\"utf-8\"><meta http-equiv=\"refresh\" content=\"3\">",
            1,
        );
    }
    Html(html).into_response()
}

/// `GET /study`: the parameter table of the stored study.
pub async fn study_page(State(s): State<Shared>, mut params: Params) -> Response {
    let filter = match params.filter().and_then(|f| params.finish().map(|_| f)) {
        Ok(f) => f,
        Err(e) => return error_page(e.status, &e.message),
    };
    let store = s.store.clone();
    let table = blocking(move || table_csv(&store, &filter)).await;
    let mut body = String::from("<h1>Parameter table of the study</h1>\n<p>Each parameter regressed on the process factors over the stored fits that carry them (<code>warpfit regress</code>), predicted at the studied settings with its 90 % prediction interval (<code>warpfit table</code>). <a href=\"/api/table\">CSV</a> · <a href=\"/api/model\">model</a> · <a href=\"/api/study.csv\">study</a>.</p>\n");
    match table {
        Ok(t) => {
            let mut reader = csv::ReaderBuilder::new()
                .has_headers(false)
                .from_reader(t.0.as_slice());
            body.push_str("<table id=\"table\">");
            for (i, rec) in reader.records().flatten().enumerate() {
                let cell = if i == 0 { "th" } else { "td" };
                body.push_str("<tr>");
                for c in rec.iter() {
                    body.push_str(&format!("<{cell}>{}</{cell}>", esc(c)));
                }
                body.push_str("</tr>\n");
            }
            body.push_str("</table>\n");
        }
        Err(e) => body.push_str(&format!("<p class=\"failed\">{}</p>\n", esc(&e.message))),
    }
    page("warpfit: study table", &body).into_response()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn values_carry_the_decimals_of_their_two_digit_error() {
        assert_eq!(with_error(0.4204, 0.000881879), "0.42040 ± 0.00088");
        assert_eq!(with_error(27.5431, 0.0746751), "27.543 ± 0.075");
        assert_eq!(with_error(0.0033516, 1.7e-6), "0.0033516 ± 0.0000017");
        assert_eq!(with_error(1234.4, 25.0), "1234 ± 25");
        assert_eq!(with_error(0.25, 0.0), "0.25 ± 0");
    }

    #[test]
    fn html_is_escaped() {
        assert_eq!(
            esc("<a href=\"x\">'&'</a>"),
            "&lt;a href=&quot;x&quot;&gt;&#39;&amp;&#39;&lt;/a&gt;"
        );
    }
}
