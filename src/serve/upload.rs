//! Submission: `POST /api/fits` (multipart: `cad` STL file or `part` name, `scan` file —
//! repeat for more views —, `effects`, optional `factors` and `rest`: the face of the CAD
//! each scan lay on, comma-separated, as `warpfit fit --rest`). The upload streams to temporary
//! files (413 over the size limit, by `Content-Length` before a byte is read or while
//! streaming), is checked as `warpfit fit` would read it (400 with the CLI's message), and is
//! stored: files renamed into `store/`, then the job row, `queued`. A full queue gets 503.

use std::io::Write;
use std::path::{Path, PathBuf};

use axum::extract::{FromRequest, Multipart, Request, State};
use axum::http::{header, HeaderMap, StatusCode};
use axum::response::{IntoResponse, Response};
use axum::Json;
use indexmap::IndexMap;

use super::jobs::client_message;
use super::state::{blocking, clip, ApiError, AppState, Shared};
use super::store::{new_id, NewJob, ScanRecord, Store};
use crate::error::one_line;

/// File extensions kept from an upload's name (they decide the scan format, as for the CLI).
const SCAN_EXTENSIONS: [&str; 9] = [
    "ply", "e57", "pcd", "obj", "xyz", "txt", "csv", "asc", "stl",
];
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
    rest: Option<String>,
}

fn too_large(max: u64) -> ApiError {
    ApiError::new(
        StatusCode::PAYLOAD_TOO_LARGE,
        format!(
            "the upload is over the size limit of {} MB (warpfit serve --max-upload-mb)",
            max / (1024 * 1024)
        ),
    )
}

pub(super) fn multipart_error(e: axum::extract::multipart::MultipartError, max: u64) -> ApiError {
    if e.status() == StatusCode::PAYLOAD_TOO_LARGE {
        too_large(max)
    } else {
        ApiError::new(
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
    let max = s.budget.max_upload;
    let mut mp = Multipart::from_request(req, &()).await.map_err(|e| {
        ApiError::bad(format!(
            "expected a multipart/form-data upload (fields cad or part, scan, effects, factors, rest): {}",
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
                // a browser sends an empty file without a name for a file input left empty
                let unnamed = field.file_name().is_some_and(|n| n.trim().is_empty());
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
                    .map_err(|e| ApiError::io(&format!("{}", tmp_dir.display()), &e))?;
                let mut bytes = 0u64;
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(e, max))? {
                    bytes += chunk.len() as u64;
                    total += chunk.len() as u64;
                    if total > max {
                        return Err(too_large(max));
                    }
                    tmp.write_all(&chunk)
                        .map_err(|e| ApiError::io(&format!("storing {given}"), &e))?;
                }
                tmp.flush()
                    .map_err(|e| ApiError::io(&format!("storing {given}"), &e))?;
                if unnamed && bytes == 0 {
                    continue;
                }
                let file = UploadedFile {
                    tmp,
                    name: given,
                    ext,
                    bytes,
                };
                if name == "cad" {
                    if up.cad.is_some() {
                        return Err(ApiError::bad_field(
                            "cad",
                            "field 'cad' is given twice: one CAD per fit",
                        ));
                    }
                    up.cad = Some(file);
                } else {
                    up.scans.push(file);
                }
            }
            "part" | "effects" | "factors" | "rest" => {
                let mut text = Vec::new();
                while let Some(chunk) = field.chunk().await.map_err(|e| multipart_error(e, max))? {
                    text.extend_from_slice(&chunk);
                    if text.len() > MAX_TEXT_FIELD {
                        return Err(ApiError::bad_field(
                            &name,
                            format!("field '{name}' is longer than {MAX_TEXT_FIELD} bytes"),
                        ));
                    }
                }
                let text = String::from_utf8(text).map_err(|_| {
                    ApiError::bad_field(&name, format!("field '{name}' is not UTF-8 text"))
                })?;
                // the page's form sends an empty part and factors when they are not chosen
                if name != "effects" && text.trim().is_empty() {
                    continue;
                }
                let slot = match name.as_str() {
                    "part" => &mut up.part,
                    "effects" => &mut up.effects,
                    "rest" => &mut up.rest,
                    _ => &mut up.factors,
                };
                if slot.replace(text).is_some() {
                    return Err(ApiError::bad_field(
                        &name,
                        format!("field '{name}' is given twice"),
                    ));
                }
            }
            other => {
                return Err(ApiError::bad_field(
                    &clip(other),
                    format!(
                        "unknown field '{}' (expected cad or part, scan, effects, factors, rest)",
                        clip(other)
                    ),
                ))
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
        return Err(ApiError::bad_field(
            "effects",
            crate::fit::fitting::FitError::NoEffects.to_string(),
        ));
    }
    for (i, n) in names.iter().enumerate() {
        crate::model::effects::effect_by_name(n)
            .map_err(|e| ApiError::bad_field("effects", e.to_string()))?;
        if names[..i].contains(n) {
            return Err(ApiError::bad_field(
                "effects",
                crate::fit::fitting::FitError::DuplicateEffect(n.clone()).to_string(),
            ));
        }
    }
    Ok(names)
}

/// The `rest` field as `warpfit fit --rest` takes it: a face of the CAD per scan.
fn parse_rest(text: &str, scans: usize) -> Result<Vec<String>, ApiError> {
    let mut faces = Vec::new();
    for t in text.split(',').map(str::trim).filter(|t| !t.is_empty()) {
        let face = crate::fit::fitting::Face::parse(t).ok_or_else(|| {
            ApiError::bad_field(
                "rest",
                format!(
                    "rest: '{}' is not a face of the CAD: one of {}",
                    clip(t),
                    crate::fit::fitting::tie::FACE_NAMES
                ),
            )
        })?;
        faces.push(face.name().to_string());
    }
    if faces.len() != scans {
        return Err(ApiError::bad_field(
            "rest",
            format!(
                "rest gives {} face(s) for {scans} scan(s): give one per scan, in their order (e.g. -z,+z)",
                faces.len()
            ),
        ));
    }
    Ok(faces)
}

/// Checks an upload as `warpfit fit` would read it, and stores it: files renamed into
/// `store/`, then the job row.
fn accept(store: &Store, up: Upload) -> Result<NewJob, ApiError> {
    let effects = parse_effects(up.effects.as_deref().ok_or_else(|| {
        ApiError::bad_field("effects", "field 'effects' is missing (comma list of curling, trapezoid, blocked_shrinkage, pincushion, shrinkage)")
    })?)?;
    let factors = match &up.factors {
        Some(t) => crate::fit::report::parse_factors(t, "factors")
            .map_err(|e| ApiError::bad_field("factors", e.to_string()))?,
        None => IndexMap::new(),
    };
    let named = |f: &UploadedFile| (f.tmp.path().display().to_string(), f.name.clone());
    let cad_mesh: Option<crate::geometry::mesh::TriMesh> = match (&up.cad, &up.part) {
        (Some(_), Some(_)) => {
            return Err(ApiError::bad(
                "give either a CAD file ('cad') or a reference part ('part'), not both",
            ))
        }
        (None, None) => {
            return Err(ApiError::bad(format!(
                "field 'cad' (STL file) or 'part' (one of {}) is missing",
                crate::model::parts::PART_NAMES.join(", ")
            )))
        }
        (Some(f), None) => {
            crate::io::read_mesh(f.tmp.path()).map_err(|e| {
                ApiError::bad_field("cad", client_message(&one_line(&e), &[named(f)]))
            })?;
            None
        }
        (None, Some(p)) => Some(
            crate::model::parts::reference_part(p.trim())
                .map_err(|e| ApiError::bad_field("part", e.to_string()))?,
        ),
    };
    if up.scans.is_empty() {
        return Err(ApiError::bad_field(
            "scan",
            "field 'scan' is missing (a PLY, E57 or XYZ file)",
        ));
    }
    let rest = match &up.rest {
        Some(t) => parse_rest(t, up.scans.len())?,
        None => Vec::new(),
    };
    let mut points = Vec::new();
    for f in &up.scans {
        let n = crate::io::read_scan(f.tmp.path())
            .map_err(|e| ApiError::bad_field("scan", client_message(&one_line(&e), &[named(f)])))?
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
            rest,
        };
        store.index().insert_job(&job)?;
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
    let err = |e: std::io::Error| ApiError::io(&to.display().to_string(), &e);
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

/// Everything of a submission up to the queued job: size and queue checks, the upload, the
/// checks and the store; the workers are told.
pub async fn receive(s: &Shared, req: Request) -> Result<NewJob, ApiError> {
    let max = s.budget.max_upload;
    if content_length(req.headers()).is_some_and(|n| n > max) {
        return Err(too_large(max));
    }
    let store = s.store.clone();
    let queued = blocking(move || Ok(store.index().counts()?.queued)).await?;
    if queued >= s.jobs.max_queue() {
        return Err(ApiError::new(
            StatusCode::SERVICE_UNAVAILABLE,
            format!("the job queue is full ({queued} fits waiting): try again later"),
        ));
    }
    let up = read_upload(s, req).await?;
    let store = s.store.clone();
    let job = blocking(move || accept(&store, up)).await?;
    s.jobs.notify();
    Ok(job)
}

/// `POST /api/fits`: `202 {"id", "status": "queued"}` with `Location`.
pub async fn post_fit(State(s): State<Shared>, req: Request) -> Result<Response, ApiError> {
    let job = receive(&s, req).await?;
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
        assert_eq!(e.status, StatusCode::BAD_REQUEST);
        assert!(
            e.message.contains("unknown effect 'bogus'"),
            "{}",
            e.message
        );
        assert!(parse_effects("curling,curling")
            .unwrap_err()
            .message
            .contains("twice"));
        assert!(parse_effects(" , ")
            .unwrap_err()
            .message
            .contains("no effects"));
    }

    #[test]
    fn client_file_names_lose_their_folders() {
        assert_eq!(display_name(Some("../../etc/passwd"), "scan"), "passwd");
        assert_eq!(display_name(Some("C:\\scans\\bar.PLY"), "scan"), "bar.PLY");
        assert_eq!(display_name(Some(".."), "scan"), "scan");
        assert_eq!(display_name(None, "cad.stl"), "cad.stl");
        assert_eq!(extension_of("bar.PLY").as_deref(), Some("ply"));
        assert_eq!(extension_of("bar.exe"), None);
    }
}
