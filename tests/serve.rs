//! `warpfit serve` through the real binary on a free port with a temporary data folder
//! (SQLite), spoken to over raw HTTP/1.1 (a curl-style multipart post):
//!
//! - a posted scan comes back as the fit file `warpfit fit` writes on the same files, byte
//!   for byte (the upload names equal the CLI's paths, so not even a name differs), and the
//!   compensated STL is `warpfit compensate`'s, then from the cache;
//! - 20 fits posted at once all complete, each identical to the others, and the database
//!   rows and the stored files agree one to one; the model and table are computed once per
//!   change of the stored fits;
//! - `kill -9` during a fit, then a restart: that job runs again and is done, the queued one
//!   behind it runs, no file is left without a row;
//! - SIGTERM during a fit: the fit ends within the grace time and is `done`; with no grace it
//!   goes back to the queue and is `done` after the restart;
//! - oversize (announced or streamed), malformed, unauthorised, over-bound and made-up
//!   requests get 413/400/401/404 as JSON with the CLI's message where there is one, a full
//!   queue 503, and the server keeps answering;
//! - the login cookie, the token from a file or the environment, DELETE, retention,
//!   `/healthz` and the request log.
//!
//! PostgreSQL and two processes: `tests/serve_pg.rs`.

mod service;

use std::path::Path;
use std::time::{Duration, Instant};

use service::*;

#[test]
fn a_posted_scan_fits_to_the_last_digit_as_warpfit_fit() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]);
    let id = accepted(&server.post_fit(&bar_fields(dir), None));
    let part_id = accepted(&server.post_fit(
        &[
            Field::Text("part", "tensile-bar".into()),
            Field::File("scan", "scan.xyz".into(), read(dir, "scan.xyz")),
            Field::Text("effects", "curling".into()),
        ],
        None,
    ));
    let done = server.wait(&id, Duration::from_secs(120));
    assert_eq!(done["status"], "done", "{done}");
    assert_eq!(done["progress"], 1.0);

    cli_fit_bar(dir, &[]);
    let cli_bytes = read(dir, "cli.json");
    let served = server.get(&format!("/api/fits/{id}/fit.json"));
    assert_eq!(served.status, 200);
    assert!(
        served.body == cli_bytes,
        "the service's fit file differs from warpfit fit's:\n{}\n---\n{}",
        served.text(),
        String::from_utf8_lossy(&cli_bytes)
    );
    // the poll's fit is the same file
    let cli_fit: serde_json::Value = serde_json::from_slice(&cli_bytes).unwrap();
    for key in ["effects", "registration", "views", "residual", "factors"] {
        assert_eq!(done["fit"][key], cli_fit[key], "poll fit.{key}");
    }
    for kind in ["deviation", "profile", "histogram"] {
        let png = server.get(&format!("/api/fits/{id}/{kind}.png"));
        assert_eq!(png.status, 200, "{kind}");
        assert!(
            png.body.starts_with(b"\x89PNG\r\n\x1a\n"),
            "{kind} is no PNG"
        );
    }
    // compensation: the STL warpfit compensate writes from the CLI's fit
    cli_ok(
        dir,
        &[
            "compensate",
            "--cad",
            "bar.stl",
            "--fit",
            "cli.json",
            "-o",
            "comp.stl",
        ],
    );
    let comp = server.get(&format!("/api/fits/{id}/compensated.stl"));
    assert_eq!(comp.status, 200, "{}", comp.text());
    assert!(
        comp.body == read(dir, "comp.stl"),
        "compensated STL differs"
    );
    assert_eq!(
        comp.header("cache-status"),
        Some("warpfit; fwd=miss; stored")
    );
    // the same parameter set again: from the cache, the same bytes
    let again = server.get(&format!("/api/fits/{id}/compensated.stl"));
    assert_eq!(again.header("cache-status"), Some("warpfit; hit"));
    assert!(again.body == comp.body);
    // a reference part by name: the CLI on `warpfit part`'s STL, only the CAD's name differs
    let out = cli(dir, &["part", "tensile-bar", "-o", "tb.stl"]);
    assert!(out.status.success());
    cli_ok(
        dir,
        &[
            "fit",
            "--cad",
            "tb.stl",
            "--scan",
            "scan.xyz",
            "--effects",
            "curling",
            "-o",
            "part.json",
            "-q",
            "--no-plots",
        ],
    );
    assert_eq!(
        server.wait(&part_id, Duration::from_secs(120))["status"],
        "done"
    );
    let served = server.get(&format!("/api/fits/{part_id}/fit.json")).text();
    let cli_text = String::from_utf8(read(dir, "part.json")).unwrap();
    assert_eq!(
        served.replace("\"cad\": \"tensile-bar\"", "\"cad\": \"tb.stl\""),
        cli_text
    );
    // the list and its filters
    let all = server.json("/api/fits");
    assert_eq!(all.as_array().map(Vec::len), Some(2), "{all}");
    assert!(all[0].get("fit").is_none(), "the list carries no fit");
    // pages: one at a time, the total in a header
    let first = server.get("/api/fits?limit=1");
    assert_eq!(first.header("x-total-count"), Some("2"));
    let first: serde_json::Value = serde_json::from_slice(&first.body).unwrap();
    let second = server.json("/api/fits?limit=1&offset=1");
    assert_eq!(first.as_array().map(Vec::len), Some(1));
    assert_eq!(second.as_array().map(Vec::len), Some(1));
    assert_eq!(first[0]["id"], all[0]["id"]);
    assert_eq!(second[0]["id"], all[1]["id"]);
    assert_eq!(
        server.json("/api/fits?offset=2").as_array().map(Vec::len),
        Some(0)
    );
    let by_material = server.json("/api/fits?material=PolyPor");
    assert_eq!(by_material.as_array().map(Vec::len), Some(1));
    assert_eq!(by_material[0]["id"], id.as_str());
    let by_part = server.json("/api/fits?part=tensile-bar");
    assert_eq!(by_part[0]["id"], part_id.as_str());
    assert_eq!(
        server
            .json("/api/fits?since=2999-01-01")
            .as_array()
            .map(Vec::len),
        Some(0)
    );
    assert_eq!(
        server
            .json("/api/fits?since=1970-01-01")
            .as_array()
            .map(Vec::len),
        Some(2)
    );
    let page = server.get(&format!("/fits/{id}")).text();
    assert!(
        page.contains(&format!("/api/fits/{id}/deviation.png")),
        "{page}"
    );
}

fn count_files(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .unwrap()
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

/// Checks that every row has its files and every file its row; returns (jobs, status).
fn check_store(data: &Path) -> Vec<(String, String)> {
    let db = rusqlite::Connection::open_with_flags(
        data.join("warpfit.sqlite"),
        rusqlite::OpenFlags::SQLITE_OPEN_READ_ONLY,
    )
    .unwrap();
    let jobs: Vec<(String, String)> = db
        .prepare("SELECT id, status FROM jobs ORDER BY id")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let fits: Vec<(String, String)> = db
        .prepare("SELECT job_id, file FROM fits ORDER BY job_id")
        .unwrap()
        .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let scans: Vec<String> = db
        .prepare("SELECT file FROM scans ORDER BY file")
        .unwrap()
        .query_map([], |r| r.get(0))
        .unwrap()
        .collect::<Result<_, _>>()
        .unwrap();
    let done: Vec<&String> = jobs
        .iter()
        .filter(|j| j.1 == "done")
        .map(|j| &j.0)
        .collect();
    let fit_ids: Vec<&String> = fits.iter().map(|f| &f.0).collect();
    assert_eq!(done, fit_ids, "done jobs and fit rows differ");
    let store = data.join("store");
    // beside each fit file its deviation cloud and the scene of its 3D view
    let mut expect_fits: Vec<String> = fits
        .iter()
        .flat_map(|(id, _)| ["json", "deviations.ply", "view.bin"].map(|ext| format!("{id}.{ext}")))
        .collect();
    expect_fits.sort();
    assert_eq!(
        count_files(&store.join("fits")),
        expect_fits,
        "fit files vs rows"
    );
    for (_, f) in &fits {
        assert!(data.join(f).is_file(), "{f} missing");
    }
    let mut expect_plots: Vec<String> = fits
        .iter()
        .flat_map(|(id, _)| {
            ["deviation", "histogram", "lack_of_fit", "profile"].map(|k| format!("{id}.{k}.png"))
        })
        .collect();
    expect_plots.sort();
    assert_eq!(
        count_files(&store.join("plots")),
        expect_plots,
        "plots vs rows"
    );
    let scan_files: Vec<String> = scans
        .iter()
        .map(|s| s.rsplit('/').next().unwrap_or("").to_string())
        .collect();
    assert_eq!(
        count_files(&store.join("scans")),
        scan_files,
        "scan files vs rows"
    );
    let mut cads: Vec<String> = jobs.iter().map(|(id, _)| format!("{id}.stl")).collect();
    cads.sort();
    assert_eq!(count_files(&store.join("cads")), cads, "CAD files vs rows");
    jobs
}

#[test]
fn twenty_fits_posted_at_once_all_complete_and_the_store_agrees() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]);
    // one scan, six process settings (binder 10/15/20 % × orientation 0/90°)
    let setting = |i: usize| ([10, 15, 20][i % 3], [0, 90][i / 3 % 2]);
    let barrier = std::sync::Arc::new(std::sync::Barrier::new(20));
    let handles: Vec<_> = (0..20)
        .map(|i| {
            let (b, o) = setting(i);
            let mut fields = bar_fields(dir);
            fields.pop();
            fields.push(Field::Text(
                "factors",
                format!("material=PolyPor,binder_entry_pct={b},orientation_deg={o},scale=1"),
            ));
            let (ct, body) = multipart(&fields);
            let (addr, barrier) = (server.addr.clone(), barrier.clone());
            std::thread::spawn(move || {
                barrier.wait();
                http(
                    &addr,
                    "POST",
                    "/api/fits",
                    &[("Content-Type", ct)],
                    &body,
                    false,
                )
            })
        })
        .collect();
    let mut ids: Vec<String> = handles
        .into_iter()
        .map(|h| accepted(&h.join().expect("poster thread")))
        .collect();
    ids.sort();
    ids.dedup();
    assert_eq!(ids.len(), 20, "ids are not unique");
    let fits_dir = dir.join("fits");
    std::fs::create_dir(&fits_dir).unwrap();
    let mut first: Option<serde_json::Value> = None;
    for id in &ids {
        let v = server.wait(id, Duration::from_secs(240));
        assert_eq!(v["status"], "done", "{v}");
        let bytes = server.get(&format!("/api/fits/{id}/fit.json")).body;
        std::fs::write(fits_dir.join(format!("{id}.json")), &bytes).unwrap();
        let mut fit: serde_json::Value = serde_json::from_slice(&bytes).unwrap();
        fit["factors"] = serde_json::Value::Null;
        match &first {
            None => first = Some(fit),
            Some(f) => assert_eq!(*f, fit, "fit {id} differs from the first of the same scan"),
        }
    }
    let list = server.json("/api/fits?status=done");
    assert_eq!(list.as_array().map(Vec::len), Some(20));
    let jobs = check_store(data.path());
    assert_eq!(jobs.len(), 20);
    assert!(jobs.iter().all(|(_, s)| s == "done"), "{jobs:?}");
    // the study's table: `warpfit regress --fits` + `warpfit table` on the same fit files
    let grid = "material,binder_entry_pct,orientation_deg,scale\nPolyPor,12,45,1\nPolyPor,20,0,1\n";
    std::fs::write(dir.join("grid.csv"), grid).unwrap();
    cli_ok(
        dir,
        &[
            "regress",
            "--fits",
            "fits",
            "-o",
            "model.json",
            "--no-plots",
        ],
    );
    cli_ok(
        dir,
        &[
            "table",
            "--model",
            "model.json",
            "--grid",
            "grid.csv",
            "-o",
            "table.csv",
        ],
    );
    let t = http(
        &server.addr,
        "POST",
        "/api/table",
        &[("Content-Type", "text/csv".into())],
        grid.as_bytes(),
        false,
    );
    assert_eq!(t.status, 200, "{}", t.text());
    assert_eq!(t.text(), String::from_utf8(read(dir, "table.csv")).unwrap());
    let study = server.get("/study").text();
    assert!(study.contains("curling.h2_hi"), "{study}");
    // the model and table: computed once per change of the stored fits
    let m1 = server.get("/api/model");
    assert_eq!(m1.status, 200, "{}", m1.text());
    let m2 = server.get("/api/model");
    assert_eq!(m2.header("cache-status"), Some("warpfit; hit"));
    assert!(m1.body == m2.body);
    // (the study page above computed the table)
    assert_eq!(
        server.get("/api/table").header("cache-status"),
        Some("warpfit; hit")
    );
    let id = accepted(&server.post_fit(&bar_fields(dir), None));
    assert_eq!(server.wait(&id, Duration::from_secs(120))["status"], "done");
    let m3 = server.get("/api/model");
    assert_eq!(m3.header("cache-status"), Some("warpfit; fwd=miss; stored"));
    assert_eq!(
        server.get("/api/model").header("cache-status"),
        Some("warpfit; hit")
    );
    server.assert_up();
}

#[test]
fn kill_9_during_a_fit_then_restart_runs_it_again_and_the_queued_one() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let mut server = Server::start(data.path(), &["--workers", "1"]);
    // a long fit (the 338 868-point sample) and a short one queued behind it
    let long = accepted(&server.post_fit(
        &[
            Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
            Field::File(
                "scan",
                "bar-curl.ply".into(),
                std::fs::read(repo().join("scans/bar-curl.ply")).unwrap(),
            ),
            Field::Text("effects", "curling".into()),
        ],
        None,
    ));
    let short = accepted(&server.post_fit(&bar_fields(dir), None));
    let start = Instant::now();
    loop {
        let v = server.json(&format!("/api/fits/{long}"));
        if v["status"] == "running" {
            break;
        }
        assert_eq!(v["status"], "queued", "{v}");
        assert!(start.elapsed() < Duration::from_secs(60), "never started");
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_millis(300));
    assert_eq!(
        server.json(&format!("/api/fits/{long}"))["status"],
        "running",
        "too fast to kill"
    );
    assert_eq!(
        server.json(&format!("/api/fits/{short}"))["status"],
        "queued"
    );
    server.kill(); // SIGKILL
    drop(server);
    check_store(data.path());

    // the killed process's job is taken again at once (its process is gone), then the queued
    let server = Server::start(data.path(), &["--workers", "1"]);
    let v = server.wait(&long, Duration::from_secs(240));
    assert_eq!(v["status"], "done", "{v}");
    assert_eq!(v["attempts"], 2, "{v}");
    let v = server.wait(&short, Duration::from_secs(120));
    assert_eq!(v["status"], "done", "the queued job was lost: {v}");
    assert_eq!(v["attempts"], 1, "{v}");
    let jobs = check_store(data.path());
    assert_eq!(jobs.len(), 2);
    assert!(count_files(&data.path().join("store/tmp")).is_empty());
    server.assert_up();
}

#[test]
fn bad_requests_get_their_status_and_the_server_stays_up() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &["--token", TOKEN, "--max-upload-mb", "1"]);

    // no token, a wrong token: 401 (before the upload is read)
    for token in [None, Some("wrong")] {
        let r = server.post_fit(&bar_fields(dir), token);
        assert_eq!(r.status, 401, "token {token:?}: {}", r.text());
        server.assert_up();
    }
    // reading needs no token
    assert_eq!(server.json("/api/fits").as_array().map(Vec::len), Some(0));

    // over 1 MB: 413, announced by Content-Length …
    let big = vec![b'1'; 1_200_000];
    let r = server.post_fit(
        &[
            Field::Text("part", "tensile-bar".into()),
            Field::File("scan", "big.xyz".into(), big.clone()),
            Field::Text("effects", "curling".into()),
        ],
        Some(TOKEN),
    );
    assert_eq!(r.status, 413, "{}", r.text());
    assert!(r.error().contains("size limit"), "{}", r.error());
    server.assert_up();
    // … or found while streaming a body of unknown length (chunked, no Content-Length)
    let (ct, body) = multipart(&[
        Field::Text("part", "tensile-bar".into()),
        Field::File("scan", "big.xyz".into(), big.clone()),
        Field::Text("effects", "curling".into()),
    ]);
    let chunks: Vec<&[u8]> = body.chunks(64 * 1024).collect();
    let r = http_chunked(
        &server.addr,
        "/api/fits",
        &[
            ("Content-Type", ct),
            ("Authorization", format!("Bearer {TOKEN}")),
        ],
        &chunks,
    );
    assert_eq!(r.status, 413, "{}", r.text());
    assert!(r.error().contains("size limit"), "{}", r.error());
    server.assert_up();

    // malformed: the CLI's one-line message, without its "warpfit: error: " prefix
    std::fs::write(dir.join("empty.xyz"), "").unwrap();
    let cli_message = |args: &[&str]| {
        let out = cli(dir, args);
        assert!(!out.status.success());
        String::from_utf8_lossy(&out.stderr)
            .trim()
            .strip_prefix("warpfit: error: ")
            .expect("CLI error line")
            .to_string()
    };
    let cases: Vec<(Vec<Field>, String)> = vec![
        (
            vec![
                Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
                Field::File("scan", "empty.xyz".into(), Vec::new()),
                Field::Text("effects", "curling".into()),
            ],
            cli_message(&[
                "fit",
                "--cad",
                "bar.stl",
                "--scan",
                "empty.xyz",
                "--effects",
                "curling",
                "-o",
                "x.json",
            ]),
        ),
        (
            vec![
                Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
                Field::File("scan", "scan.xyz".into(), read(dir, "scan.xyz")),
                Field::Text("effects", "curling,bogus".into()),
            ],
            cli_message(&[
                "fit",
                "--cad",
                "bar.stl",
                "--scan",
                "scan.xyz",
                "--effects",
                "curling,bogus",
                "-o",
                "x.json",
            ]),
        ),
        (
            vec![
                Field::File("cad", "scan.xyz".into(), read(dir, "scan.xyz")),
                Field::File("scan", "scan.xyz".into(), read(dir, "scan.xyz")),
                Field::Text("effects", "curling".into()),
            ],
            cli_message(&[
                "fit",
                "--cad",
                "scan.xyz",
                "--scan",
                "scan.xyz",
                "--effects",
                "curling",
                "-o",
                "x.json",
            ]),
        ),
        (
            vec![
                Field::Text("part", "tensile-bar".into()),
                Field::File("scan", "scan.xyz".into(), read(dir, "scan.xyz")),
                Field::Text("effects", "curling".into()),
                Field::Text("factors", "material".into()),
            ],
            cli_message(&[
                "fit",
                "--cad",
                "bar.stl",
                "--scan",
                "scan.xyz",
                "--effects",
                "curling",
                "--factors",
                "material",
                "-o",
                "x.json",
            ])
            .replace("--factors", "factors"),
        ),
    ];
    for (fields, message) in cases {
        let r = server.post_fit(&fields, Some(TOKEN));
        assert_eq!(r.status, 400, "{}", r.text());
        assert_eq!(r.error(), message);
        server.assert_up();
    }
    assert!(!dir.join("x.json").exists());
    for (fields, expect) in [
        (vec![Field::Text("effects", "curling".into())], "'cad'"),
        (
            vec![
                Field::Text("part", "tensile-bar".into()),
                Field::Text("effects", "curling".into()),
            ],
            "'scan'",
        ),
        (
            vec![Field::Text("colour", "red".into())],
            "unknown field 'colour'",
        ),
    ] {
        let r = server.post_fit(&fields, Some(TOKEN));
        assert_eq!(r.status, 400, "{}", r.text());
        assert!(r.error().contains(expect), "{}", r.error());
    }
    // not multipart at all, and a broken multipart body
    let auth = ("Authorization", format!("Bearer {TOKEN}"));
    let r = http(
        &server.addr,
        "POST",
        "/api/fits",
        std::slice::from_ref(&auth),
        b"scan=1",
        false,
    );
    assert_eq!(r.status, 400, "{}", r.text());
    let r = http(
        &server.addr,
        "POST",
        "/api/fits",
        &[
            auth,
            ("Content-Type", "multipart/form-data; boundary=xyz".into()),
        ],
        b"--xyz\r\nContent-Disposition: form-data; name=\"scan\"; filename=\"a.xyz\"\r\n\r\n1 2 3",
        false,
    );
    assert_eq!(r.status, 400, "{}", r.text());
    server.assert_up();

    // made-up ids and files: 404
    for path in [
        "/api/fits/0123456789abcdef0123456789abcdef".to_string(),
        "/api/fits/..%2F..%2Fwarpfit.sqlite".into(),
        "/api/fits/not-an-id/fit.json".into(),
        "/fits/0123456789abcdef0123456789abcdef".into(),
        "/api/nothing".into(),
    ] {
        assert_eq!(server.get(&path).status, 404, "{path}");
    }
    // nothing was stored by any of these
    assert!(check_store(data.path()).is_empty());
    // a good post with the token is accepted, and its unknown file is 404
    let id = accepted(&server.post_fit(&bar_fields(dir), Some(TOKEN)));
    assert_eq!(
        server.get(&format!("/api/fits/{id}/secrets.txt")).status,
        404
    );
    assert_eq!(server.wait(&id, Duration::from_secs(120))["status"], "done");

    // what computes needs the token; reading stays open
    let comp = format!("/api/fits/{id}/compensated.stl");
    for path in [comp.as_str(), "/api/model", "/api/table"] {
        let r = server.get(path);
        assert_eq!(r.status, 401, "{path}: {}", r.text());
        assert!(r.error().contains("Bearer"), "{}", r.error());
    }
    let r = server.get("/study");
    assert_eq!(r.status, 401);
    assert!(r.text().contains("action=\"/login\""), "{}", r.text());
    assert_eq!(server.get(&format!("/api/fits/{id}/fit.json")).status, 200);
    assert_eq!(
        server.get(&format!("/api/fits/{id}/profile.png")).status,
        200
    );
    assert_eq!(server.get("/api/study.csv").status, 200);
    // bounds, and malformed query strings: JSON 400 naming the parameter
    let bearer = [("Authorization", format!("Bearer {TOKEN}"))];
    for (query, field) in [
        ("tolerance=1e-6", "tolerance"),
        ("tolerance=abc", "tolerance"),
        ("factor=curling=50", "factor"),
        ("method=guess", "method"),
        ("colour=red", "colour"),
    ] {
        let r = http(
            &server.addr,
            "GET",
            &format!("{comp}?{query}"),
            &bearer,
            &[],
            false,
        );
        assert_eq!(r.status, 400, "{query}: {}", r.text());
        let v: serde_json::Value = serde_json::from_slice(&r.body).expect("a JSON error");
        assert_eq!(v["field"], field, "{query}: {v}");
    }
    for (query, field) in [
        ("limit=abc", "limit"),
        ("limit=0", "limit"),
        ("offset=-3", "offset"),
        ("since=yesterday", "since"),
        ("status=sleeping", "status"),
        ("part=a&part=b", "part"),
    ] {
        let r = server.get(&format!("/api/fits?{query}"));
        assert_eq!(r.status, 400, "{query}: {}", r.text());
        let v: serde_json::Value = serde_json::from_slice(&r.body).expect("a JSON error");
        assert_eq!(v["field"], field, "{query}: {v}");
    }
    assert!(count_files(&data.path().join("store/compensated")).is_empty());
    let r = http(&server.addr, "GET", &comp, &bearer, &[], false);
    assert_eq!(r.status, 200, "{}", r.text());
    server.assert_up();
}

#[test]
fn the_triangle_budget_bounds_the_compensated_mesh() {
    let w = work();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &["--max-triangles", "100"]);
    let id = accepted(&server.post_fit(&bar_fields(w.path()), None));
    assert_eq!(server.wait(&id, Duration::from_secs(120))["status"], "done");
    let r = server.get(&format!("/api/fits/{id}/compensated.stl"));
    assert_eq!(r.status, 400, "{}", r.text());
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(v["field"], "tolerance", "{v}");
    assert!(r.error().contains("100 triangles"), "{}", r.error());
    server.assert_up();
}

/// Polls until the job runs; panics after a minute.
fn wait_running(server: &Server, id: &str) {
    let start = Instant::now();
    loop {
        let v = server.json(&format!("/api/fits/{id}"));
        if v["status"] == "running" {
            return;
        }
        assert_eq!(v["status"], "queued", "{v}");
        assert!(start.elapsed() < Duration::from_secs(60), "never started");
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn long_fields(dir: &Path) -> Vec<Field> {
    vec![
        Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
        Field::File(
            "scan",
            "bar-curl.ply".into(),
            std::fs::read(repo().join("scans/bar-curl.ply")).unwrap(),
        ),
        Field::Text("effects", "curling".into()),
    ]
}

#[test]
fn a_full_queue_gets_503() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &["--workers", "1", "--max-queue", "1"]);
    let long = accepted(&server.post_fit(&long_fields(dir), None));
    wait_running(&server, &long);
    let queued = accepted(&server.post_fit(&bar_fields(dir), None));
    let r = server.post_fit(&bar_fields(dir), None);
    assert_eq!(r.status, 503, "{}", r.text());
    assert!(r.error().contains("queue is full"), "{}", r.error());
    assert_eq!(
        server.json(&format!("/api/fits/{queued}"))["status"],
        "queued"
    );
    assert_eq!(server.json("/api/fits").as_array().map(Vec::len), Some(2));
    server.assert_up();
}

#[test]
fn sigterm_lets_the_running_fit_finish_and_without_grace_it_runs_after_the_restart() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let logs = tempfile::tempdir().unwrap();
    let log = logs.path().join("serve.err");
    let mut server = Server::start_with(data.path(), &["--workers", "1"], &[], Some(&log));
    let long = accepted(&server.post_fit(&long_fields(dir), None));
    let queued = accepted(&server.post_fit(&bar_fields(dir), None));
    wait_running(&server, &long);
    server.signal("TERM");
    let st = server.wait_exit(Duration::from_secs(150));
    assert!(
        st.is_some_and(|s| s.success()),
        "{st:?}: {}",
        server.log_text()
    );
    let text = server.log_text();
    assert!(text.contains(&format!("fit {long} done")), "{text}");
    assert!(text.contains("warpfit serve: stopped\n"), "{text}");
    drop(server);

    // after the restart: the fit running at SIGTERM is done, the queued one runs now
    let mut server = Server::start_with(
        data.path(),
        &["--workers", "1", "--grace", "0"],
        &[],
        Some(&log),
    );
    let v = server.json(&format!("/api/fits/{long}"));
    assert_eq!(
        (v["status"].as_str(), v["attempts"].as_u64()),
        (Some("done"), Some(1)),
        "{v}"
    );
    assert_eq!(
        server.wait(&queued, Duration::from_secs(120))["status"],
        "done"
    );
    // no grace: the running fit goes back to the queue, not failed
    let again = accepted(&server.post_fit(&long_fields(dir), None));
    wait_running(&server, &again);
    server.signal("TERM");
    let st = server.wait_exit(Duration::from_secs(20));
    assert!(
        st.is_some_and(|s| s.success()),
        "{st:?}: {}",
        server.log_text()
    );
    assert!(
        server.log_text().contains("go back to the queue"),
        "{}",
        server.log_text()
    );
    drop(server);
    let server = Server::start(data.path(), &["--workers", "1"]);
    let v = server.wait(&again, Duration::from_secs(240));
    assert_eq!(
        (v["status"].as_str(), v["attempts"].as_u64()),
        (Some("done"), Some(1)),
        "{v}"
    );
}

fn set_cookie(r: &Resp) -> String {
    r.header("set-cookie").unwrap_or("").to_string()
}

#[test]
fn the_login_cookie_the_token_sources_delete_retention_health_and_the_log() {
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let logs = tempfile::tempdir().unwrap();
    let log = logs.path().join("serve.err");
    let token_file = logs.path().join("token");
    std::fs::write(&token_file, format!("{TOKEN}\n")).unwrap();
    let server = Server::start_with(
        data.path(),
        &["--token-file", token_file.to_str().unwrap()],
        &[],
        Some(&log),
    );
    let health = server.json("/healthz");
    assert_eq!(
        (health["status"].as_str(), health["store"].as_str()),
        (Some("ok"), Some("sqlite"))
    );
    // the page asks for the login before its upload form
    let index = server.get("/").text();
    assert!(
        index.contains("action=\"/login\"") && !index.contains("id=\"post\""),
        "{index}"
    );
    let form = |t: &str| {
        http(
            &server.addr,
            "POST",
            "/login",
            &[("Content-Type", "application/x-www-form-urlencoded".into())],
            format!("token={t}&next=%2F").as_bytes(),
            false,
        )
    };
    let r = form("wrong");
    assert_eq!(r.status, 401);
    assert!(set_cookie(&r).is_empty());
    let r = form(TOKEN);
    assert_eq!(r.status, 303, "{}", r.text());
    let cookie = set_cookie(&r);
    for attr in ["HttpOnly", "SameSite=Strict", "Path=/"] {
        assert!(cookie.contains(attr), "{cookie}");
    }
    assert!(
        !cookie.contains(TOKEN),
        "the cookie shows the token as typed: {cookie}"
    );
    let pair = cookie.split(';').next().unwrap().to_string();
    let with_cookie = |extra: &[(&'static str, String)]| -> Vec<(&'static str, String)> {
        let mut h = vec![("Cookie", pair.clone())];
        h.extend(extra.iter().cloned());
        h
    };
    let index = http(&server.addr, "GET", "/", &with_cookie(&[]), &[], false).text();
    assert!(index.contains("id=\"post\""), "{index}");
    // the page's form posts with the cookie and goes to the fit's page; as a browser sends
    // it, with the reference-part choice empty and an empty file input for a second view
    let mut fields = bar_fields(dir);
    fields.push(Field::Text("part", String::new()));
    fields.push(Field::File("scan", String::new(), Vec::new()));
    let (ct, body) = multipart(&fields);
    let r = http(
        &server.addr,
        "POST",
        "/fits",
        &with_cookie(&[("Content-Type", ct.clone())]),
        &body,
        false,
    );
    assert_eq!(r.status, 303, "{}", r.text());
    let id = r
        .header("location")
        .and_then(|l| l.strip_prefix("/fits/"))
        .expect("Location /fits/ID")
        .to_string();
    // the cookie from another site's page: refused
    let r = http(
        &server.addr,
        "POST",
        "/api/fits",
        &with_cookie(&[
            ("Content-Type", ct),
            ("Origin", "http://evil.example".into()),
        ]),
        &body,
        false,
    );
    assert_eq!(r.status, 403, "{}", r.text());
    assert_eq!(server.wait(&id, Duration::from_secs(120))["status"], "done");
    let study = http(&server.addr, "GET", "/study", &with_cookie(&[]), &[], false);
    assert_eq!(study.status, 200);

    // DELETE: the token, then rows and files are gone
    let path = format!("/api/fits/{id}");
    assert_eq!(
        http(&server.addr, "DELETE", &path, &[], &[], false).status,
        401
    );
    let r = http(
        &server.addr,
        "DELETE",
        &path,
        &[("Authorization", format!("Bearer {TOKEN}"))],
        &[],
        false,
    );
    assert_eq!(r.status, 204, "{}", r.text());
    assert_eq!(server.get(&path).status, 404);
    assert!(check_store(data.path()).is_empty());
    let r = http(
        &server.addr,
        "DELETE",
        &path,
        &[("Authorization", format!("Bearer {TOKEN}"))],
        &[],
        false,
    );
    assert_eq!(r.status, 404);
    // one log line per request: method, path, status, time
    let text = server.log_text();
    for line in [
        "warpfit serve: GET /healthz 200 ",
        "warpfit serve: POST /login 401 ",
        "warpfit serve: POST /login 303 ",
        "warpfit serve: POST /fits 303 ",
        "warpfit serve: POST /api/fits 403 ",
        &format!("warpfit serve: DELETE /api/fits/{id} 204 "),
    ] {
        assert!(text.contains(line), "no '{line}' in the log:\n{text}");
    }
    assert!(
        text.lines()
            .any(|l| l.starts_with("warpfit serve: GET /healthz 200 ") && l.ends_with(" ms")),
        "{text}"
    );
    drop(server);

    // the token from the environment; --token with --token-file is refused
    let server = Server::start_with(data.path(), &[], &[("WARPFIT_TOKEN", "from-env")], None);
    assert_eq!(server.post_fit(&bar_fields(dir), None).status, 401);
    assert_eq!(server.post_fit(&bar_fields(dir), Some(TOKEN)).status, 401);
    let kept = accepted(&server.post_fit(&bar_fields(dir), Some("from-env")));
    assert_eq!(
        server.wait(&kept, Duration::from_secs(120))["status"],
        "done"
    );
    drop(server);
    let out = std::process::Command::new(BIN)
        .args(["serve", "--token", "a", "--token-file"])
        .arg(&token_file)
        .output()
        .unwrap();
    assert!(!out.status.success());

    // retention: a fit done longer ago than --retention-days is deleted with its files
    let server = Server::start(data.path(), &["--retention-days", "0.00003"]);
    let start = Instant::now();
    // the sweep deletes the rows first, then the files: wait for both
    loop {
        let row_gone = server.get(&format!("/api/fits/{kept}")).status == 404;
        let left = files_of(&data.path().join("store"), &kept);
        if row_gone && left.is_empty() {
            break;
        }
        assert!(
            start.elapsed() < Duration::from_secs(20),
            "retention did not delete {kept}: row gone {row_gone}, files left {left:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    assert!(check_store(data.path()).is_empty());
}

/// A tie the scan cannot break answers as a `failed` fit with `warpfit fit`'s line: a cube
/// scanned from above (pincushion of the sample, its faces sinking by different depths) may
/// lie on any face. With the form field `rest` (`--rest`) it is fitted, to the last digit as
/// the CLI fits it; a `rest` that is not a face, or not one per scan, is a 400 with the
/// CLI's words.
#[test]
fn a_tie_fails_with_the_cli_line_and_the_rest_field_breaks_it() {
    let w = work();
    let dir = w.path();
    let truth = repo().join("scans/cube-pincushion.truth.json");
    cli_ok(dir, &["part", "cube", "-o", "cube.stl"]);
    let truth = truth.to_str().unwrap();
    cli_ok(
        dir,
        &[
            "simulate",
            "--cad",
            "cube.stl",
            "--recipe",
            truth,
            "-o",
            "cube.ply",
            "--spacing",
            "0.8",
            "--seed",
            "9",
            "--turn-deg",
            "12",
        ],
    );
    let fields = |rest: Option<&str>| {
        let mut f = vec![
            Field::File("cad", "cube.stl".into(), read(dir, "cube.stl")),
            Field::File("scan", "cube.ply".into(), read(dir, "cube.ply")),
            Field::Text("effects", "pincushion".into()),
        ];
        if let Some(r) = rest {
            f.push(Field::Text("rest", r.into()));
        }
        f
    };
    let fit_args = |rest: &'static [&'static str]| {
        let mut a = vec![
            "fit",
            "--cad",
            "cube.stl",
            "--scan",
            "cube.ply",
            "--effects",
            "pincushion",
            "-o",
            "cli.json",
            "-q",
            "--no-plots",
        ];
        a.extend_from_slice(rest);
        a
    };
    let data = tempfile::tempdir().unwrap();
    let server = Server::start(data.path(), &[]);
    let tied = accepted(&server.post_fit(&fields(None), None));
    let rested = accepted(&server.post_fit(&fields(Some("-z")), None));
    for (rest, words) in [
        ("+w", "'+w' is not a face of the CAD"),
        ("-z,+z", "rest gives 2 face(s) for 1 scan(s)"),
    ] {
        let r = server.post_fit(&fields(Some(rest)), None);
        assert_eq!(r.status, 400, "{}", r.text());
        assert!(r.error().contains(words), "{}", r.error());
    }
    let out = cli(dir, &fit_args(&[]));
    assert!(!out.status.success());
    assert!(!dir.join("cli.json").exists());
    let line = String::from_utf8_lossy(&out.stderr)
        .trim()
        .strip_prefix("warpfit: error: ")
        .expect("CLI error line")
        .to_string();
    assert!(line.contains("--rest FACE"), "{line}");
    let failed = server.wait(&tied, Duration::from_secs(180));
    assert_eq!(failed["status"], "failed", "{failed}");
    assert_eq!(failed["error"], line.as_str());
    let done = server.wait(&rested, Duration::from_secs(180));
    assert_eq!(done["status"], "done", "{done}");
    assert_eq!(done["rest"], serde_json::json!(["-z"]));
    cli_ok(dir, &fit_args(&["--rest", "-z"]));
    let served = server.get(&format!("/api/fits/{rested}/fit.json"));
    assert!(
        served.body == read(dir, "cli.json"),
        "the service's fit file differs from warpfit fit --rest -z's:\n{}",
        served.text()
    );
    assert_eq!(done["fit"]["pose_tie"]["rest"], serde_json::json!(["-z"]));
}

/// The store's files whose name starts with `id.`, in any of its folders.
fn files_of(store: &Path, id: &str) -> Vec<String> {
    let prefix = format!("{id}.");
    let mut left = Vec::new();
    for folder in std::fs::read_dir(store).unwrap().flatten() {
        if folder.path().is_dir() {
            left.extend(
                count_files(&folder.path())
                    .into_iter()
                    .filter(|f| f.starts_with(&prefix)),
            );
        }
    }
    left
}
