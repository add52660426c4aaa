//! The study of the stored fits (INTERFACE.md "The service"): `GET /api/study.csv` (the
//! done fits that carry the four process factors, as `warpfit regress --fits DIR` reads
//! them), `GET /api/model` (`warpfit regress` of it), `GET /api/table` and `POST /api/table`
//! (`warpfit table` at the studied settings or on a posted grid). The model, the table and
//! the study are computed once per change of the stored fits (the index's generation) and
//! kept in the index's cache, so a page view costs one lookup; `Cache-Status` says which.

use std::path::{Path, PathBuf};

use axum::body::Bytes;
use axum::extract::State;
use axum::http::StatusCode;
use axum::response::Response;

use super::files::{file_response, with_cache_status};
use super::jobs::client_message;
use super::query::Params;
use super::state::{blocking, ApiError, Shared};
use super::store::{ListFilter, Status, Store};
use crate::error::one_line;
use crate::model::fitfile::FitFile;

/// The most rows of a posted grid.
pub const MAX_GRID_ROWS: usize = 10_000;

/// The stored done fits (filtered) that carry the four process factors, as a study
/// (`warpfit regress --fits DIR` on them), with the number of fits.
pub fn stored_study(
    store: &Store,
    filter: &ListFilter,
) -> Result<(crate::produce::regression::Study, usize), ApiError> {
    let jobs = store.list_all(&ListFilter {
        status: Some(Status::Done),
        ..filter.clone()
    })?;
    let dir = tempfile::tempdir_in(store.folder("tmp")).map_err(ApiError::internal)?;
    let mut n = 0;
    for job in &jobs {
        let Some(rel) = &job.fit_file else { continue };
        let path = store.path(rel);
        let Ok(fit) = FitFile::read(&path) else {
            continue;
        };
        if crate::produce::regression::study::setting_of_fit(&fit).is_err() {
            continue;
        }
        let link = dir.path().join(format!("{}.json", job.id));
        if std::fs::hard_link(&path, &link).is_err() {
            std::fs::copy(&path, &link).map_err(|e| ApiError::internal(format!("{rel}: {e}")))?;
        }
        n += 1;
    }
    if n == 0 {
        return Err(ApiError::new(
            StatusCode::CONFLICT,
            "no stored fit carries the process factors material, binder_entry_pct, orientation_deg and scale (post them as 'factors' with the scan)",
        ));
    }
    let shown = format!("the {n} stored fits");
    let mut study = crate::produce::regression::Study::from_fit_dir(dir.path()).map_err(|e| {
        ApiError::new(
            StatusCode::CONFLICT,
            client_message(
                &one_line(&e),
                &[(dir.path().display().to_string(), shown.clone())],
            ),
        )
    })?;
    study.source = PathBuf::from(shown);
    Ok((study, n))
}

/// A body from the index's cache at the current generation, or computed and stored:
/// (body, hit).
fn cached(
    store: &Store,
    key: &str,
    compute: impl FnOnce() -> Result<Vec<u8>, ApiError>,
) -> Result<(Vec<u8>, bool), ApiError> {
    // read before computing: a fit recorded meanwhile makes the stored entry stale at once
    let generation = store.index().generation()?;
    if let Some(body) = store.index().cache_get(key, generation)? {
        return Ok((body, true));
    }
    let body = compute()?;
    store.index().cache_put(key, generation, &body)?;
    Ok((body, false))
}

/// The study CSV of the stored fits (cached): (CSV, hit).
pub fn study_csv(store: &Store, filter: &ListFilter) -> Result<(Vec<u8>, bool), ApiError> {
    cached(store, &format!("study|{}", filter.key()), || {
        let (study, _) = stored_study(store, filter)?;
        study.to_csv().map_err(ApiError::internal)
    })
}

/// `warpfit regress` of the stored study as MODEL.json (cached): (JSON, hit).
pub fn model_json(store: &Store, filter: &ListFilter) -> Result<(Vec<u8>, bool), ApiError> {
    cached(store, &format!("model|{}", filter.key()), || {
        let (study, _) = stored_study(store, filter)?;
        let model = crate::produce::regression::regress(&study).map_err(|e| {
            ApiError::new(
                StatusCode::UNPROCESSABLE_ENTITY,
                format!("regression on the stored study: {}", one_line(&e)),
            )
        })?;
        serde_json::to_vec_pretty(&model).map_err(ApiError::internal)
    })
}

/// The model of the stored study (through the cache).
pub fn stored_model(
    store: &Store,
    filter: &ListFilter,
) -> Result<crate::produce::regression::ModelFile, ApiError> {
    let (json, _) = model_json(store, filter)?;
    serde_json::from_slice(&json).map_err(|e| ApiError::internal(format!("the cached model: {e}")))
}

/// `warpfit table` of the model on a grid CSV.
fn table_on(
    model: &crate::produce::regression::ModelFile,
    grid: &[u8],
    grid_name: &str,
) -> Result<Vec<u8>, ApiError> {
    use crate::produce::regression::table::{build_table, parse_grid, TableOptions};
    let grid_path = Path::new(grid_name);
    let rows =
        parse_grid(grid_path, grid).map_err(|e| ApiError::bad_field("grid", one_line(&e)))?;
    if rows.len() > MAX_GRID_ROWS {
        return Err(ApiError::bad_field(
            "grid",
            format!(
                "{grid_name}: {} rows, more than this server's {MAX_GRID_ROWS}",
                rows.len()
            ),
        ));
    }
    build_table(model, &rows, grid_path, &TableOptions::default())
        .map(|t| t.csv)
        .map_err(|e| ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, one_line(&e)))
}

/// `warpfit table` at the studied settings (cached): (CSV, hit).
pub fn table_csv(store: &Store, filter: &ListFilter) -> Result<(Vec<u8>, bool), ApiError> {
    cached(store, &format!("table|{}", filter.key()), || {
        let model = stored_model(store, filter)?;
        let (study, _) = stored_study(store, filter)?;
        table_on(&model, &study_grid(&study), "the stored settings")
    })
}

/// The distinct settings of a study as a grid CSV (the grid of `GET /api/table`).
pub fn study_grid(study: &crate::produce::regression::Study) -> Vec<u8> {
    let mut seen: Vec<String> = Vec::new();
    let mut out = String::from("material,binder_entry_pct,orientation_deg,scale\n");
    for r in &study.rows {
        let s = &r.setting;
        let line = format!(
            "{},{},{},{}\n",
            csv_cell(&s.material),
            s.binder_entry_pct,
            s.orientation_deg,
            s.scale
        );
        if !seen.contains(&line) {
            seen.push(line.clone());
            out.push_str(&line);
        }
    }
    out.into_bytes()
}

fn csv_cell(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn filter_of(mut params: Params) -> Result<ListFilter, ApiError> {
    let f = params.filter()?;
    params.finish()?;
    Ok(f)
}

/// A body of the stored study through the cache: (bytes, hit).
type CachedBody = fn(&Store, &ListFilter) -> Result<(Vec<u8>, bool), ApiError>;

/// A cached file of the stored study: the filter from the query, `compute` off the async
/// threads, and `Cache-Status`.
async fn cached_file(
    s: Shared,
    params: Params,
    compute: CachedBody,
    content_type: &'static str,
    name: &str,
) -> Result<Response, ApiError> {
    let filter = filter_of(params)?;
    let store = s.store.clone();
    let (bytes, hit) = blocking(move || compute(&store, &filter)).await?;
    Ok(with_cache_status(
        file_response(bytes, content_type, name.into()),
        hit,
        !hit,
    ))
}

/// `GET /api/study.csv`.
pub async fn get_study(State(s): State<Shared>, params: Params) -> Result<Response, ApiError> {
    cached_file(s, params, study_csv, "text/csv", "study.csv").await
}

/// `GET /api/model`.
pub async fn get_model(State(s): State<Shared>, params: Params) -> Result<Response, ApiError> {
    cached_file(s, params, model_json, "application/json", "model.json").await
}

/// `GET /api/table`.
pub async fn get_table(State(s): State<Shared>, params: Params) -> Result<Response, ApiError> {
    cached_file(s, params, table_csv, "text/csv", "table.csv").await
}

/// `POST /api/table` (body: a grid CSV).
pub async fn post_table(
    State(s): State<Shared>,
    params: Params,
    body: Bytes,
) -> Result<Response, ApiError> {
    let filter = filter_of(params)?;
    let store = s.store.clone();
    let csv = blocking(move || {
        let model = stored_model(&store, &filter)?;
        table_on(&model, &body, "the posted grid")
    })
    .await?;
    Ok(file_response(csv, "text/csv", "table.csv".into()))
}
