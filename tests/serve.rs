//! `warpfit serve` through the real binary on a free port with a temporary data folder,
//! spoken to over raw HTTP/1.1 (a curl-style multipart post):
//!
//! - a posted scan comes back as the fit file `warpfit fit` writes on the same files, byte
//!   for byte (the upload names equal the CLI's paths, so not even a name differs), and the
//!   compensated STL is `warpfit compensate`'s;
//! - 20 fits posted at once all complete, each identical to the others, and the database
//!   rows and the stored files agree one to one;
//! - `kill -9` during a fit, then a restart: that job is failed with the reason, the queued
//!   one behind it runs, no file is left without a row;
//! - oversize, malformed, unauthorised and made-up requests get 413/400/401/404 with the
//!   CLI's message where there is one, and the server keeps answering.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_warpfit");
const TOKEN: &str = "s3cret-token";

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A running `warpfit serve`; killed (SIGKILL) when dropped.
struct Server {
    child: Child,
    addr: String,
}

impl Server {
    fn start(data: &Path, extra: &[&str]) -> Server {
        let mut child = Command::new(BIN)
            .args(["serve", "--addr", "127.0.0.1:0", "--data"])
            .arg(data)
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("start warpfit serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("read the listening line");
        let addr = line
            .trim()
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| panic!("unexpected first line of warpfit serve: {line:?}"))
            .to_string();
        Server { child, addr }
    }

    fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    fn get(&self, path: &str) -> Resp {
        http(&self.addr, "GET", path, &[], &[], false)
    }

    fn json(&self, path: &str) -> serde_json::Value {
        let r = self.get(path);
        assert_eq!(r.status, 200, "GET {path}: {}", r.text());
        serde_json::from_slice(&r.body).unwrap_or_else(|e| panic!("GET {path}: {e}"))
    }

    fn post_fit(&self, fields: &[Field], token: Option<&str>) -> Resp {
        let (ct, body) = multipart(fields);
        let mut headers = vec![("Content-Type", ct)];
        if let Some(t) = token {
            headers.push(("Authorization", format!("Bearer {t}")));
        }
        http(&self.addr, "POST", "/api/fits", &headers, &body, true)
    }

    fn assert_up(&self) {
        let r = self.get("/");
        assert_eq!(r.status, 200, "the server stopped answering: {}", r.text());
    }

    /// Polls until the job leaves queued/running; returns its final object.
    fn wait(&self, id: &str, limit: Duration) -> serde_json::Value {
        let start = Instant::now();
        loop {
            let v = self.json(&format!("/api/fits/{id}"));
            let st = v["status"].as_str().unwrap_or("").to_string();
            if st == "done" || st == "failed" {
                return v;
            }
            let p = v["progress"].as_f64().unwrap_or(-1.0);
            assert!((0.0..=1.0).contains(&p), "progress {p} out of 0…1: {v}");
            assert!(
                start.elapsed() < limit,
                "job {id} still {st} after {limit:?}"
            );
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

impl Drop for Server {
    fn drop(&mut self) {
        self.kill();
    }
}

struct Resp {
    status: u16,
    body: Vec<u8>,
}

impl Resp {
    fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    fn error(&self) -> String {
        serde_json::from_slice::<serde_json::Value>(&self.body)
            .ok()
            .and_then(|v| v["error"].as_str().map(str::to_string))
            .unwrap_or_else(|| panic!("no JSON error in {}", self.text()))
    }
}

fn parse_head(head: &[u8]) -> (u16, Vec<(String, String)>) {
    let text = String::from_utf8_lossy(head);
    let mut lines = text.split("\r\n");
    let status = lines
        .next()
        .and_then(|l| l.split(' ').nth(1))
        .and_then(|c| c.parse().ok())
        .unwrap_or_else(|| panic!("bad status line in {text:?}"));
    let headers = lines
        .filter_map(|l| l.split_once(':'))
        .map(|(k, v)| (k.trim().to_ascii_lowercase(), v.trim().to_string()))
        .collect();
    (status, headers)
}

fn dechunk(mut b: &[u8]) -> Vec<u8> {
    let mut out = Vec::new();
    loop {
        let Some(i) = b.windows(2).position(|w| w == b"\r\n") else {
            return out;
        };
        let size = usize::from_str_radix(
            String::from_utf8_lossy(&b[..i])
                .split(';')
                .next()
                .unwrap_or("")
                .trim(),
            16,
        )
        .unwrap_or(0);
        if size == 0 {
            return out;
        }
        out.extend_from_slice(&b[i + 2..i + 2 + size]);
        b = &b[i + 2 + size + 2..];
    }
}

fn read_head(s: &mut TcpStream) -> Vec<u8> {
    let mut head = Vec::new();
    let mut byte = [0u8; 1];
    while !head.ends_with(b"\r\n\r\n") {
        match s.read(&mut byte) {
            Ok(1) => head.push(byte[0]),
            _ => break,
        }
    }
    head
}

/// One HTTP/1.1 request on a fresh connection. With `expect`, sends the body only after
/// `100 Continue`, as curl does for large posts.
fn http(
    addr: &str,
    method: &str,
    path: &str,
    headers: &[(&str, String)],
    body: &[u8],
    expect: bool,
) -> Resp {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let mut req = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nContent-Length: {}\r\n",
        body.len()
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    if expect {
        req.push_str("Expect: 100-continue\r\n");
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    let mut head = Vec::new();
    if expect {
        head = read_head(&mut s);
        if parse_head(&head).0 == 100 {
            head.clear();
            s.write_all(body).unwrap();
        }
    } else {
        // a server may answer before reading the body; the answer still comes
        let _ = s.write_all(body);
    }
    let mut rest = Vec::new();
    let _ = s.read_to_end(&mut rest);
    head.extend_from_slice(&rest);
    let split = head
        .windows(4)
        .position(|w| w == b"\r\n\r\n")
        .unwrap_or_else(|| {
            panic!(
                "{method} {path}: no HTTP answer: {:?}",
                String::from_utf8_lossy(&head)
            )
        });
    let (status, hs) = parse_head(&head[..split]);
    let raw = &head[split + 4..];
    let chunked = hs
        .iter()
        .any(|(k, v)| k == "transfer-encoding" && v.contains("chunked"));
    Resp {
        status,
        body: if chunked { dechunk(raw) } else { raw.to_vec() },
    }
}

enum Field {
    Text(&'static str, String),
    File(&'static str, String, Vec<u8>),
}

fn multipart(fields: &[Field]) -> (String, Vec<u8>) {
    let boundary = "----warpfit-test-7MA4YWxkTrZu0gW";
    let mut b = Vec::new();
    for f in fields {
        b.extend_from_slice(format!("--{boundary}\r\n").as_bytes());
        match f {
            Field::Text(name, value) => {
                b.extend_from_slice(
                    format!("Content-Disposition: form-data; name=\"{name}\"\r\n\r\n{value}\r\n")
                        .as_bytes(),
                );
            }
            Field::File(name, file, bytes) => {
                b.extend_from_slice(
                    format!("Content-Disposition: form-data; name=\"{name}\"; filename=\"{file}\"\r\nContent-Type: application/octet-stream\r\n\r\n").as_bytes(),
                );
                b.extend_from_slice(bytes);
                b.extend_from_slice(b"\r\n");
            }
        }
    }
    b.extend_from_slice(format!("--{boundary}--\r\n").as_bytes());
    (format!("multipart/form-data; boundary={boundary}"), b)
}

/// A work folder with `bar.stl` (the bar-curl CAD) and `scan.xyz` (every fifth point of the
/// 50 000-point text sample: 10 000 points all round, a fit of about a second).
fn work() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    std::fs::copy(
        repo().join("scans/bar-curl.stl"),
        dir.path().join("bar.stl"),
    )
    .unwrap();
    let text = std::fs::read_to_string(repo().join("scans/bar-curl.xyz")).unwrap();
    let small: String = text
        .lines()
        .enumerate()
        .filter(|(i, _)| i % 5 == 0)
        .map(|(_, l)| format!("{l}\n"))
        .collect();
    std::fs::write(dir.path().join("scan.xyz"), small).unwrap();
    dir
}

fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

const FACTORS: &str = "material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=1";

fn bar_fields(dir: &Path) -> Vec<Field> {
    vec![
        Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
        Field::File("scan", "scan.xyz".into(), read(dir, "scan.xyz")),
        Field::Text("effects", "curling".into()),
        Field::Text("factors", FACTORS.into()),
    ]
}

fn cli(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run warpfit")
}

fn accepted(r: &Resp) -> String {
    assert_eq!(r.status, 202, "POST /api/fits: {}", r.text());
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(v["status"], "queued", "{v}");
    v["id"].as_str().expect("id").to_string()
}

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

    let out = cli(
        dir,
        &[
            "fit",
            "--cad",
            "bar.stl",
            "--scan",
            "scan.xyz",
            "--effects",
            "curling",
            "--factors",
            FACTORS,
            "-o",
            "cli.json",
            "-q",
            "--no-plots",
        ],
    );
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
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
    let out = cli(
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
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let comp = server.get(&format!("/api/fits/{id}/compensated.stl"));
    assert_eq!(comp.status, 200, "{}", comp.text());
    assert!(
        comp.body == read(dir, "comp.stl"),
        "compensated STL differs"
    );
    // a reference part by name: the CLI on `warpfit part`'s STL, only the CAD's name differs
    let out = cli(dir, &["part", "tensile-bar", "-o", "tb.stl"]);
    assert!(out.status.success());
    let out = cli(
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
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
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
    let mut expect_fits: Vec<String> = fits.iter().map(|(id, _)| format!("{id}.json")).collect();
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
        .flat_map(|(id, _)| ["deviation", "histogram", "profile"].map(|k| format!("{id}.{k}.png")))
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
    let out = cli(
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
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let out = cli(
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
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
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
    server.assert_up();
}

#[test]
fn kill_9_during_a_fit_then_restart_fails_it_and_runs_the_queued_one() {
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

    let server = Server::start(data.path(), &["--workers", "1"]);
    let v = server.json(&format!("/api/fits/{long}"));
    assert_eq!(v["status"], "failed", "{v}");
    assert!(
        v["error"]
            .as_str()
            .unwrap_or("")
            .contains("stopped during the fit"),
        "{v}"
    );
    let v = server.wait(&short, Duration::from_secs(120));
    assert_eq!(v["status"], "done", "the queued job was lost: {v}");
    let jobs = check_store(data.path());
    assert_eq!(jobs.len(), 2);
    assert!(count_files(&data.path().join("store/tmp")).is_empty());
    let r = server.get(&format!("/api/fits/{long}/fit.json"));
    assert_eq!(r.status, 409, "{}", r.text());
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
    server.assert_up();
}
