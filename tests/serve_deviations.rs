//! `GET /api/fits/{id}/deviations.ply` through the real binary: a done fit serves its
//! deviation cloud, every point the fit used (its `n_points`, `n_inliers` of them inliers),
//! byte for byte what `warpfit fit --deviations` writes on the same files; the fit links
//! it; an unknown id is a 404. Read back with the tests' own PLY reader.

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

    let unknown = server.get("/api/fits/0123456789abcdef0123456789abcdef/deviations.ply");
    assert_eq!(unknown.status, 404, "{}", unknown.text());
    assert!(unknown.error().contains("no fit"), "{}", unknown.text());
    let bad = server.get("/api/fits/not-an-id/deviations.ply");
    assert_eq!(bad.status, 404, "{}", bad.text());
}
