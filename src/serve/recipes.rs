//! Recipes for production parts (INTERFACE.md "The service", issue 12 item 5):
//! `POST /api/recipes` (multipart: `cad` STL file, `factors`
//! `material=…,binder_entry_pct=…,orientation_deg=…[,scale=…]`, optional `regions` (a regions
//! JSON, as a file or text, or `auto`, the default), optional `scale`) is `warpfit recipe
//! --model MODEL --cad CAD --regions R --factors F` on the model of the stored fits (`GET
//! /api/model`, cached per change of the stored fits), then `warpfit compensate --cad CAD
//! --fit RECIPE` within the server's triangle budget. The answer is JSON: the recipe, its
//! warnings and the addresses of the two files, which stay in `store/recipes/` (within
//! `--compensated-cache-mb`, oldest evicted first) under a key of everything that made them:
//!
//! - `GET /api/recipes/{id}/recipe.json`: the recipe byte for byte as `warpfit recipe` writes it;
//! - `GET /api/recipes/{id}/compensated.stl`: the compensated STL (binary, closed).
//!
//! Both behind the token; a bad field gets a JSON 400 naming it.

use std::path::{Path, PathBuf};

use axum::extract::{FromRequest, Multipart, Path as UrlPath, Request, State};
use axum::http::StatusCode;
use axum::response::Response;
use axum::Json;

use super::files::{
    compensate_to_stl, evict_oldest, file_response, with_cache_status, Compensation,
};
use super::jobs::client_message;
use super::state::{blocking, clip, ApiError, Budget, Shared};
use super::store::{ListFilter, Store};
use super::study::model_json;
use super::upload::multipart_error;
use crate::error::one_line;
use crate::model::regions::Regions;
use crate::produce::compensation::{Method, DEFAULT_TOLERANCE};
use crate::produce::production::{production_recipe, Settings};

/// The fields of a recipe request, as posted.
#[derive(Default)]
struct RecipeForm {
    cad: Option<(String, Vec<u8>)>,
    factors: Option<String>,
    /// (the name it is shown by, the JSON text); `None` or `auto`: the proposed regions
    regions: Option<(String, String)>,
    scale: Option<String>,
}

async fn read_form(s: &Shared, req: Request) -> Result<RecipeForm, ApiError> {
    let max = s.budget.max_upload;
    let mut mp = Multipart::from_request(req, &()).await.map_err(|e| {
        ApiError::bad(format!(
            "expected a multipart/form-data upload (fields cad, factors, regions, scale): {}",
            e.body_text()
        ))
    })?;
    let mut form = RecipeForm::default();
    while let Some(field) = mp.next_field().await.map_err(|e| multipart_error(e, max))? {
        let name = field.name().unwrap_or("").to_string();
        let file_name = field.file_name().map(str::to_string);
        let bytes = field.bytes().await.map_err(|e| multipart_error(e, max))?;
        let text = || {
            String::from_utf8(bytes.to_vec()).map_err(|_| {
                ApiError::bad_field(&name, format!("field '{name}' is not UTF-8 text"))
            })
        };
        let twice = || ApiError::bad_field(&name, format!("field '{name}' is given twice"));
        match name.as_str() {
            "cad" => {
                let shown = file_name
                    .as_deref()
                    .map(|n| n.rsplit(['/', '\\']).next().unwrap_or(n).to_string())
                    .filter(|n| !n.trim().is_empty())
                    .unwrap_or_else(|| "cad.stl".into());
                if form.cad.replace((clip(&shown), bytes.to_vec())).is_some() {
                    return Err(twice());
                }
            }
            "factors" => {
                if form.factors.replace(text()?).is_some() {
                    return Err(twice());
                }
            }
            "regions" => {
                let shown = file_name.map_or_else(|| "the regions field".into(), |n| clip(&n));
                if form.regions.replace((shown, text()?)).is_some() {
                    return Err(twice());
                }
            }
            "scale" => {
                if form.scale.replace(text()?).is_some() {
                    return Err(twice());
                }
            }
            other => {
                return Err(ApiError::bad_field(
                    other,
                    format!(
                        "unknown field '{}' (fields: cad, factors, regions, scale)",
                        clip(other)
                    ),
                ))
            }
        }
    }
    Ok(form)
}

/// The settings from `factors` and the optional `scale` (which may not repeat one in
/// `factors`).
fn settings_of(form: &RecipeForm) -> Result<Settings, ApiError> {
    let factors = form
        .factors
        .as_deref()
        .ok_or_else(|| ApiError::bad_field("factors", "the field 'factors' is missing (material=…,binder_entry_pct=…,orientation_deg=…[,scale=…])"))?;
    let mut settings =
        Settings::parse(factors).map_err(|e| ApiError::bad_field("factors", one_line(&e)))?;
    if let Some(text) = &form.scale {
        let s: f64 = text
            .trim()
            .parse()
            .ok()
            .filter(|s: &f64| s.is_finite() && *s > 0.0)
            .ok_or_else(|| {
                ApiError::bad_field(
                    "scale",
                    format!("scale = '{}' is not a positive number", clip(text.trim())),
                )
            })?;
        if settings.scale.is_some() {
            return Err(ApiError::bad_field(
                "scale",
                "scale is given both in 'factors' and as the field 'scale'",
            ));
        }
        settings.scale = Some(s);
    }
    Ok(settings)
}

/// A key of everything that makes the answer: 16 hex digits of FNV-1a.
fn key_of(parts: &[&[u8]]) -> String {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for p in parts {
        for b in (p.len() as u64).to_le_bytes().iter().chain(p.iter()) {
            h ^= u64::from(*b);
            h = h.wrapping_mul(0x0100_0000_01b3);
        }
    }
    format!("{h:016x}")
}

/// What the answer says besides the files.
#[derive(serde::Serialize, serde::Deserialize)]
struct Answer {
    id: String,
    recipe: serde_json::Value,
    regions: Vec<String>,
    extrapolated: bool,
    warnings: Vec<String>,
    recipe_url: String,
    compensated_url: String,
}

/// The recipe and the compensated STL of a form, through `store/recipes/`: (answer, hit).
fn make_recipe(
    store: &Store,
    budget: &Budget,
    form: RecipeForm,
) -> Result<(Vec<u8>, bool), ApiError> {
    let settings = settings_of(&form)?;
    let (cad_name, cad_bytes) = form
        .cad
        .as_ref()
        .ok_or_else(|| ApiError::bad_field("cad", "the field 'cad' (an STL file) is missing"))?;
    let regions_text = form
        .regions
        .as_ref()
        .filter(|(_, t)| t.trim() != "auto" && !t.trim().is_empty());
    let (model_bytes, _) = model_json(store, &ListFilter::default())?;
    let settings_text = format!("{settings:?}");
    let key = key_of(&[
        &model_bytes,
        cad_bytes,
        settings_text.as_bytes(),
        regions_text.map_or(b"auto".as_slice(), |(_, t)| t.as_bytes()),
    ]);
    let folder = store.folder("recipes");
    let answer_path = folder.join(format!("{key}.answer.json"));
    if let (Ok(bytes), true, true) = (
        std::fs::read(&answer_path),
        folder.join(format!("{key}.recipe.json")).exists(),
        folder.join(format!("{key}.stl")).exists(),
    ) {
        return Ok((bytes, true));
    }

    let tmp = tempfile::tempdir_in(store.folder("tmp")).map_err(ApiError::internal)?;
    let cad_path = tmp.path().join("cad.stl");
    std::fs::write(&cad_path, cad_bytes).map_err(ApiError::internal)?;
    let cad = crate::io::read_mesh(&cad_path)
        .map_err(|e| {
            let names = [(cad_path.display().to_string(), cad_name.clone())];
            ApiError::bad_field("cad", client_message(&one_line(&e), &names))
        })?
        .mesh;
    let regions = match regions_text {
        Some((shown, text)) => Some(
            Regions::parse(Path::new(shown), text)
                .map_err(|e| ApiError::bad_field("regions", one_line(&e)))?,
        ),
        None => None,
    };
    let model: crate::produce::regression::ModelFile = serde_json::from_slice(&model_bytes)
        .map_err(|e| ApiError::internal(format!("the cached model: {e}")))?;
    let r = production_recipe(&model, &cad, regions.as_ref(), &settings, None).map_err(|e| {
        use crate::produce::production::ProductionError as P;
        match &e {
            P::Settings { .. } | P::Material(_) => ApiError::bad_field("factors", one_line(&e)),
            P::Regions(_) => ApiError::bad_field("regions", one_line(&e)),
            P::Empty(_) => ApiError::new(StatusCode::UNPROCESSABLE_ENTITY, one_line(&e)),
        }
    })?;
    let recipe_path = tmp.path().join("recipe.json");
    r.fit
        .write(&recipe_path)
        .map_err(|e| ApiError::internal(one_line(&e)))?;
    let names = [
        (recipe_path.display().to_string(), "the recipe".to_string()),
        (cad_path.display().to_string(), cad_name.clone()),
    ];
    let unprocessable = |e: &(dyn std::error::Error + 'static)| {
        ApiError::new(
            StatusCode::UNPROCESSABLE_ENTITY,
            client_message(&one_line(e), &names),
        )
    };
    let options = Compensation {
        method: Method::Invert,
        tolerance: DEFAULT_TOLERANCE,
        factors: Default::default(),
    };
    let (_stl_tmp, stl_path) =
        compensate_to_stl(store, &cad, &recipe_path, &options, budget, &unprocessable)?;

    let answer = Answer {
        id: key.clone(),
        recipe: serde_json::to_value(&r.fit).map_err(ApiError::internal)?,
        regions: r.regions.regions.iter().map(|g| g.name.clone()).collect(),
        extrapolated: r.extrapolated,
        warnings: r.warnings.clone(),
        recipe_url: format!("/api/recipes/{key}/recipe.json"),
        compensated_url: format!("/api/recipes/{key}/compensated.stl"),
    };
    let bytes = serde_json::to_vec_pretty(&answer).map_err(ApiError::internal)?;
    std::fs::create_dir_all(&folder).map_err(ApiError::internal)?;
    let keep = folder.join(format!("{key}.stl"));
    for (from, to) in [
        (recipe_path, folder.join(format!("{key}.recipe.json"))),
        (stl_path, keep.clone()),
    ] {
        std::fs::rename(&from, &to).map_err(ApiError::internal)?;
    }
    crate::io::write_atomic(&answer_path, &bytes).map_err(|e| ApiError::internal(one_line(&e)))?;
    evict_oldest(&folder, budget.compensated_cache_bytes, &keep);
    Ok((bytes, false))
}

/// `POST /api/recipes`.
pub async fn post_recipe(State(s): State<Shared>, req: Request) -> Result<Response, ApiError> {
    let form = read_form(&s, req).await?;
    let (store, budget) = (s.store.clone(), s.budget.clone());
    let (bytes, hit) = blocking(move || make_recipe(&store, &budget, form)).await?;
    let body: serde_json::Value =
        serde_json::from_slice(&bytes).map_err(|e| ApiError::internal(format!("answer: {e}")))?;
    let mut r = axum::response::IntoResponse::into_response(Json(body));
    r = with_cache_status(r, hit, !hit);
    Ok(r)
}

/// `GET /api/recipes/{id}/{recipe.json, compensated.stl}`.
pub async fn get_recipe_file(
    State(s): State<Shared>,
    UrlPath((id, file)): UrlPath<(String, String)>,
) -> Result<Response, ApiError> {
    let known_id = id.len() == 16 && id.bytes().all(|b| b.is_ascii_hexdigit());
    let (suffix, kind) = match file.as_str() {
        "recipe.json" => ("recipe.json", "application/json"),
        "compensated.stl" => ("stl", "model/stl"),
        _ => {
            return Err(ApiError::not_found(format!(
                "no file '{}' (recipe.json, compensated.stl)",
                clip(&file)
            )))
        }
    };
    let path: PathBuf = s.store.folder("recipes").join(format!("{id}.{suffix}"));
    let bytes = match known_id {
        true => tokio::fs::read(&path).await.ok(),
        false => None,
    }
    .ok_or_else(|| {
        ApiError::not_found(format!(
            "no recipe '{}' (unknown, or evicted from the cache: post it again)",
            clip(&id)
        ))
    })?;
    Ok(file_response(bytes, kind, format!("recipe-{id}-{file}")))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn form(factors: &str, scale: Option<&str>) -> RecipeForm {
        RecipeForm {
            factors: Some(factors.into()),
            scale: scale.map(str::to_string),
            ..RecipeForm::default()
        }
    }

    #[test]
    fn settings_come_from_factors_and_scale_and_bad_ones_name_their_field() {
        let f = "material=PolyPor,binder_entry_pct=15,orientation_deg=0";
        let s = settings_of(&form(f, Some(" 1.5 "))).unwrap();
        assert_eq!(s.scale, Some(1.5));
        assert_eq!(s.material, "PolyPor");
        assert_eq!(settings_of(&form(f, None)).unwrap().scale, None);
        for (factors, scale, field) in [
            (
                "material=PolyPor,binder_entry_pct=x,orientation_deg=0",
                None,
                "factors",
            ),
            (f, Some("-1"), "scale"),
            (f, Some("NaN"), "scale"),
            (&format!("{f},scale=2") as &str, Some("1"), "scale"),
        ] {
            let e = settings_of(&form(factors, scale)).unwrap_err();
            assert_eq!(e.status, StatusCode::BAD_REQUEST);
            assert_eq!(e.field.as_deref(), Some(field), "{}", e.message);
        }
        let e = settings_of(&RecipeForm::default()).unwrap_err();
        assert_eq!(e.field.as_deref(), Some("factors"));
    }

    #[test]
    fn the_key_tells_every_input_apart() {
        let a = key_of(&[b"ab", b"c"]);
        assert_eq!(a.len(), 16);
        assert_eq!(a, key_of(&[b"ab", b"c"]));
        assert_ne!(a, key_of(&[b"a", b"bc"]));
        assert_ne!(a, key_of(&[b"ab", b"d"]));
    }
}
