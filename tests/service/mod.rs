//! The helpers of the service tests: `warpfit serve` through the real binary on a free port
//! with a temporary data folder, spoken to over raw HTTP/1.1 (a curl-style multipart post).
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

pub const BIN: &str = env!("CARGO_BIN_EXE_warpfit");
pub const TOKEN: &str = "s3cret-token";

pub fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// A running `warpfit serve`; killed (SIGKILL) when dropped.
pub struct Server {
    pub child: Child,
    pub addr: String,
    /// Standard error of the server, when captured.
    pub log: Option<PathBuf>,
}

impl Server {
    pub fn start(data: &Path, extra: &[&str]) -> Server {
        Server::start_with(data, extra, &[], None)
    }

    /// With environment variables and standard error into `log`.
    pub fn start_with(
        data: &Path,
        extra: &[&str],
        env: &[(&str, &str)],
        log: Option<&Path>,
    ) -> Server {
        let mut cmd = Command::new(BIN);
        cmd.arg("serve");
        // a free loopback port unless the test names the address
        if !extra.contains(&"--addr") {
            cmd.args(["--addr", "127.0.0.1:0"]);
        }
        cmd.arg("--data")
            .arg(data)
            .args(extra)
            .env_remove("WARPFIT_TOKEN")
            .stdout(Stdio::piped());
        for (k, v) in env {
            cmd.env(k, v);
        }
        match log {
            Some(p) => cmd.stderr(std::fs::File::create(p).expect("log file")),
            None => cmd.stderr(Stdio::inherit()),
        };
        let mut child = cmd.spawn().expect("start warpfit serve");
        let stdout = child.stdout.take().expect("stdout");
        let mut line = String::new();
        BufReader::new(stdout)
            .read_line(&mut line)
            .expect("read the listening line");
        let addr = line
            .trim()
            .strip_prefix("listening on http://")
            .unwrap_or_else(|| {
                let err = log
                    .and_then(|p| std::fs::read_to_string(p).ok())
                    .unwrap_or_default();
                panic!("unexpected first line of warpfit serve: {line:?}\n{err}")
            })
            .to_string();
        Server {
            child,
            addr,
            log: log.map(Path::to_path_buf),
        }
    }

    /// The captured standard error so far.
    pub fn log_text(&self) -> String {
        self.log
            .as_ref()
            .and_then(|p| std::fs::read_to_string(p).ok())
            .unwrap_or_default()
    }

    /// Sends a signal (`TERM`, `INT`, `KILL`) with kill(1).
    pub fn signal(&self, name: &str) {
        let ok = Command::new("kill")
            .arg(format!("-{name}"))
            .arg(self.child.id().to_string())
            .status()
            .expect("run kill")
            .success();
        assert!(ok, "kill -{name} failed");
    }

    /// Waits for the process to exit; its status, or None after `limit`.
    pub fn wait_exit(&mut self, limit: Duration) -> Option<std::process::ExitStatus> {
        let start = Instant::now();
        loop {
            if let Ok(Some(st)) = self.child.try_wait() {
                return Some(st);
            }
            if start.elapsed() > limit {
                return None;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
    }

    pub fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    pub fn get(&self, path: &str) -> Resp {
        http(&self.addr, "GET", path, &[], &[], false)
    }

    pub fn json(&self, path: &str) -> serde_json::Value {
        let r = self.get(path);
        assert_eq!(r.status, 200, "GET {path}: {}", r.text());
        serde_json::from_slice(&r.body).unwrap_or_else(|e| panic!("GET {path}: {e}"))
    }

    pub fn post_fit(&self, fields: &[Field], token: Option<&str>) -> Resp {
        let (ct, body) = multipart(fields);
        let mut headers = vec![("Content-Type", ct)];
        if let Some(t) = token {
            headers.push(("Authorization", format!("Bearer {t}")));
        }
        http(&self.addr, "POST", "/api/fits", &headers, &body, true)
    }

    pub fn assert_up(&self) {
        let r = self.get("/");
        assert_eq!(r.status, 200, "the server stopped answering: {}", r.text());
    }

    /// Polls until the job leaves queued/running; returns its final object.
    pub fn wait(&self, id: &str, limit: Duration) -> serde_json::Value {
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

pub struct Resp {
    pub status: u16,
    pub headers: Vec<(String, String)>,
    pub body: Vec<u8>,
}

impl Resp {
    /// A header's value (name in lower case).
    pub fn header(&self, name: &str) -> Option<&str> {
        self.headers
            .iter()
            .find(|(k, _)| k == name)
            .map(|(_, v)| v.as_str())
    }
    pub fn text(&self) -> String {
        String::from_utf8_lossy(&self.body).into_owned()
    }
    pub fn error(&self) -> String {
        serde_json::from_slice::<serde_json::Value>(&self.body)
            .ok()
            .and_then(|v| v["error"].as_str().map(str::to_string))
            .unwrap_or_else(|| panic!("no JSON error in {}", self.text()))
    }
}

pub fn parse_head(head: &[u8]) -> (u16, Vec<(String, String)>) {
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

pub fn dechunk(mut b: &[u8]) -> Vec<u8> {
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

pub fn read_head(s: &mut TcpStream) -> Vec<u8> {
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
pub fn http(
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
    answer(&mut s, head, method, path)
}

/// A request whose body streams in chunks (`Transfer-Encoding: chunked`, no
/// `Content-Length`), as a client that does not know the size sends it.
pub fn http_chunked(addr: &str, path: &str, headers: &[(&str, String)], chunks: &[&[u8]]) -> Resp {
    let mut s = TcpStream::connect(addr).unwrap_or_else(|e| panic!("connect {addr}: {e}"));
    s.set_read_timeout(Some(Duration::from_secs(120))).unwrap();
    let mut req = format!(
        "POST {path} HTTP/1.1\r\nHost: {addr}\r\nConnection: close\r\nTransfer-Encoding: chunked\r\n"
    );
    for (k, v) in headers {
        req.push_str(&format!("{k}: {v}\r\n"));
    }
    req.push_str("\r\n");
    s.write_all(req.as_bytes()).unwrap();
    for c in chunks {
        // the server may stop reading once over its limit: the answer still comes
        if s.write_all(format!("{:x}\r\n", c.len()).as_bytes())
            .is_err()
            || s.write_all(c).is_err()
            || s.write_all(b"\r\n").is_err()
        {
            break;
        }
    }
    let _ = s.write_all(b"0\r\n\r\n");
    answer(&mut s, Vec::new(), "POST", path)
}

fn answer(s: &mut TcpStream, mut head: Vec<u8>, method: &str, path: &str) -> Resp {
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
        headers: hs,
    }
}

pub enum Field {
    Text(&'static str, String),
    File(&'static str, String, Vec<u8>),
}

pub fn multipart(fields: &[Field]) -> (String, Vec<u8>) {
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
pub fn work() -> tempfile::TempDir {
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

pub fn read(dir: &Path, name: &str) -> Vec<u8> {
    std::fs::read(dir.join(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

pub const FACTORS: &str = "material=PolyPor,binder_entry_pct=15,orientation_deg=0,scale=1";

pub fn bar_fields(dir: &Path) -> Vec<Field> {
    vec![
        Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
        Field::File("scan", "scan.xyz".into(), read(dir, "scan.xyz")),
        Field::Text("effects", "curling".into()),
        Field::Text("factors", FACTORS.into()),
    ]
}

/// `warpfit fit` of [`bar_fields`]' files with their effects and factors into `cli.json`
/// (no plots), `extra` options appended: what the service runs on the posted bar.
pub fn cli_fit_bar(dir: &Path, extra: &[&str]) -> std::process::Output {
    let mut args = vec![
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
    ];
    args.extend_from_slice(extra);
    cli_ok(dir, &args)
}

pub fn cli(dir: &Path, args: &[&str]) -> std::process::Output {
    Command::new(BIN)
        .current_dir(dir)
        .args(args)
        .output()
        .expect("run warpfit")
}

pub fn accepted(r: &Resp) -> String {
    assert_eq!(r.status, 202, "POST /api/fits: {}", r.text());
    let v: serde_json::Value = serde_json::from_slice(&r.body).unwrap();
    assert_eq!(v["status"], "queued", "{v}");
    v["id"].as_str().expect("id").to_string()
}

/// `cli`, which must succeed (the panic shows its standard error).
pub fn cli_ok(dir: &Path, args: &[&str]) -> std::process::Output {
    let out = cli(dir, args);
    assert!(
        out.status.success(),
        "warpfit {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}
