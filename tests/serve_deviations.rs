//! `GET /api/fits/{id}/deviations.ply` through the real binary: a done fit serves its
//! deviation cloud, every point the fit used (its `n_points`, `n_inliers` of them inliers),
//! byte for byte what `warpfit fit --deviations` writes on the same files; the fit links
//! it; an unknown id is a 404. Read back with the tests' own PLY reader. Beside it the scene
//! of the fit page's 3D view, `view.bin`: read by its layout (INTERFACE.md), the same points
//! with the same deviations as the cloud, the CAD's triangles, a 404 for an unknown id.

mod common;
mod service;

use std::time::Duration;

use service::*;

#[test]
fn a_done_fit_serves_its_deviation_cloud() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]);
    let id = accepted(&server.post_fit(&bar_fields(dir), None));
    let done = server.wait(&id, Duration::from_secs(120));
    assert_eq!(done["status"], "done", "{done}");
    let link = format!("/api/fits/{id}/deviations.ply");
    assert_eq!(
        done["links"]["deviations"],
        link.as_str(),
        "{}",
        done["links"]
    );

    let r = server.get(&link);
    assert_eq!(r.status, 200, "{}", r.text());
    let ply = common::ply::parse(&r.body);
    assert_eq!(ply.format, "binary_little_endian");
    let v = ply.element("vertex");
    let n_points = done["fit"]["residual"]["n_points"].as_u64().unwrap() as usize;
    let n_inliers = done["fit"]["residual"]["n_inliers"].as_u64().unwrap() as usize;
    assert_eq!(v.count, n_points);
    let inliers = v
        .column("scalar_inlier")
        .iter()
        .filter(|&&f| f == 1.0)
        .count();
    assert_eq!(inliers, n_inliers);

    // what the command line writes on the same files
    cli_fit_bar(dir, &["--deviations", "cli.ply"]);
    assert!(
        r.body == read(dir, "cli.ply"),
        "the service's deviation cloud differs from warpfit fit --deviations'"
    );

    // the 3D view's scene: every point (fewer than 300,000), as the cloud has them
    assert_eq!(
        done["links"]["view"],
        format!("/api/fits/{id}/view.bin").as_str()
    );
    let scene = server.get(&format!("/api/fits/{id}/view.bin"));
    assert_eq!(scene.status, 200, "{}", scene.text());
    let (header, arrays) = view_scene(&scene.body);
    assert_eq!(header["points"].as_u64().unwrap() as usize, n_points);
    assert_eq!(header["units"], "mm");
    let wide = |name: &str| -> Vec<f64> { arrays[name].iter().map(|&f| f64::from(f)).collect() };
    assert_eq!(wide("points.deviation"), v.column("scalar_deviation"));
    assert_eq!(wide("points.residual"), v.column("scalar_residual"));
    assert_eq!(
        wide("points.position")[0..3],
        [v.column("x")[0], v.column("y")[0], v.column("z")[0]]
    );
    assert_eq!(
        arrays["nominal.index"].len(),
        3 * 12,
        "the bar's 12 triangles"
    );
    assert!(header["meshes"][1]["name"] == "fitted", "{header}");
    let unknown = server.get("/api/fits/0123456789abcdef0123456789abcdef/view.bin");
    assert_eq!(unknown.status, 404, "{}", unknown.text());

    let unknown = server.get("/api/fits/0123456789abcdef0123456789abcdef/deviations.ply");
    assert_eq!(unknown.status, 404, "{}", unknown.text());
    assert!(unknown.error().contains("no fit"), "{}", unknown.text());
    let bad = server.get("/api/fits/not-an-id/deviations.ply");
    assert_eq!(bad.status, 404, "{}", bad.text());
}

/// The scene's header and its arrays (every type read as f32: the tests compare f32 columns
/// and count the rest), by the layout INTERFACE.md states.
fn view_scene(
    bytes: &[u8],
) -> (
    serde_json::Value,
    std::collections::HashMap<String, Vec<f32>>,
) {
    assert_eq!(&bytes[..4], b"WFV1");
    let len = u32::from_le_bytes(bytes[4..8].try_into().unwrap()) as usize;
    let header: serde_json::Value = serde_json::from_slice(&bytes[8..8 + len]).unwrap();
    let mut at = 8 + len;
    let mut arrays = std::collections::HashMap::new();
    for a in header["arrays"].as_array().unwrap() {
        let n = a["count"].as_u64().unwrap() as usize;
        let values: Vec<f32> = match a["type"].as_str().unwrap() {
            "f32" => bytes[at..at + 4 * n]
                .chunks_exact(4)
                .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
                .collect(),
            "u32" => bytes[at..at + 4 * n]
                .chunks_exact(4)
                .map(|c| u32::from_le_bytes(c.try_into().unwrap()) as f32)
                .collect(),
            _ => bytes[at..at + n].iter().map(|&b| f32::from(b)).collect(),
        };
        at += if a["type"] == "u8" { n } else { 4 * n };
        at = at.next_multiple_of(4);
        arrays.insert(a["name"].as_str().unwrap().to_string(), values);
    }
    assert_eq!(at, bytes.len());
    (header, arrays)
}
