//! The files of a fit: `fit.json` (as `warpfit fit` wrote it), the plots, the deviation
//! cloud `deviations.ply` (as `warpfit fit --deviations` writes it, every point), the scene
//! of the page's 3D view `view.bin` ([`crate::plot::view`]), and the compensated STL (`warpfit compensate` of the fit, behind the token).
//!
//! Cost bounds of the compensated STL: `tolerance` at least [`MIN_TOLERANCE`] mm, the
//! refinement within the server's triangle budget (`--max-triangles`), each `factor` from 0
//! to [`MAX_FACTOR`]; each breach a JSON 400 naming the parameter. Results are cached per
//! parameter set as `store/compensated/ID.KEY.stl`, within `--compensated-cache-mb`, the
//! oldest evicted first. `Cache-Status` (RFC 9211) says whether an answer was a hit.

use std::path::{Path, PathBuf};

use axum::extract::{Path as UrlPath, State};
use axum::http::{header, HeaderValue, StatusCode};
use axum::response::{IntoResponse, Response};
use indexmap::IndexMap;

use super::fits::{find_job, not_done};
use super::jobs::{client_message, PLOT_KINDS};
use super::query::Params;
use super::state::{blocking, clip, ApiError, Budget, Shared};
use super::store::{JobRecord, Status, Store};
use crate::error::one_line;
use crate::produce::compensation::{Method, DEFAULT_TOLERANCE};

/// The finest chordal tolerance the service refines to, mm.
pub const MIN_TOLERANCE: f64 = 0.001;
/// The largest compensation factor the service takes.
pub const MAX_FACTOR: f64 = 2.0;

/// A `200` with a body, its type and a file name.
pub fn file_response(bytes: Vec<u8>, content_type: &'static str, name: String) -> Response {
    let mut r = (StatusCode::OK, bytes).into_response();
    r.headers_mut()
        .insert(header::CONTENT_TYPE, HeaderValue::from_static(content_type));
    if let Ok(v) = HeaderValue::from_str(&format!("inline; filename=\"{name}\"")) {
        r.headers_mut().insert(header::CONTENT_DISPOSITION, v);
    }
    r
}

/// Adds `Cache-Status: warpfit; hit` or `warpfit; fwd=miss[; stored]`.
pub fn with_cache_status(mut r: Response, hit: bool, stored: bool) -> Response {
    let v = match (hit, stored) {
        (true, _) => "warpfit; hit",
        (false, true) => "warpfit; fwd=miss; stored",
        (false, false) => "warpfit; fwd=miss",
    };
    r.headers_mut()
        .insert("cache-status", HeaderValue::from_static(v));
    r
}

/// The options of a compensated STL, checked against the bounds.
#[derive(Clone, Debug, PartialEq)]
pub struct Compensation {
    pub method: Method,
    pub tolerance: f64,
    pub factors: IndexMap<String, f64>,
}

impl Compensation {
    /// Reads `method`, `tolerance`, `factor` from the query.
    pub fn from_query(params: &mut Params) -> Result<Compensation, ApiError> {
        let method =
            match params.text("method")? {
                Some(m) => m.trim().parse().map_err(
                    |e: crate::produce::compensation::CompensationError| {
                        ApiError::bad_field("method", e.to_string())
                    },
                )?,
                None => Method::Invert,
            };
        let tolerance = params.f64("tolerance")?.unwrap_or(DEFAULT_TOLERANCE);
        if tolerance < MIN_TOLERANCE {
            return Err(ApiError::bad_field(
                "tolerance",
                format!(
                    "tolerance={tolerance}: must be at least {MIN_TOLERANCE} mm on this server"
                ),
            ));
        }
        let factors = match params.text("factor")? {
            Some(list) => crate::produce::compensation::parse_factor_list(&list)
                .map_err(|e| ApiError::bad_field("factor", e.to_string()))?,
            None => IndexMap::new(),
        };
        if let Some((name, f)) = factors.iter().find(|(_, f)| **f > MAX_FACTOR) {
            return Err(ApiError::bad_field(
                "factor",
                format!("factor {name}={f}: must lie from 0 to {MAX_FACTOR}"),
            ));
        }
        Ok(Compensation {
            method,
            tolerance,
            factors,
        })
    }

    /// A key of the parameter set: 16 hex digits of the FNV-1a hash of its canonical text.
    pub fn key(&self) -> String {
        let mut names: Vec<(&String, &f64)> = self.factors.iter().collect();
        names.sort_by(|a, b| a.0.cmp(b.0));
        let mut text = format!("{};{:016x}", self.method, self.tolerance.to_bits());
        for (n, f) in names {
            text.push_str(&format!(";{n}={:016x}", f.to_bits()));
        }
        let mut h: u64 = 0xcbf2_9ce4_8422_2325;
        for b in text.bytes() {
            h ^= u64::from(b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
        format!("{h:016x}")
    }
}

/// `GET /api/fits/{id}/{fit.json, deviation.png, profile.png, histogram.png, deviations.ply,
/// view.bin, compensated.stl}`.
pub async fn get_fit_file(
    State(s): State<Shared>,
    UrlPath((id, file)): UrlPath<(String, String)>,
    mut params: Params,
) -> Result<Response, ApiError> {
    let kind = file.strip_suffix(".png");
    let known = file == "fit.json"
        || file == "deviations.ply"
        || file == "view.bin"
        || file == "compensated.stl"
        || kind.is_some_and(|k| PLOT_KINDS.contains(&k));
    if !known {
        return Err(ApiError::not_found(format!(
            "no file '{}' (fit.json, deviation.png, profile.png, histogram.png, deviations.ply, view.bin, compensated.stl)",
            clip(&file)
        )));
    }
    let options = if file == "compensated.stl" {
        Some(Compensation::from_query(&mut params)?)
    } else {
        None
    };
    params.finish()?;
    let store = s.store.clone();
    let job = blocking(move || find_job(&store, &id)).await?;
    if job.status != Status::Done {
        return Err(not_done(&job));
    }
    let name = format!("{}-{}", job.part, file);
    let store = s.store.clone();
    if file == "fit.json" {
        let rel = job.fit_file.clone().ok_or_else(|| not_done(&job))?;
        let bytes = tokio::fs::read(store.path(&rel))
            .await
            .map_err(|e| ApiError::internal(format!("{rel}: {e}")))?;
        return Ok(file_response(bytes, "application/json", name));
    }
    // files the worker wrote beside the fit; fits done before it wrote one have none
    let stored = match (file.as_str(), kind) {
        ("deviations.ply", _) => Some((
            super::jobs::deviations_path(&store, &job.id),
            "application/octet-stream",
            "deviation cloud".to_string(),
        )),
        ("view.bin", _) => Some((
            super::jobs::view_path(&store, &job.id),
            "application/octet-stream",
            "3D view".to_string(),
        )),
        (_, Some(kind)) => Some((
            super::jobs::plot_path(&store, &job.id, kind),
            "image/png",
            format!("{kind} plot"),
        )),
        _ => None,
    };
    if let Some((path, content_type, what)) = stored {
        let bytes = tokio::fs::read(&path)
            .await
            .map_err(|_| ApiError::not_found(format!("fit {} has no {what}", job.id)))?;
        return Ok(file_response(bytes, content_type, name));
    }
    let options = options.ok_or_else(|| ApiError::internal("no compensation options"))?;
    let budget = s.budget.clone();
    let (bytes, hit, stored) =
        blocking(move || compensated_stl(&store, &job, &options, &budget)).await?;
    Ok(with_cache_status(
        file_response(bytes, "model/stl", name),
        hit,
        stored,
    ))
}

/// `warpfit compensate --cad CAD --fit FIT -o OUT.stl [--method] [--tolerance] [--factor]`
/// on the stored files, through the cache: (bytes, hit, stored).
fn compensated_stl(
    store: &Store,
    job: &JobRecord,
    q: &Compensation,
    budget: &Budget,
) -> Result<(Vec<u8>, bool, bool), ApiError> {
    let folder = store.folder("compensated");
    let cached = folder.join(format!("{}.{}.stl", job.id, q.key()));
    if let Ok(bytes) = std::fs::read(&cached) {
        return Ok((bytes, true, false));
    }
    let rel = job.fit_file.as_ref().ok_or_else(|| not_done(job))?;
    let fit_path = store.path(rel);
    let cad_path = store.path(&job.cad_file);
    let names = [
        (fit_path.display().to_string(), "the fit".to_string()),
        (cad_path.display().to_string(), job.cad_name.clone()),
    ];
    let unprocessable = |e: &(dyn std::error::Error + 'static)| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            client_message(&one_line(e), &names),
        )
    };
    let cad = crate::io::read_mesh(&cad_path)
        .map_err(|e| unprocessable(&e))?
        .mesh;
    let (_tmp, out) = compensate_to_stl(store, &cad, &fit_path, q, budget, &unprocessable)?;
    let bytes =
        std::fs::read(&out).map_err(|e| ApiError::internal(format!("{}: {e}", out.display())))?;
    let stored = (bytes.len() as u64) <= budget.compensated_cache_bytes
        && std::fs::rename(&out, &cached).is_ok();
    if stored {
        evict_oldest(&folder, budget.compensated_cache_bytes, &cached);
    }
    Ok((bytes, false, stored))
}

/// `warpfit compensate --cad CAD --fit FIT -o OUT.stl` within the server's triangle budget,
/// the STL written into a temporary folder of the store: (the folder, the STL's path).
/// `unprocessable` words the errors of the fit and the mesh for the client.
pub(super) fn compensate_to_stl(
    store: &Store,
    cad: &crate::geometry::mesh::TriMesh,
    fit_path: &Path,
    q: &Compensation,
    budget: &Budget,
    unprocessable: &dyn Fn(&(dyn std::error::Error + 'static)) -> ApiError,
) -> Result<(tempfile::TempDir, PathBuf), ApiError> {
    use crate::produce::compensation::{
        compensate, plan, plan::read_fits, CompensateOptions, PlanOptions,
    };
    let fits = read_fits(&[fit_path]).map_err(|e| unprocessable(&e))?;
    let plan = plan(
        &fits,
        &PlanOptions {
            factors: q.factors.clone(),
            drop: Vec::new(),
        },
    )
    .map_err(|e| unprocessable(&e))?;
    let opts = CompensateOptions {
        method: q.method,
        tolerance: q.tolerance,
        max_triangles: budget.max_triangles,
    };
    let comp = compensate(cad, &plan.compensation, &opts).map_err(|e| match e {
        crate::produce::compensation::CompensationError::TooManyTriangles { .. } => ApiError::bad_field(
            "tolerance",
            format!(
                "tolerance={}: the compensated mesh would need more than this server's budget of {} triangles (raise the tolerance)",
                q.tolerance, budget.max_triangles
            ),
        ),
        e => unprocessable(&e),
    })?;
    let tmp = tempfile::tempdir_in(store.folder("tmp")).map_err(ApiError::internal)?;
    let out = tmp.path().join("compensated.stl");
    crate::io::write_stl(&out, &comp.mesh).map_err(|e| ApiError::internal(one_line(&e)))?;
    Ok((tmp, out))
}

/// Removes the oldest files of `folder` (by modification time) until the rest fit in
/// `budget` bytes; `keep` stays.
pub fn evict_oldest(folder: &Path, budget: u64, keep: &Path) {
    let Ok(entries) = std::fs::read_dir(folder) else {
        return;
    };
    let mut files: Vec<(std::time::SystemTime, u64, PathBuf)> = entries
        .flatten()
        .filter_map(|e| {
            let m = e.metadata().ok()?;
            if !m.is_file() {
                return None;
            }
            Some((m.modified().ok()?, m.len(), e.path()))
        })
        .collect();
    let mut total: u64 = files.iter().map(|f| f.1).sum();
    files.sort();
    for (_, len, path) in files {
        if total <= budget {
            break;
        }
        if path != keep && std::fs::remove_file(&path).is_ok() {
            total = total.saturating_sub(len);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn options(q: &str) -> Result<Compensation, ApiError> {
        let mut p = Params::parse(q).unwrap();
        let c = Compensation::from_query(&mut p)?;
        p.finish()?;
        Ok(c)
    }

    #[test]
    fn the_bounds_name_their_parameter() {
        let field = |q: &str| options(q).err().and_then(|e| e.field);
        assert_eq!(field("tolerance=1e-6").as_deref(), Some("tolerance"));
        assert_eq!(field("tolerance=0.0009").as_deref(), Some("tolerance"));
        assert_eq!(field("tolerance=abc").as_deref(), Some("tolerance"));
        assert_eq!(field("factor=curling:2").as_deref(), Some("factor"));
        assert_eq!(field("factor=curling=2.5").as_deref(), Some("factor"));
        assert_eq!(field("method=guess").as_deref(), Some("method"));
        assert_eq!(
            field("tolerance=0.001&factor=curling=2&method=negate"),
            None
        );
        assert_eq!(
            options("").unwrap().tolerance,
            crate::produce::compensation::DEFAULT_TOLERANCE
        );
    }

    #[test]
    fn a_parameter_set_has_one_key_whatever_the_order() {
        let a = options("factor=curling=0.5,shrinkage=1").unwrap();
        let b = options("factor=shrinkage=1,curling=0.5").unwrap();
        let c = options("factor=shrinkage=1,curling=0.6").unwrap();
        assert_eq!(a.key(), b.key());
        assert_ne!(a.key(), c.key());
        assert_ne!(
            options("").unwrap().key(),
            options("method=negate").unwrap().key()
        );
        assert_eq!(a.key().len(), 16);
    }

    #[test]
    fn the_oldest_files_go_first_until_the_rest_fit() {
        let dir = tempfile::tempdir().unwrap();
        let t0 = std::time::SystemTime::now() - std::time::Duration::from_secs(100);
        let mut paths = Vec::new();
        for i in 0..4u64 {
            let p = dir.path().join(format!("f{i}.stl"));
            std::fs::write(&p, vec![0u8; 100]).unwrap();
            let f = std::fs::File::options().write(true).open(&p).unwrap();
            f.set_modified(t0 + std::time::Duration::from_secs(i * 10))
                .unwrap();
            paths.push(p);
        }
        // 400 bytes in a 250-byte budget: the two oldest go, the newest stays
        evict_oldest(dir.path(), 250, &paths[3]);
        let left: Vec<bool> = paths.iter().map(|p| p.exists()).collect();
        assert_eq!(left, vec![false, false, true, true]);
        // the kept file stays even when it alone is over the budget
        evict_oldest(dir.path(), 50, &paths[2]);
        assert_eq!(
            paths.iter().map(|p| p.exists()).collect::<Vec<_>>(),
            vec![false, false, true, false]
        );
    }
}
