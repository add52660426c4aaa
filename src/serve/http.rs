//! The HTTP API (axum 0.8, INTERFACE.md "The service"): the router and the request log, above
//! the handlers (the state and the error answer they share are [`super::state`]). The routes live by resource:
//!
//! | request | answer | module |
//! |---|---|---|
//! | `POST /api/fits` (multipart: `cad` STL file or `part` name, `scan` file — repeat for more views —, `effects`, optional `factors`) | `202 {"id", "status": "queued"}` | [`super::upload`] |
//! | `GET /api/fits/{id}` | status, progress 0…1, the fit when done, the error when failed; `404` unknown | [`super::fits`] |
//! | `GET /api/fits[?part=&material=&since=&status=&limit=&offset=]` | a page of the list (default 100), newest first, without `fit`; `X-Total-Count` | [`super::fits`] |
//! | `DELETE /api/fits/{id}` (token) | `204`; `409` while it runs | [`super::fits`] |
//! | `GET /api/fits/{id}/fit.json`, `…/{deviation,profile,histogram}.png` | the fit file as `warpfit fit` writes it, its plots | [`super::files`] |
//! | `GET /api/fits/{id}/deviations.ply` | the deviation cloud of every point the fit used, as `warpfit fit --deviations` writes it; `404` unknown | [`super::files`] |
//! | `GET /api/fits/{id}/view.bin` | the scene of the fit page's 3D view (`plot::view`: at most 300,000 points, the nominal CAD, the fitted part, the regions); `404` unknown | [`super::files`] |
//! | `GET /api/fits/{id}/compensated.stl[?method=&tolerance=&factor=]` (token) | `warpfit compensate` of the fit, cached | [`super::files`] |
//! | `GET /api/study.csv`; `GET /api/model`, `GET /api/table` / `POST /api/table` (token) | the stored fits with process factors as a study; `warpfit regress` and `table` of it, cached per change of the stored fits | [`super::study`] |
//! | `POST /api/recipes` (token; multipart: `cad` STL file, `factors`, optional `regions` JSON or `auto`, optional `scale`) | `200 {"id", "recipe", "regions", "extrapolated", "warnings", "recipe_url", "compensated_url"}`: `warpfit recipe` on the stored fits' model, then `warpfit compensate` of it | [`super::recipes`] |
//! | `GET /api/recipes/{id}/{recipe.json,compensated.stl}` (token) | the recipe as `warpfit recipe` writes it, the compensated STL; `404` unknown or evicted | [`super::recipes`] |
//! | `GET /api/openapi.json` | the OpenAPI 3 document of every route here | [`super::openapi`] |
//! | `GET /static/view.js` | the fit page's 3D view (three.js), embedded | [`super::viewer`] |
//! | `GET /healthz` | `200 {"status": "ok", …}` while the store answers, else `503` | [`super::ops`] |
//! | `GET /login`, `POST /login`, `POST /logout` | the page's login with the token (a cookie) | [`super::auth`] |
//! | `GET /static/style.css` | the pages' style sheet | [`super::secure`] |
//!
//! Errors are `{"error": MESSAGE}` (and `"field"` when one query parameter or form field is
//! at fault), one line, with the message the CLI gives for the same input (file paths of the
//! store replaced by the uploaded names). Every request is logged on standard error: method,
//! path, status, time. Every answer carries the security headers of [`super::secure`].

use std::time::Instant;

use axum::extract::{DefaultBodyLimit, Request};
use axum::middleware::{self, Next};
use axum::response::Response;
use axum::routing::{get, post};
use axum::Router;

use super::state::{ApiError, Shared};
use super::{auth, files, fits, openapi, ops, recipes, secure, study, upload, viewer, web};

/// The router with every route of the API and the web page.
pub fn router(state: Shared) -> Router {
    let limit = usize::try_from(state.budget.max_upload).unwrap_or(usize::MAX);
    Router::new()
        .route("/", get(web::index))
        .route("/fits", post(web::post_fit_form))
        .route("/fits/{id}", get(web::fit_page))
        .route("/study", get(web::study_page))
        .route("/static/style.css", get(secure::style))
        .route("/static/view.js", get(viewer::script))
        .route("/login", get(auth::login_page).post(auth::login))
        .route("/logout", post(auth::logout))
        .route("/healthz", get(ops::healthz))
        .route("/api/openapi.json", get(openapi::document))
        .route("/api/fits", get(fits::list_fits).post(upload::post_fit))
        .route(
            "/api/fits/{id}",
            get(fits::get_fit).delete(fits::delete_fit),
        )
        .route("/api/fits/{id}/{file}", get(files::get_fit_file))
        .route("/api/study.csv", get(study::get_study))
        .route("/api/model", get(study::get_model))
        .route("/api/table", get(study::get_table).post(study::post_table))
        .route("/api/recipes", post(recipes::post_recipe))
        .route("/api/recipes/{id}/{file}", get(recipes::get_recipe_file))
        .fallback(|| async { ApiError::not_found("no such page") })
        .layer(DefaultBodyLimit::max(limit))
        .layer(middleware::from_fn_with_state(state.clone(), auth::guard))
        .layer(middleware::from_fn(secure::headers))
        .layer(middleware::from_fn(log_request))
        .with_state(state)
}

/// One info event per request (`warpfit serve: METHOD PATH STATUS TIME` on the binary's
/// standard error).
async fn log_request(req: Request, next: Next) -> Response {
    let start = Instant::now();
    let method = req.method().clone();
    let path = clip_path(req.uri().path());
    let r = next.run(req).await;
    let status = r.status().as_u16();
    let ms = start.elapsed().as_secs_f64() * 1e3;
    tracing::info!(
        %method,
        path = %path,
        status,
        ms,
        "{method} {path} {status} {ms:.1} ms"
    );
    r
}

fn clip_path(p: &str) -> String {
    p.chars()
        .take(200)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}
