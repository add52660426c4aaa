//! A throw-away PostgreSQL server for a test: `tests/pg/start` (initdb into a temporary
//! folder as the `postgres` user, a free port on 127.0.0.1), stopped and removed on drop.
//! PostgreSQL must be installed (Debian's `postgresql`; `tests/run` installs it): without it
//! the test fails and says so.
#![allow(dead_code)]

use std::path::PathBuf;
use std::process::Command;

pub struct Pg {
    /// `postgres://postgres@127.0.0.1:PORT/warpfit`
    pub url: String,
    state: PathBuf,
    _dir: tempfile::TempDir,
}

fn script(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/pg")
        .join(name)
}

impl Pg {
    pub fn start() -> Pg {
        let dir = tempfile::tempdir().expect("temporary folder");
        let state = dir.path().join("pg");
        let out = Command::new(script("start"))
            .arg(&state)
            .output()
            .expect("run tests/pg/start");
        assert!(
            out.status.success(),
            "cannot start PostgreSQL for the test (tests/pg/start): {}",
            String::from_utf8_lossy(&out.stderr)
        );
        let url = String::from_utf8_lossy(&out.stdout).trim().to_string();
        assert!(
            url.starts_with("postgres://"),
            "tests/pg/start printed {url:?}"
        );
        Pg {
            url,
            state,
            _dir: dir,
        }
    }
}

impl Drop for Pg {
    fn drop(&mut self) {
        let _ = Command::new(script("stop")).arg(&self.state).output();
    }
}
