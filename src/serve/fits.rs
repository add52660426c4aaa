//! The fits as a resource: one job as JSON (`GET /api/fits/{id}`), a page of the list
//! (`GET /api/fits?…&limit=&offset=`, one query per page, `X-Total-Count` the number that
//! match), and `DELETE /api/fits/{id}` (rows, then files; `409` while it runs).

use axum::extract::{Path as UrlPath, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use indexmap::IndexMap;
use serde::Serialize;

use super::jobs::Jobs;
use super::query::Params;
use super::state::{blocking, clip, ApiError, AppState, Shared};
use super::store::{iso_utc, valid_id, Deleted, FitSummary, JobRecord, ScanRecord, Status, Store};
use crate::error::one_line;
use crate::model::fitfile::FitFile;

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
    /// The face of the CAD each scan lay on, where the submission gave them.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub rest: Vec<String>,
    pub created: String,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub started: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finished: Option<String>,
    /// How many times a process took the job (more than 1 after a process died mid-fit).
    pub attempts: u32,
    /// The process running it (`HOST:PID:NONCE`), while it runs.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub worker: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub error: Option<String>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub summary: Option<FitSummary>,
    #[serde(skip_serializing_if = "Option::is_none")]
    pub fit: Option<FitFile>,
    pub links: IndexMap<String, String>,
}

/// The progress of a job: 0 queued or failed, the fit's own count while this process runs
/// it (0 while another does), 1 done.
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
            "deviations".into(),
            format!("/api/fits/{}/deviations.ply", job.id),
        );
        links.insert("view".into(), format!("/api/fits/{}/view.bin", job.id));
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
        rest: job.rest,
        created: iso_utc(job.created),
        started: job.started.map(iso_utc),
        finished: job.finished.map(iso_utc),
        attempts: job.attempts,
        worker: job.owner.filter(|_| job.status == Status::Running),
        error: job.error,
        summary: job.summary,
        fit,
        links,
    }
}

/// The job `id`, or 404 (a blocking call).
pub fn find_job(store: &Store, id: &str) -> Result<JobRecord, ApiError> {
    if !valid_id(id) {
        return Err(ApiError::not_found(format!("no fit '{}'", clip(id))));
    }
    store
        .get(id)?
        .ok_or_else(|| ApiError::not_found(format!("no fit '{id}'")))
}

/// Reads the stored fit file of a done job.
pub fn read_fit(store: &Store, job: &JobRecord) -> Result<FitFile, ApiError> {
    let rel = job.fit_file.as_ref().ok_or_else(|| not_done(job))?;
    FitFile::read(&store.path(rel)).map_err(|e| ApiError::internal(one_line(&e)))
}

/// 409: the job has no fit file (yet).
pub fn not_done(job: &JobRecord) -> ApiError {
    ApiError::new(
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

/// `GET /api/fits/{id}`.
pub async fn get_fit(
    State(s): State<Shared>,
    UrlPath(id): UrlPath<String>,
    params: Params,
) -> Result<Json<JobView>, ApiError> {
    params.finish()?;
    let store = s.store.clone();
    let (job, fit) = blocking(move || {
        let job = find_job(&store, &id)?;
        let fit = if job.status == Status::Done {
            Some(read_fit(&store, &job)?)
        } else {
            None
        };
        Ok((job, fit))
    })
    .await?;
    Ok(Json(job_view(&s, job, fit)))
}

/// `GET /api/fits`: a page of the list.
pub async fn list_fits(State(s): State<Shared>, mut params: Params) -> Result<Response, ApiError> {
    let filter = params.filter()?;
    let page = params.page()?;
    params.finish()?;
    let store = s.store.clone();
    let listed = blocking(move || Ok(store.list(&filter, page)?)).await?;
    let total = listed.total;
    let views: Vec<JobView> = listed
        .jobs
        .into_iter()
        .map(|j| job_view(&s, j, None))
        .collect();
    let mut r = Json(views).into_response();
    if let Ok(v) = HeaderValue::from_str(&total.to_string()) {
        r.headers_mut().insert("x-total-count", v);
    }
    Ok(r)
}

/// `DELETE /api/fits/{id}`: `204`, `404` unknown, `409` running.
pub async fn delete_fit(
    State(s): State<Shared>,
    UrlPath(id): UrlPath<String>,
) -> Result<Response, ApiError> {
    if !valid_id(&id) {
        return Err(ApiError::not_found(format!("no fit '{}'", clip(&id))));
    }
    let store = s.store.clone();
    let id2 = id.clone();
    match blocking(move || Ok(store.delete(&id2)?)).await? {
        Deleted::Gone(_) => {
            let mut r = StatusCode::NO_CONTENT.into_response();
            r.headers_mut()
                .insert(header::CACHE_CONTROL, HeaderValue::from_static("no-store"));
            Ok(r)
        }
        Deleted::Running => Err(ApiError::new(
            StatusCode::CONFLICT,
            format!("fit {id} is running: delete it when it is done or failed"),
        )),
        Deleted::NotFound => Err(ApiError::not_found(format!("no fit '{id}'"))),
    }
}
