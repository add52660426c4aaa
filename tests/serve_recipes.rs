//! `POST /api/recipes` and the scan formats of `POST /api/fits`, through the real binary on a
//! free port with a temporary data folder (the helpers of `tests/serve.rs`):
//!
//! - the bar's scan posted at six process settings, as XYZ, PCD and OBJ (the formats the CLI
//!   reads): every fit is done and the PCD and OBJ fits equal the XYZ fit of the same points;
//!   a height-grid CSV gets a 400 that says what it is (the service takes no grid pitch);
//! - a recipe posted for the bar at a new setting equals `warpfit recipe` on the service's
//!   model (`GET /api/model`) byte for byte, and its STL is `warpfit compensate`'s of that
//!   recipe, closed; posted again it comes from the cache;
//! - without the token 401; a bad factor, scale, regions file, CAD or field a JSON 400
//!   naming the field; an unknown recipe 404.

mod service;

use std::path::Path;
use std::time::Duration;

use service::*;

/// The points of `scan.xyz` as an ASCII PCD and as an OBJ point cloud (the same numbers).
fn other_formats(dir: &Path) -> (Vec<u8>, Vec<u8>) {
    let text = String::from_utf8(read(dir, "scan.xyz")).unwrap();
    let lines: Vec<&str> = text
        .lines()
        .filter(|l| !l.trim().is_empty() && !l.starts_with('#'))
        .collect();
    let mut pcd = format!(
        "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 8 8 8\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA ascii\n",
        n = lines.len()
    );
    let mut obj = String::from("# the bar's scan as vertices\n");
    for l in &lines {
        pcd.push_str(l);
        pcd.push('\n');
        obj.push_str(&format!("v {l}\n"));
    }
    (pcd.into_bytes(), obj.into_bytes())
}

fn post_recipe(server: &Server, fields: &[Field], token: Option<&str>) -> Resp {
    let (ct, body) = multipart(fields);
    let mut headers = vec![("Content-Type", ct)];
    if let Some(t) = token {
        headers.push(("Authorization", format!("Bearer {t}")));
    }
    http(&server.addr, "POST", "/api/recipes", &headers, &body, false)
}

fn get_token(server: &Server, path: &str) -> Resp {
    http(
        &server.addr,
        "GET",
        path,
        &[("Authorization", format!("Bearer {TOKEN}"))],
        &[],
        false,
    )
}

const NEW_SETTING: &str = "material=PolyPor,binder_entry_pct=12,orientation_deg=45";

#[test]
fn a_posted_recipe_is_warpfit_recipes_and_its_stl_warpfit_compensates() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &["--token", TOKEN]);
    let (pcd, obj) = other_formats(dir);

    // the study: binder 10/15/20 % × orientation 0/90°, twice each; the first setting's
    // scan also as PCD and OBJ
    let mut ids = Vec::new();
    for i in 0..12 {
        let (b, o) = ([10, 15, 20][i % 3], [0, 90][i / 3 % 2]);
        let mut fields = bar_fields(dir);
        fields.pop();
        fields.push(Field::Text(
            "factors",
            format!("material=PolyPor,binder_entry_pct={b},orientation_deg={o},scale=1"),
        ));
        ids.push(accepted(&server.post_fit(&fields, Some(TOKEN))));
    }
    let mut format_ids = Vec::new();
    for (name, bytes) in [("scan.pcd", pcd), ("scan.obj", obj)] {
        let mut fields = bar_fields(dir);
        fields[1] = Field::File("scan", name.into(), bytes);
        let r = server.post_fit(&fields, Some(TOKEN));
        assert_eq!(r.status, 202, "{name}: {}", r.text());
        format_ids.push((name, accepted(&r)));
    }
    // a height grid needs the CLI's --grid-pitch, which the service does not take: a 400
    // that says what the file is
    let grid: String = (0..10)
        .map(|r| {
            (0..20)
                .map(|c| format!("{}", 1.0 + 0.01 * (r * c) as f64))
                .collect::<Vec<_>>()
                .join(",")
                + "\n"
        })
        .collect();
    let mut fields = bar_fields(dir);
    fields[1] = Field::File("scan", "grid.csv".into(), grid.into_bytes());
    let r = server.post_fit(&fields, Some(TOKEN));
    assert_eq!(r.status, 400, "{}", r.text());
    assert!(r.text().contains("height grid of 10×20"), "{}", r.text());
    let xyz_fit = {
        // the XYZ fit at the default factors (bar_fields' setting)
        let id = accepted(&server.post_fit(&bar_fields(dir), Some(TOKEN)));
        let v = server.wait(&id, Duration::from_secs(240));
        assert_eq!(v["status"], "done", "{v}");
        v["fit"]["effects"].clone()
    };
    for (name, id) in &format_ids {
        let v = server.wait(id, Duration::from_secs(240));
        assert_eq!(v["status"], "done", "{name}: {v}");
        assert_eq!(
            v["fit"]["effects"], xyz_fit,
            "{name}: the fit differs from the XYZ fit of the same points"
        );
    }
    for id in &ids {
        assert_eq!(server.wait(id, Duration::from_secs(240))["status"], "done");
    }

    // the model, and warpfit recipe + compensate on it
    let model = get_token(&server, "/api/model");
    assert_eq!(model.status, 200, "{}", model.text());
    std::fs::write(dir.join("model.json"), &model.body).unwrap();
    cli_ok(
        dir,
        &[
            "recipe",
            "--model",
            "model.json",
            "--cad",
            "bar.stl",
            "--regions",
            "auto",
            "--factors",
            &format!("{NEW_SETTING},scale=1.2"),
            "-o",
            "recipe.json",
        ],
    );
    cli_ok(
        dir,
        &[
            "compensate",
            "--cad",
            "bar.stl",
            "--fit",
            "recipe.json",
            "-o",
            "compensated.stl",
        ],
    );

    let fields = |extra: Vec<Field>| {
        let mut f = vec![
            Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
            Field::Text("factors", NEW_SETTING.into()),
        ];
        f.extend(extra);
        f
    };
    let good = || {
        fields(vec![
            Field::Text("regions", "auto".into()),
            Field::Text("scale", "1.2".into()),
        ])
    };
    let r = post_recipe(&server, &good(), Some(TOKEN));
    assert_eq!(r.status, 200, "{}", r.text());
    assert_eq!(r.header("cache-status"), Some("warpfit; fwd=miss; stored"));
    let answer: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    let cli_recipe = read(dir, "recipe.json");
    let cli_json: serde_json::Value = serde_json::from_slice(&cli_recipe).unwrap();
    assert_eq!(answer["recipe"], cli_json, "the answer's recipe");
    assert!(answer["regions"].as_array().is_some_and(|a| !a.is_empty()));
    let served = get_token(&server, answer["recipe_url"].as_str().unwrap());
    assert_eq!(served.status, 200, "{}", served.text());
    assert!(
        served.body == cli_recipe,
        "the service's recipe differs from warpfit recipe's:\n{}\n---\n{}",
        served.text(),
        String::from_utf8_lossy(&cli_recipe)
    );
    let stl = get_token(&server, answer["compensated_url"].as_str().unwrap());
    assert_eq!(stl.status, 200, "{}", stl.text());
    assert!(
        stl.body == read(dir, "compensated.stl"),
        "the service's compensated STL differs from warpfit compensate's"
    );
    std::fs::write(dir.join("served.stl"), &stl.body).unwrap();
    let mesh = warpfit::io::read_mesh(&dir.join("served.stl"))
        .unwrap()
        .mesh;
    assert!(mesh.is_closed(), "the compensated STL is not closed");
    // again: from the cache, the same answer
    let again = post_recipe(&server, &good(), Some(TOKEN));
    assert_eq!(again.header("cache-status"), Some("warpfit; hit"));
    assert!(again.body == r.body);

    // without the token
    let r = post_recipe(&server, &good(), None);
    assert_eq!(r.status, 401, "{}", r.text());
    let r = server.get(answer["compensated_url"].as_str().unwrap());
    assert_eq!(r.status, 401, "{}", r.text());
    // bad fields: JSON 400 naming the field
    let bad = |f: Vec<Field>, field: &str, says: &str| {
        let r = post_recipe(&server, &f, Some(TOKEN));
        assert_eq!(r.status, 400, "{field}: {}", r.text());
        let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
        assert_eq!(v["field"], field, "{v}");
        let e = v["error"].as_str().unwrap();
        assert!(e.contains(says) && !e.contains('\n'), "{field}: {e}");
    };
    bad(
        vec![
            Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
            Field::Text(
                "factors",
                "material=PolyPor,binder_entry_pct=lots,orientation_deg=45".into(),
            ),
        ],
        "factors",
        "binder_entry_pct = 'lots' is not a finite number",
    );
    bad(
        vec![
            Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
            Field::Text(
                "factors",
                "material=Unobtainium,binder_entry_pct=12,orientation_deg=45".into(),
            ),
        ],
        "factors",
        "Unobtainium",
    );
    bad(
        fields(vec![Field::Text("scale", "-2".into())]),
        "scale",
        "not a positive number",
    );
    bad(
        fields(vec![Field::File(
            "regions",
            "mine.json".into(),
            b"{\"regions\": 3}".to_vec(),
        )]),
        "regions",
        "mine.json",
    );
    bad(
        vec![
            Field::File("cad", "part.stl".into(), b"solid x\nendsolid".to_vec()),
            Field::Text("factors", NEW_SETTING.into()),
        ],
        "cad",
        "part.stl",
    );
    bad(
        fields(vec![Field::Text("colour", "red".into())]),
        "colour",
        "unknown field",
    );
    bad(
        vec![Field::Text("factors", NEW_SETTING.into())],
        "cad",
        "missing",
    );
    let r = get_token(&server, "/api/recipes/0123456789abcdef/compensated.stl");
    assert_eq!(r.status, 404, "{}", r.text());
    server.assert_up();
}
