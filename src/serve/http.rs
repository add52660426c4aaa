//! The HTTP API (axum 0.8, INTERFACE.md "The service"):
//!
//! | request | answer |
//! |---|---|
//! | `POST /api/fits` (multipart: `cad` STL file or `part` name, `scan` file — repeat for more views —, `effects`, optional `factors`) | `202 {"id", "status": "queued"}` |
//! | `GET /api/fits/{id}` | status, progress 0…1, the fit when done, the error when failed; `404` unknown |
//! | `GET /api/fits[?part=&material=&since=&status=]` | the list, newest first, without `fit` |
//! | `GET /api/fits/{id}/fit.json` | the fit file as `warpfit fit` writes it |
//! | `GET /api/fits/{id}/{deviation,profile,histogram}.png` | its plots |
//! | `GET /api/fits/{id}/compensated.stl[?method=&tolerance=&factor=]` | `warpfit compensate` of the fit |
//! | `GET /api/study.csv`, `GET /api/model` | the stored fits with process factors as a study, and `warpfit regress` of it |
//! | `GET /api/table` / `POST /api/table` (body: grid CSV) | `warpfit table` on the stored study, at its own settings or on the posted grid |
//!
//! Errors are `{"error": MESSAGE}`, one line, with the message the CLI gives for the same
//! input (file paths of the store replaced by the uploaded names). With a token, any request
//! other than GET/HEAD needs `Authorization: Bearer TOKEN` (`401`). Uploads over the limit get
//! `413` — by `Content-Length` before a byte is read, or while streaming.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use axum::body::Bytes;
use axum::extract::{
    DefaultBodyLimit, FromRequest, Multipart, Path as UrlPath, Query, Request, State,
};
use axum::http::{header, HeaderMap, Method, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use axum::{Json, Router};
use indexmap::IndexMap;
use serde::{Deserialize, Serialize};

use super::jobs::{client_message, one_line, Jobs, PLOT_KINDS};
use super::store::{
    iso_utc, new_id, parse_time, valid_id, JobRecord, ListFilter, NewJob, ScanRecord, Status, Store,
};
use super::web;
use crate::fitfile::FitFile;

/// What every handler shares.
pub struct AppState {
    pub store: Arc<Store>,
    pub jobs: Jobs,
    pub token: Option<String>,
    /// Largest request body, bytes.
    pub max_upload: u64,
}

pub type Shared = Arc<AppState>;

/// An error answer: status and one line.
#[derive(Debug)]
pub struct ApiError(pub StatusCode, pub String);

impl ApiError {
    pub fn bad(msg: impl Into<String>) -> Self {
        ApiError(StatusCode::BAD_REQUEST, msg.into())
    }
    pub fn not_found(msg: impl Into<String>) -> Self {
        ApiError(StatusCode::NOT_FOUND, msg.into())
    }
    pub fn internal(msg: impl std::fmt::Display) -> Self {
        ApiError(StatusCode::INTERNAL_SERVER_ERROR, msg.to_string())
    }
}

impl IntoResponse for ApiError {
    fn into_response(self) -> Response {
        (self.0, Json(serde_json::json!({ "error": self.1 }))).into_response()
    }
}

impl From<super::store::StoreError> for ApiError {
    fn from(e: super::store::StoreError) -> Self {
        ApiError::internal(one_line(&e))
    }
}

/// Runs blocking work off the async threads; a panic there becomes a 500.
pub async fn blocking<T: Send + 'static>(
    f: impl FnOnce() -> Result<T, ApiError> + Send + 'static,
) -> Result<T, ApiError> {
    tokio::task::spawn_blocking(f)
        .await
        .unwrap_or_else(|e| Err(ApiError::internal(format!("internal error: {e}"))))
}

/// The router with every route of the API and the web page.
pub fn router(state: Shared) -> Router {
    let limit = usize::try_from(state.max_upload).unwrap_or(usize::MAX);
    Router::new()
        .route("/", get(web::index))
        .route("/fits/{id}", get(web::fit_page))
        .route("/study", get(web::study_page))
        .route("/api/fits", get(list_fits).post(post_fit))
        .route("/api/fits/{id}", get(get_fit))
        .route("/api/fits/{id}/{file}", get(get_fit_file))
        .route("/api/study.csv", get(get_study))
        .route("/api/model", get(get_model))
        .route("/api/table", get(get_table).post(post_table))
        .fallback(|| async { ApiError::not_found("no such page") })
        .layer(DefaultBodyLimit::max(limit))
        .layer(middleware::from_fn_with_state(state.clone(), auth))
        .with_state(state)
}

fn token_matches(given: &str, token: &str) -> bool {
    // compare every byte, whatever the first difference
    given.len() == token.len()
        && given
            .bytes()
            .zip(token.bytes())
            .fold(0u8, |acc, (a, b)| acc | (a ^ b))
            == 0
}

async fn auth(State(s): State<Shared>, req: Request, next: Next) -> Response {
    if let Some(token) = &s.token {
        let writes = !matches!(*req.method(), Method::GET | Method::HEAD | Method::OPTIONS);
        let ok = req
            .headers()
            .get(header::AUTHORIZATION)
            .and_then(|v| v.to_str().ok())
            .and_then(|v| v.strip_prefix("Bearer "))
            .is_some_and(|t| token_matches(t.trim(), token));
        if writes && !ok {
            let mut r = ApiError(
                StatusCode::UNAUTHORIZED,
                "this server needs 'Authorization: Bearer TOKEN' (the --token it was started with) for requests that write".into(),
            )
            .into_response();
            r.headers_mut().insert(
                header::WWW_AUTHENTICATE,
                header::HeaderValue::from_static("Bearer"),
            );
            return r;
        }
    }
    next.run(req).await
}

// ---------------------------------------------------------------- the job as JSON

/// A job as the API shows it.
#[derive(Serialize)]
pub struct JobView {
    pub id: String,
    pub status: Status,
    pub progress: f64,
    pub part: String,
    pub cad: String,
    pub effects: Vec<String>,
    pub factors: IndexMap<String, serde_json::Value>,
    pub scans: Vec<ScanRecord>,
    pub created: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub started: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finished: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<super::store::FitSummary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitFile>,
    pub links: IndexMap<String, String>,
}

/// The progress of a job: 0 queued or failed, the fit's own count while running, 1 done.
pub fn progress_of(jobs: &Jobs, job: &JobRecord) -> f64 {
    match job.status {
        Status::Queued | Status::Failed => 0.0,
        Status::Running => jobs.progress(&job.id).unwrap_or(0.0),
        Status::Done => 1.0,
    }
}

pub fn job_view(s: &AppState, job: JobRecord, fit: Option<FitFile>) -> JobView {
    let mut links = IndexMap::new();
    links.insert("self".to_string(), format!("/api/fits/{}", job.id));
    links.insert("page".to_string(), format!("/fits/{}", job.id));
    if job.status == Status::Done {
        links.insert("fit".into(), format!("/api/fits/{}/fit.json", job.id));
        for k in &job.plots {
            links.insert(k.clone(), format!("/api/fits/{}/{k}.png", job.id));
        }
        links.insert(
            "compensated".into(),
            format!("/api/fits/{}/compensated.stl", job.id),
        );
    }
    JobView {
        progress: progress_of(&s.jobs, &job),
        id: job.id,
        status: job.status,
        part: job.part,
        cad: job.cad_name,
        effects: job.effects,
        factors: job.factors,
        scans: job.scans,
        created: iso_utc(job.created),
        started: job.started.map(iso_utc),
        finished: job.finished.map(iso_utc),
        error: job.error,
        summary: job.summary,
        fit,
        links,
    }
}

/// The job `id`, or 404.
pub fn find_job(store: &Store, id: &str) -> Result<JobRecord, ApiError> {
    if !valid_id(id) {
        return Err(ApiError::not_found(format!("no fit '{}'", clip(id))));
    }
    store
        .get(id)?
        .ok_or_else(|| ApiError::not_found(format!("no fit '{id}'")))
}

fn clip(s: &str) -> String {
    s.chars()
        .take(40)
        .map(|c| if c.is_control() { '?' } else { c })
        .collect()
}

/// Reads the stored fit file of a done job.
pub fn read_fit(store: &Store, job: &JobRecord) -> Result<FitFile, ApiError> {
    let rel = job.fit_file.as_ref().ok_or_else(|| not_done(job))?;
    FitFile::read(&store.path(rel)).map_err(|e| ApiError::internal(one_line(&e)))
}

fn not_done(job: &JobRecord) -> ApiError {
    ApiError(
        StatusCode::CONFLICT,
        format!(
            "fit {} is {}: it has no fit file{}",
            job.id,
            job.status.as_str(),
            if job.status == Status::Failed {
                ""
            } else {
                " yet"
            }
        ),
    )
}

async fn get_fit(
    State(s): State<Shared>,
    UrlPath(id): UrlPath<String>,
) -> Result<Json<JobView>, ApiError> {
    let job = find_job(&s.store, &id)?;
    let fit = if job.status == Status::Done {
        Some(read_fit(&s.store, &job)?)
    } else {
        None
    };
    Ok(Json(job_view(&s, job, fit)))
}

/// Query of the list (and of the study).
#[derive(Deserialize, Default)]
pub struct ListQuery {
    pub part: Option<String>,
    pub material: Option<String>,
    pub since: Option<String>,
    pub status: Option<String>,
}

impl ListQuery {
    pub fn filter(&self) -> Result<ListFilter, ApiError> {
        let nonempty = |o: &Option<String>| o.as_ref().filter(|s| !s.trim().is_empty()).cloned();
        let since = match nonempty(&self.since) {
            Some(t) => Some(parse_time(&t).ok_or_else(|| {
                ApiError::bad(format!(
                    "since={}: not a date (YYYY-MM-DD, YYYY-MM-DDTHH:MM:SSZ or Unix seconds)",
                    clip(&t)
                ))
            })?),
            None => None,
        };
        let status = match nonempty(&self.status).as_deref() {
            None => None,
            Some("queued") => Some(Status::Queued),
            Some("running") => Some(Status::Running),
            Some("done") => Some(Status::Done),
            Some("failed") => Some(Status::Failed),
            Some(other) => {
                return Err(ApiError::bad(format!(
                    "status={}: not one of queued, running, done, failed",
                    clip(other)
                )))
            }
        };
        Ok(ListFilter {
            part: nonempty(&self.part),
            material: nonempty(&self.material),
            since,
            status,
        })
    }
}

async fn list_fits(
    State(s): State<Shared>,
    Query(q): Query<ListQuery>,
) -> Result<Json<Vec<JobView>>, ApiError> {
    let filter = q.filter()?;
    let jobs = s.store.list(&filter)?;
    Ok(Json(
        jobs.into_iter().map(|j| job_view(&s, j, None)).collect(),
    ))
}

// ---------------------------------------------------------------- submission

/// File extensions kept from an upload's name (they decide the scan format, as for the CLI).
const SCAN_EXTENSIONS: [&str; 7] = ["ply", "e57", "xyz", "txt", "csv", "asc", "stl"];
/// Largest text field (effects, factors, part), bytes.
const MAX_TEXT_FIELD: usize = 64 * 1024;

/// A file name from a client, reduced to a plain base name for display.
fn display_name(given: Option<&str>, fallback: &str) -> String {
    let base = given
        .unwrap_or("")
        .rsplit(['/', '\\'])
        .next()
        .unwrap_or("")
        .chars()
        .filter(|c| !c.is_control())
        .take(120)
        .collect::<String>();
    let base = base.trim().trim_start_matches('.').to_string();
    if base.is_empty() {
        fallback.to_string()
    } else {
        base
    }
}

fn extension_of(name: &str) -> Option<String> {
    let ext = Path::new(name).extension()?.to_str()?.to_ascii_lowercase();
    SCAN_EXTENSIONS.contains(&ext.as_str()).then_some(ext)
}

struct UploadedFile {
    tmp: tempfile::NamedTempFile,
    name: String,
    ext: String,
    bytes: u64,
}

#[derive(Default)]
struct Upload {
    cad: Option<UploadedFile>,
    part: Option<String>,
    scans: Vec<UploadedFile>,
    effects: Option<String>,
    factors: Option<String>,
}

fn too_large(max: u64) -> ApiError {
    ApiError(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!(
            "the upload is over the size limit of {} MB (warpfit serve --max-upload-mb)",
            max / (1024 * 1024)
        ),
    )
}

fn multipart_error(e: axum::extract::multipart::MultipartError, max: u64) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        too_large(max)
    } else {
        ApiError(
            if e.status().is_server_error() {
                StatusCode::BAD_REQUEST
            } else {
                e.status()
            },
            format!("malformed multipart upload: {}", e.body_text()),
        )
    }
}

async fn read_upload(s: &AppState, req: Request) -> Result<Upload, ApiError> {
    let max = s.max_upload;
    let mut mp = Multipart::from_request(req, &()).await.map_err(|e| {
        ApiError::bad(format!(
            "expected a multipart/form-data upload (fields cad or part, scan, effects, factors): {}",
            e.body_text()
        ))
    })?;
    let tmp_dir = s.store.folder("tmp");
    let mut up = Upload::default();
    let mut total: u64 = 0;
    while let Some(mut field) = mp.next_field().await.map_err(|e| multipart_error(e, max))? {
        let name = field.name().unwrap_or("").to_string();
        match name.as_str() {
            "cad" | "scan" => {
                let fallback = if name == "cad" { "cad.stl" } else { "scan" };
                let given = display_name(field.file_name(), fallback);
                let ext = if name == "cad" {
                    "stl".to_string()
                } else {
                    extension_of(&given).unwrap_or_else(|| "scan".into())
                };
                let mut tmp = tempfile::Builder::new()
                    .prefix(".upload-")
                    .suffix(&format!(".{ext}"))
                    .tempfile_in(&tmp_dir)
                    .map_err(|e| ApiError::internal(format!("{}: {e}", tmp_dir.display())))?;
                let mut bytes = 0u64;
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(e, max))? {
                    bytes += chunk.len() as u64;
                    total += chunk.len() as u64;
                    if total > max {
                        return Err(too_large(max));
                    }
                    tmp.write_all(&chunk)
                        .map_err(|e| ApiError::internal(format!("storing {given}: {e}")))?;
                }
                tmp.flush()
                    .map_err(|e| ApiError::internal(format!("storing {given}: {e}")))?;
                let file = UploadedFile {
                    tmp,
                    name: given,
                    ext,
                    bytes,
                };
                if name == "cad" {
                    if up.cad.is_some() {
                        return Err(ApiError::bad("field 'cad' is given twice: one CAD per fit"));
                    }
                    up.cad = Some(file);
                } else {
                    up.scans.push(file);
                }
            }
            "part" | "effects" | "factors" => {
                let mut text = Vec::new();
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(e, max))? {
                    text.extend_from_slice(&chunk);
                    if text.len() > MAX_TEXT_FIELD {
                        return Err(ApiError::bad(format!(
                            "field '{name}' is longer than {MAX_TEXT_FIELD} bytes"
                        )));
                    }
                }
                let text = String::from_utf8(text)
                    .map_err(|_| ApiError::bad(format!("field '{name}' is not UTF-8 text")))?;
                let slot = match name.as_str() {
                    "part" => &mut up.part,
                    "effects" => &mut up.effects,
                    _ => &mut up.factors,
                };
                if slot.replace(text).is_some() {
                    return Err(ApiError::bad(format!("field '{name}' is given twice")));
                }
            }
            other => {
                return Err(ApiError::bad(format!(
                    "unknown field '{}' (expected cad or part, scan, effects, factors)",
                    clip(other)
                )))
            }
        }
    }
    Ok(up)
}

/// The effect list as `warpfit fit --effects` takes it, checked as the fit checks it.
fn parse_effects(text: &str) -> Result<Vec<String>, ApiError> {
    let names: Vec<String> = text
        .split(',')
        .map(|s| s.trim().to_string())
        .filter(|s| !s.is_empty())
        .collect();
    if names.is_empty() {
        return Err(ApiError::bad(
            crate::fitting::FitError::NoEffects.to_string(),
        ));
    }
    for (i, n) in names.iter().enumerate() {
        crate::effects::effect_by_name(n).map_err(|e| ApiError::bad(e.to_string()))?;
        if names[..i].contains(n) {
            return Err(ApiError::bad(
                crate::fitting::FitError::DuplicateEffect(n.clone()).to_string(),
            ));
        }
    }
    Ok(names)
}

/// Checks an upload as `warpfit fit` would read it, and stores it: files renamed into
/// `store/`, then the job row.
fn accept(store: &Store, up: Upload) -> Result<NewJob, ApiError> {
    let effects = parse_effects(up.effects.as_deref().ok_or_else(|| {
        ApiError::bad("field 'effects' is missing (comma list of curling, trapezoid, blocked_shrinkage, pincushion, shrinkage)")
    })?)?;
    let factors = match &up.factors {
        Some(t) => {
            crate::report::parse_factors(t, "factors").map_err(|e| ApiError::bad(e.to_string()))?
        }
        None => IndexMap::new(),
    };
    let named = |f: &UploadedFile| (f.tmp.path().display().to_string(), f.name.clone());
    let cad_mesh: Option<crate::mesh::TriMesh> = match (&up.cad, &up.part) {
        (Some(_), Some(_)) => {
            return Err(ApiError::bad(
                "give either a CAD file ('cad') or a reference part ('part'), not both",
            ))
        }
        (None, None) => {
            return Err(ApiError::bad(format!(
                "field 'cad' (STL file) or 'part' (one of {}) is missing",
                crate::parts::PART_NAMES.join(", ")
            )))
        }
        (Some(f), None) => {
            crate::io::read_mesh(f.tmp.path())
                .map_err(|e| ApiError::bad(client_message(&one_line(&e), &[named(f)])))?;
            None
        }
        (None, Some(p)) => {
            Some(crate::parts::reference_part(p.trim()).map_err(|e| ApiError::bad(e.to_string()))?)
        }
    };
    if up.scans.is_empty() {
        return Err(ApiError::bad(
            "field 'scan' is missing (a PLY, E57 or XYZ file)",
        ));
    }
    let mut points = Vec::new();
    for f in &up.scans {
        let n = crate::io::read_scan(f.tmp.path())
            .map_err(|e| ApiError::bad(client_message(&one_line(&e), &[named(f)])))?
            .len();
        points.push(n);
    }

    let id = new_id();
    let cad_rel = format!("store/cads/{id}.stl");
    let (part, cad_name) = match (&up.cad, &up.part) {
        (Some(f), _) => (
            Path::new(&f.name)
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_else(|| f.name.clone()),
            f.name.clone(),
        ),
        (None, Some(p)) => (p.trim().to_string(), p.trim().to_string()),
        (None, None) => return Err(ApiError::internal("no CAD")),
    };
    let mut placed: Vec<PathBuf> = Vec::new();
    let result = (|| -> Result<NewJob, ApiError> {
        let cad_path = store.path(&cad_rel);
        match (up.cad, cad_mesh) {
            (Some(f), _) => persist(f.tmp, &cad_path)?,
            // the STL `warpfit part NAME -o CAD.stl` writes, read back by the fit like any CAD
            (None, Some(mesh)) => crate::io::write_stl(&cad_path, &mesh)
                .map_err(|e| ApiError::internal(one_line(&e)))?,
            (None, None) => return Err(ApiError::internal("no CAD")),
        }
        placed.push(cad_path);
        let mut scans = Vec::new();
        for (i, (f, n)) in up.scans.into_iter().zip(points).enumerate() {
            let rel = format!("store/scans/{id}.{i}.{}", f.ext);
            let path = store.path(&rel);
            persist(f.tmp, &path)?;
            placed.push(path);
            scans.push(ScanRecord {
                file: rel,
                name: f.name,
                points: n,
                bytes: f.bytes,
            });
        }
        let job = NewJob {
            id: id.clone(),
            part,
            cad_name,
            cad_file: cad_rel.clone(),
            effects,
            factors,
            scans,
        };
        store.insert_job(&job)?;
        Ok(job)
    })();
    if result.is_err() {
        for p in placed {
            let _ = std::fs::remove_file(p);
        }
    }
    result
}

/// Syncs an uploaded temporary file and renames it into place (rw-r--r--).
fn persist(tmp: tempfile::NamedTempFile, to: &Path) -> Result<(), ApiError> {
    let err = |e: std::io::Error| ApiError::internal(format!("{}: {e}", to.display()));
    tmp.as_file().sync_all().map_err(err)?;
    crate::io::make_readable(tmp.as_file()).map_err(err)?;
    tmp.persist(to).map_err(|e| err(e.error))?;
    Ok(())
}

fn content_length(headers: &HeaderMap) -> Option<u64> {
    headers
        .get(header::CONTENT_LENGTH)?
        .to_str()
        .ok()?
        .trim()
        .parse()
        .ok()
}

async fn post_fit(State(s): State<Shared>, req: Request) -> Result<Response, ApiError> {
    if content_length(req.headers()).is_some_and(|n| n > s.max_upload) {
        return Err(too_large(s.max_upload));
    }
    if !s.jobs.has_room() {
        return Err(ApiError(
            StatusCode::SERVICE_UNAVAILABLE,
            format!(
                "the job queue is full ({} fits waiting): try again later",
                s.jobs.queued()
            ),
        ));
    }
    let up = read_upload(&s, req).await?;
    let store = s.store.clone();
    let job = blocking(move || accept(&store, up)).await?;
    if let Err(e) = s.jobs.submit(job.id.clone()) {
        s.store.finish_failed(&job.id, &e.to_string())?;
        return Err(ApiError(StatusCode::SERVICE_UNAVAILABLE, e.to_string()));
    }
    let mut r = (
        StatusCode::ACCEPTED,
        Json(serde_json::json!({ "id": job.id, "status": "queued" })),
    )
        .into_response();
    if let Ok(v) = header::HeaderValue::from_str(&format!("/api/fits/{}", job.id)) {
        r.headers_mut().insert(header::LOCATION, v);
    }
    Ok(r)
}

// ---------------------------------------------------------------- files of a fit

fn file_response(bytes: Vec<u8>, content_type: &'static str, name: String) -> Response {
    let mut r = (StatusCode::OK, bytes).into_response();
    r.headers_mut().insert(
        header::CONTENT_TYPE,
        header::HeaderValue::from_static(content_type),
    );
    if let Ok(v) = header::HeaderValue::from_str(&format!("inline; filename=\"{name}\"")) {
        r.headers_mut().insert(header::CONTENT_DISPOSITION, v);
    }
    r
}

/// Options of the compensated STL (as `warpfit compensate` takes them).
#[derive(Deserialize, Default)]
pub struct CompensateQuery {
    pub method: Option<String>,
    pub tolerance: Option<f64>,
    pub factor: Option<String>,
}

async fn get_fit_file(
    State(s): State<Shared>,
    UrlPath((id, file)): UrlPath<(String, String)>,
    Query(q): Query<CompensateQuery>,
) -> Result<Response, ApiError> {
    let job = find_job(&s.store, &id)?;
    let kind = file.strip_suffix(".png");
    let known = file == "fit.json"
        || file == "compensated.stl"
        || kind.is_some_and(|k| PLOT_KINDS.contains(&k));
    if !known {
        return Err(ApiError::not_found(format!(
            "no file '{}' (fit.json, deviation.png, profile.png, histogram.png, compensated.stl)",
            clip(&file)
        )));
    }
    if job.status != Status::Done {
        return Err(not_done(&job));
    }
    let store = s.store.clone();
    let name = format!("{}-{}", job.part, file);
    if file == "fit.json" {
        let rel = job.fit_file.clone().ok_or_else(|| not_done(&job))?;
        let bytes = tokio::fs::read(store.path(&rel))
            .await
            .map_err(|e| ApiError::internal(format!("{rel}: {e}")))?;
        return Ok(file_response(bytes, "application/json", name));
    }
    if let Some(kind) = kind {
        let path = super::jobs::plot_path(&store, &job.id, kind);
        let bytes = tokio::fs::read(&path)
            .await
            .map_err(|_| ApiError::not_found(format!("fit {} has no {kind} plot", job.id)))?;
        return Ok(file_response(bytes, "image/png", name));
    }
    let bytes = blocking(move || compensated_stl(&store, &job, &q)).await?;
    Ok(file_response(bytes, "model/stl", name))
}

/// `warpfit compensate --cad CAD --fit FIT -o OUT.stl [--method] [--tolerance] [--factor]`
/// on the stored files; the default one is kept in `store/compensated`.
fn compensated_stl(
    store: &Store,
    job: &JobRecord,
    q: &CompensateQuery,
) -> Result<Vec<u8>, ApiError> {
    use crate::compensation::{
        compensate, parse_factor_list, plan, plan::read_fits, CompensateOptions, Method,
        PlanOptions, DEFAULT_MAX_TRIANGLES, DEFAULT_TOLERANCE,
    };
    let is_default = q.method.is_none() && q.tolerance.is_none() && q.factor.is_none();
    let cache = store.folder("compensated").join(format!("{}.stl", job.id));
    if is_default {
        if let Ok(bytes) = std::fs::read(&cache) {
            return Ok(bytes);
        }
    }
    let bad = |m: String| ApiError::bad(m);
    let method: Method = match &q.method {
        Some(m) => m
            .parse()
            .map_err(|e: crate::compensation::CompensationError| bad(e.to_string()))?,
        None => Method::Invert,
    };
    let tolerance = q.tolerance.unwrap_or(DEFAULT_TOLERANCE);
    if !(tolerance.is_finite() && tolerance > 0.0) {
        return Err(bad(crate::compensation::CompensationError::Tolerance(
            tolerance,
        )
        .to_string()));
    }
    let factors = match &q.factor {
        Some(list) => parse_factor_list(list).map_err(|e| bad(e.to_string()))?,
        None => IndexMap::new(),
    };
    let rel = job.fit_file.as_ref().ok_or_else(|| not_done(job))?;
    let fit_path = store.path(rel);
    let cad_path = store.path(&job.cad_file);
    let names = [
        (fit_path.display().to_string(), "the fit".to_string()),
        (cad_path.display().to_string(), job.cad_name.clone()),
    ];
    let unprocessable = |e: &(dyn std::error::Error + 'static)| {
        ApiError(
            StatusCode::UNPROCESSABLE_ENTITY,
            client_message(&one_line(e), &names),
        )
    };
    let cad = crate::io::read_mesh(&cad_path)
        .map_err(|e| unprocessable(&e))?
        .mesh;
    let fits = read_fits(&[&fit_path]).map_err(|e| unprocessable(&e))?;
    let plan = plan(
        &fits,
        &PlanOptions {
            factors,
            drop: Vec::new(),
        },
    )
    .map_err(|e| unprocessable(&e))?;
    let opts = CompensateOptions {
        method,
        tolerance,
        max_triangles: DEFAULT_MAX_TRIANGLES,
    };
    let comp = compensate(&cad, &plan.compensation, &opts).map_err(|e| unprocessable(&e))?;
    let tmp = tempfile::tempdir_in(store.folder("tmp")).map_err(ApiError::internal)?;
    let out = if is_default {
        cache
    } else {
        tmp.path().join("compensated.stl")
    };
    crate::io::write_stl(&out, &comp.mesh).map_err(|e| ApiError::internal(one_line(&e)))?;
    std::fs::read(&out).map_err(|e| ApiError::internal(format!("{}: {e}", out.display())))
}

// ---------------------------------------------------------------- study, model, table

/// The stored done fits (filtered) that carry the four process factors, as a study
/// (`warpfit regress --fits DIR` on them), with the number of fits.
pub fn stored_study(
    store: &Store,
    filter: &ListFilter,
) -> Result<(crate::regression::Study, usize), ApiError> {
    let jobs = store.list(&ListFilter {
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
        if crate::regression::study::setting_of_fit(&fit).is_err() {
            continue;
        }
        let link = dir.path().join(format!("{}.json", job.id));
        if std::fs::hard_link(&path, &link).is_err() {
            std::fs::copy(&path, &link).map_err(|e| ApiError::internal(format!("{rel}: {e}")))?;
        }
        n += 1;
    }
    if n == 0 {
        return Err(ApiError(
            StatusCode::CONFLICT,
            "no stored fit carries the process factors material, binder_entry_pct, orientation_deg and scale (post them as 'factors' with the scan)".into(),
        ));
    }
    let shown = format!("the {n} stored fits");
    let mut study = crate::regression::Study::from_fit_dir(dir.path()).map_err(|e| {
        ApiError(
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

/// `warpfit regress` of the stored study.
pub fn stored_model(
    store: &Store,
    filter: &ListFilter,
) -> Result<(crate::regression::ModelFile, crate::regression::Study), ApiError> {
    let (study, _) = stored_study(store, filter)?;
    let model = crate::regression::regress(&study).map_err(|e| {
        ApiError(
            StatusCode::UNPROCESSABLE_ENTITY,
            format!("regression on the stored study: {}", one_line(&e)),
        )
    })?;
    Ok((model, study))
}

/// The distinct settings of a study as a grid CSV (the grid of `GET /api/table`).
pub fn study_grid(study: &crate::regression::Study) -> Vec<u8> {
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

/// `warpfit table --model (regress of the stored study) --grid GRID`; `grid` None: the
/// study's own settings.
pub fn stored_table(
    store: &Store,
    filter: &ListFilter,
    grid: Option<&[u8]>,
) -> Result<crate::regression::table::Table, ApiError> {
    use crate::regression::table::{build_table, parse_grid, TableOptions};
    let (model, study) = stored_model(store, filter)?;
    let (grid_bytes, grid_name) = match grid {
        Some(g) => (g.to_vec(), "the posted grid"),
        None => (study_grid(&study), "the stored settings"),
    };
    let grid_path = Path::new(grid_name);
    let rows = parse_grid(grid_path, &grid_bytes).map_err(|e| ApiError::bad(one_line(&e)))?;
    build_table(&model, &rows, grid_path, &TableOptions::default())
        .map_err(|e| ApiError(StatusCode::UNPROCESSABLE_ENTITY, one_line(&e)))
}

async fn get_study(
    State(s): State<Shared>,
    Query(q): Query<ListQuery>,
) -> Result<Response, ApiError> {
    let filter = q.filter()?;
    let store = s.store.clone();
    let csv = blocking(move || {
        let (study, _) = stored_study(&store, &filter)?;
        study.to_csv().map_err(ApiError::internal)
    })
    .await?;
    Ok(file_response(csv, "text/csv", "study.csv".into()))
}

async fn get_model(
    State(s): State<Shared>,
    Query(q): Query<ListQuery>,
) -> Result<Response, ApiError> {
    let filter = q.filter()?;
    let store = s.store.clone();
    let json = blocking(move || {
        let (model, _) = stored_model(&store, &filter)?;
        serde_json::to_vec_pretty(&model).map_err(ApiError::internal)
    })
    .await?;
    Ok(file_response(json, "application/json", "model.json".into()))
}

async fn get_table(
    State(s): State<Shared>,
    Query(q): Query<ListQuery>,
) -> Result<Response, ApiError> {
    let filter = q.filter()?;
    let store = s.store.clone();
    let table = blocking(move || stored_table(&store, &filter, None)).await?;
    Ok(file_response(table.csv, "text/csv", "table.csv".into()))
}

async fn post_table(
    State(s): State<Shared>,
    Query(q): Query<ListQuery>,
    body: Bytes,
) -> Result<Response, ApiError> {
    let filter = q.filter()?;
    let store = s.store.clone();
    let table = blocking(move || stored_table(&store, &filter, Some(&body))).await?;
    Ok(file_response(table.csv, "text/csv", "table.csv".into()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn effects_are_checked_as_the_fit_checks_them() {
        assert_eq!(
            parse_effects(" curling, trapezoid").unwrap(),
            vec!["curling", "trapezoid"]
        );
        let e = parse_effects("curling,bogus").unwrap_err();
        assert_eq!(e.0, StatusCode::BAD_REQUEST);
        assert!(e.1.contains("unknown effect 'bogus'"), "{}", e.1);
        assert!(parse_effects("curling,curling")
            .unwrap_err()
            .1
            .contains("twice"));
        assert!(parse_effects(" , ").unwrap_err().1.contains("no effects"));
    }

    #[test]
    fn client_file_names_lose_their_folders() {
        assert_eq!(display_name(Some("../../etc/passwd"), "scan"), "passwd");
        assert_eq!(display_name(Some("C:\\scans\\bar.PLY"), "scan"), "bar.PLY");
        assert_eq!(display_name(Some(".."), "scan"), "scan");
        assert_eq!(display_name(None, "cad.stl"), "cad.stl");
        assert_eq!(extension_of("bar.PLY").as_deref(), Some("ply"));
        assert_eq!(extension_of("bar.exe"), None);
        assert!(
            token_matches("abc", "abc")
                && !token_matches("abd", "abc")
                && !token_matches("ab", "abc")
        );
    }
}
