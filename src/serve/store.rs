//! The service's store: an embedded SQLite database (`DATA/warpfit.sqlite`) indexing jobs,
//! scans, process factors and fits, and the files themselves under `DATA/store/`:
//!
//! | folder | file | written |
//! |---|---|---|
//! | `store/cads` | `ID.stl` (the uploaded CAD, or the reference part as `warpfit part` writes it) | before the job row |
//! | `store/scans` | `ID.N.EXT` (view N as uploaded, byte for byte) | before the job row |
//! | `store/fits` | `ID.json` (the fit file, as `warpfit fit` writes it) | before the fit row |
//! | `store/plots` | `ID.{deviation,profile,histogram}.png` | before the fit row |
//! | `store/compensated` | `ID.stl` (default compensation, a cache) | on request |
//!
//! Every file is written to a temporary name in `store/tmp` or beside it and renamed into
//! place; a row is committed only after its files are in place, so a crash leaves at worst an
//! orphan file, which [`Store::open`] removes. Ids are 32 random lower-case hex digits
//! ([`new_id`]); [`valid_id`] is checked before an id becomes part of a path. Times are
//! Unix seconds (UTC).

use std::path::{Path, PathBuf};
use std::sync::Mutex;

use indexmap::IndexMap;
use rand::RngCore;
use rusqlite::{params, Connection, OptionalExtension};
use serde::Serialize;

/// Errors of the store; each names the database or file and what failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{path}: database: {source}")]
    Db {
        path: PathBuf,
        #[source]
        source: rusqlite::Error,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{path}: row {id}: {message}")]
    Corrupt {
        path: PathBuf,
        id: String,
        message: String,
    },
}

/// The life of a job.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    Queued,
    Running,
    Done,
    Failed,
}

impl Status {
    pub fn as_str(self) -> &'static str {
        match self {
            Status::Queued => "queued",
            Status::Running => "running",
            Status::Done => "done",
            Status::Failed => "failed",
        }
    }

    fn parse(s: &str) -> Option<Status> {
        Some(match s {
            "queued" => Status::Queued,
            "running" => Status::Running,
            "done" => Status::Done,
            "failed" => Status::Failed,
            _ => return None,
        })
    }
}

/// A new 128-bit random id as 32 lower-case hex digits.
pub fn new_id() -> String {
    let mut bytes = [0u8; 16];
    rand::rng().fill_bytes(&mut bytes);
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// Whether `id` has the shape of [`new_id`] (and so is safe inside a file name).
pub fn valid_id(id: &str) -> bool {
    id.len() == 32
        && id
            .bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// Seconds since 1970-01-01 UTC.
pub fn now_unix() -> i64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_secs() as i64)
        .unwrap_or(0)
}

/// Days since 1970-01-01 of a proleptic Gregorian date (H. Hinnant's `days_from_civil`).
fn days_from_civil(y: i64, m: i64, d: i64) -> i64 {
    let y = if m <= 2 { y - 1 } else { y };
    let era = y.div_euclid(400);
    let yoe = y - era * 400;
    let mp = (m + 9) % 12;
    let doy = (153 * mp + 2) / 5 + d - 1;
    let doe = yoe * 365 + yoe / 4 - yoe / 100 + doy;
    era * 146_097 + doe - 719_468
}

/// `2025-12-14T03:53:07Z` of Unix seconds.
pub fn iso_utc(secs: i64) -> String {
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}-{m:02}-{d:02}T{:02}:{:02}:{:02}Z",
        rem / 3600,
        rem % 3600 / 60,
        rem % 60
    )
}

/// Parses a `since` filter: Unix seconds, `YYYY-MM-DD`, or `YYYY-MM-DDTHH:MM[:SS][Z]` (UTC).
pub fn parse_time(text: &str) -> Option<i64> {
    let t = text.trim();
    if let Ok(s) = t.parse::<i64>() {
        return Some(s);
    }
    let t = t.strip_suffix('Z').unwrap_or(t);
    let (date, time) = match t.split_once(['T', ' ']) {
        Some((d, tm)) => (d, Some(tm)),
        None => (t, None),
    };
    let mut dp = date.split('-').map(|s| s.parse::<i64>().ok());
    let (y, m, d) = (dp.next()??, dp.next()??, dp.next()??);
    if dp.next().is_some() || !(1..=12).contains(&m) || !(1..=31).contains(&d) {
        return None;
    }
    let mut secs = days_from_civil(y, m, d) * 86_400;
    if let Some(tm) = time {
        let parts: Vec<Option<i64>> = tm.split(':').map(|s| s.parse::<i64>().ok()).collect();
        let hms: Vec<i64> = parts.into_iter().collect::<Option<_>>()?;
        let (h, mi, s) = match hms.as_slice() {
            [h, mi] => (*h, *mi, 0),
            [h, mi, s] => (*h, *mi, *s),
            _ => return None,
        };
        if !(0..24).contains(&h) || !(0..60).contains(&mi) || !(0..=60).contains(&s) {
            return None;
        }
        secs += h * 3600 + mi * 60 + s;
    }
    Some(secs)
}

/// One view of a job: the stored scan and the name it was uploaded under.
#[derive(Clone, Debug, Serialize)]
pub struct ScanRecord {
    /// Path relative to the data folder.
    #[serde(skip)]
    pub file: String,
    pub name: String,
    pub points: usize,
    pub bytes: u64,
}

/// What the list shows of a finished fit (from its fit file).
#[derive(Clone, Debug, Serialize, serde::Deserialize, PartialEq)]
pub struct FitSummary {
    pub rms: Option<f64>,
    pub rms_before: Option<f64>,
    pub n_points: Option<usize>,
    pub n_inliers: Option<usize>,
    /// Per effect: `params` and `std_error` by name (`null` where the scan cannot tell).
    pub effects: Vec<serde_json::Value>,
}

/// A job with everything the index holds about it.
#[derive(Clone, Debug)]
pub struct JobRecord {
    pub id: String,
    pub status: Status,
    /// The reference-part name, or the uploaded CAD's file stem.
    pub part: String,
    /// What the fit file calls the CAD (the uploaded file name, or the part name).
    pub cad_name: String,
    /// The stored CAD, relative to the data folder.
    pub cad_file: String,
    pub effects: Vec<String>,
    pub factors: IndexMap<String, serde_json::Value>,
    pub scans: Vec<ScanRecord>,
    pub created: i64,
    pub started: Option<i64>,
    pub finished: Option<i64>,
    pub error: Option<String>,
    /// Set when done.
    pub fit_file: Option<String>,
    pub plots: Vec<String>,
    pub summary: Option<FitSummary>,
}

/// What a submission stores (its files already in place).
#[derive(Clone, Debug)]
pub struct NewJob {
    pub id: String,
    pub part: String,
    pub cad_name: String,
    pub cad_file: String,
    pub effects: Vec<String>,
    pub factors: IndexMap<String, serde_json::Value>,
    pub scans: Vec<ScanRecord>,
}

/// A finished fit (its files already in place).
#[derive(Clone, Debug)]
pub struct NewFit {
    pub fit_file: String,
    pub plots: Vec<String>,
    pub summary: FitSummary,
}

/// Filters of [`Store::list`].
#[derive(Clone, Debug, Default)]
pub struct ListFilter {
    pub part: Option<String>,
    pub material: Option<String>,
    pub since: Option<i64>,
    pub status: Option<Status>,
}

/// What [`Store::open`] found and repaired.
#[derive(Clone, Debug, Default)]
pub struct Recovery {
    /// Jobs that were running when the server stopped, now failed.
    pub failed_running: Vec<String>,
    /// Jobs still queued, oldest first: to run again.
    pub queued: Vec<String>,
    /// Files that no row pointed to, removed.
    pub removed_orphans: usize,
    /// Done jobs whose fit file had vanished, now failed.
    pub lost_fits: Vec<String>,
}

/// The database and the file folders.
pub struct Store {
    root: PathBuf,
    db_path: PathBuf,
    conn: Mutex<Connection>,
}

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'done', 'failed')),
    part TEXT NOT NULL,
    cad_name TEXT NOT NULL,
    cad_file TEXT NOT NULL,
    effects TEXT NOT NULL,
    created INTEGER NOT NULL,
    started INTEGER,
    finished INTEGER,
    error TEXT
);
CREATE TABLE IF NOT EXISTS scans (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    view INTEGER NOT NULL,
    file TEXT NOT NULL,
    name TEXT NOT NULL,
    points INTEGER NOT NULL,
    bytes INTEGER NOT NULL,
    PRIMARY KEY (job_id, view)
);
CREATE TABLE IF NOT EXISTS factors (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    position INTEGER NOT NULL,
    name TEXT NOT NULL,
    value TEXT NOT NULL,
    PRIMARY KEY (job_id, name)
);
CREATE TABLE IF NOT EXISTS fits (
    job_id TEXT PRIMARY KEY REFERENCES jobs(id),
    file TEXT NOT NULL,
    plots TEXT NOT NULL,
    summary TEXT NOT NULL
);
CREATE INDEX IF NOT EXISTS jobs_created ON jobs(created);
CREATE INDEX IF NOT EXISTS factors_name ON factors(name, value);
";

/// The sub-folders of `store/`.
pub const FOLDERS: [&str; 6] = ["cads", "scans", "fits", "plots", "compensated", "tmp"];

impl Store {
    /// Opens (or creates) the store in `root`, then repairs what a crash can leave: jobs
    /// `running` become `failed` with the reason, done jobs whose fit file is gone become
    /// `failed`, files no row points to and temporary files are removed.
    pub fn open(root: &Path) -> Result<(Store, Recovery), StoreError> {
        for f in FOLDERS {
            let dir = root.join("store").join(f);
            std::fs::create_dir_all(&dir).map_err(|source| StoreError::Io { path: dir, source })?;
        }
        let db_path = root.join("warpfit.sqlite");
        let db = |source| StoreError::Db {
            path: db_path.clone(),
            source,
        };
        let conn = Connection::open(&db_path).map_err(db)?;
        conn.busy_timeout(std::time::Duration::from_secs(10))
            .map_err(db)?;
        conn.pragma_update(None, "journal_mode", "WAL")
            .map_err(db)?;
        conn.pragma_update(None, "synchronous", "FULL")
            .map_err(db)?;
        conn.pragma_update(None, "foreign_keys", "ON").map_err(db)?;
        conn.execute_batch(SCHEMA).map_err(db)?;
        let store = Store {
            root: root.to_path_buf(),
            db_path: db_path.clone(),
            conn: Mutex::new(conn),
        };
        let recovery = store.recover()?;
        Ok((store, recovery))
    }

    /// The data folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// `store/<folder>` inside the data folder.
    pub fn folder(&self, folder: &str) -> PathBuf {
        self.root.join("store").join(folder)
    }

    /// A path relative to the data folder made absolute.
    pub fn path(&self, relative: &str) -> PathBuf {
        self.root.join(relative)
    }

    fn db_err(&self, source: rusqlite::Error) -> StoreError {
        StoreError::Db {
            path: self.db_path.clone(),
            source,
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Connection> {
        // a panic while holding the lock cannot leave a half transaction (rusqlite rolls back
        // on drop), so a poisoned lock is still usable
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn recover(&self) -> Result<Recovery, StoreError> {
        let mut rec = Recovery::default();
        let now = now_unix();
        {
            let mut conn = self.lock();
            let tx = conn.transaction().map_err(|e| self.db_err(e))?;
            {
                let mut st = tx
                    .prepare("SELECT id FROM jobs WHERE status = 'running' ORDER BY created, id")
                    .map_err(|e| self.db_err(e))?;
                rec.failed_running = st
                    .query_map([], |r| r.get::<_, String>(0))
                    .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                    .map_err(|e| self.db_err(e))?;
            }
            tx.execute(
                "UPDATE jobs SET status = 'failed', finished = ?1, error = ?2 WHERE status = 'running'",
                params![now, "the server stopped during the fit (crash or kill); post the scan again"],
            )
            .map_err(|e| self.db_err(e))?;
            let done: Vec<(String, String)> = {
                let mut st = tx
                    .prepare("SELECT job_id, file FROM fits")
                    .map_err(|e| self.db_err(e))?;
                let rows = st
                    .query_map([], |r| Ok((r.get(0)?, r.get(1)?)))
                    .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                    .map_err(|e| self.db_err(e))?;
                rows
            };
            for (id, file) in done {
                if !self.root.join(&file).is_file() {
                    tx.execute("DELETE FROM fits WHERE job_id = ?1", params![id])
                        .map_err(|e| self.db_err(e))?;
                    tx.execute(
                        "UPDATE jobs SET status = 'failed', error = ?2 WHERE id = ?1",
                        params![id, format!("the fit file {file} is missing from the store")],
                    )
                    .map_err(|e| self.db_err(e))?;
                    rec.lost_fits.push(id);
                }
            }
            {
                let mut st = tx
                    .prepare("SELECT id FROM jobs WHERE status = 'queued' ORDER BY created, id")
                    .map_err(|e| self.db_err(e))?;
                rec.queued = st
                    .query_map([], |r| r.get::<_, String>(0))
                    .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                    .map_err(|e| self.db_err(e))?;
            }
            tx.commit().map_err(|e| self.db_err(e))?;
        }
        rec.removed_orphans = self.remove_orphans()?;
        Ok(rec)
    }

    /// Removes temporary files and files whose id has no row (jobs for inputs, fits for
    /// outputs).
    fn remove_orphans(&self) -> Result<usize, StoreError> {
        let (jobs, fits): (
            std::collections::HashSet<String>,
            std::collections::HashSet<String>,
        ) = {
            let conn = self.lock();
            let ids = |sql: &str| -> Result<std::collections::HashSet<String>, StoreError> {
                let mut st = conn.prepare(sql).map_err(|e| self.db_err(e))?;
                let rows = st
                    .query_map([], |r| r.get::<_, String>(0))
                    .and_then(|rows| rows.collect::<Result<_, _>>())
                    .map_err(|e| self.db_err(e))?;
                Ok(rows)
            };
            (ids("SELECT id FROM jobs")?, ids("SELECT job_id FROM fits")?)
        };
        let mut removed = 0;
        for folder in FOLDERS {
            let dir = self.folder(folder);
            let entries = std::fs::read_dir(&dir).map_err(|source| StoreError::Io {
                path: dir.clone(),
                source,
            })?;
            for entry in entries.flatten() {
                let name = entry.file_name().to_string_lossy().into_owned();
                let id = name.split('.').next().unwrap_or("");
                let keep = match folder {
                    "tmp" => false,
                    "cads" | "scans" => valid_id(id) && jobs.contains(id),
                    _ => valid_id(id) && fits.contains(id),
                };
                let path = entry.path();
                let gone = if keep {
                    false
                } else if path.is_dir() {
                    // only store/tmp holds folders (the study's links)
                    folder == "tmp" && std::fs::remove_dir_all(&path).is_ok()
                } else {
                    std::fs::remove_file(&path).is_ok()
                };
                if gone {
                    removed += 1;
                }
            }
        }
        Ok(removed)
    }

    /// Records a submitted job (its CAD and scans already stored), status `queued`.
    pub fn insert_job(&self, job: &NewJob) -> Result<(), StoreError> {
        let mut conn = self.lock();
        let tx = conn.transaction().map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT INTO jobs (id, status, part, cad_name, cad_file, effects, created) VALUES (?1, 'queued', ?2, ?3, ?4, ?5, ?6)",
            params![job.id, job.part, job.cad_name, job.cad_file, job.effects.join(","), now_unix()],
        )
        .map_err(|e| self.db_err(e))?;
        for (i, s) in job.scans.iter().enumerate() {
            tx.execute(
                "INSERT INTO scans (job_id, view, file, name, points, bytes) VALUES (?1, ?2, ?3, ?4, ?5, ?6)",
                params![job.id, i as i64, s.file, s.name, s.points as i64, s.bytes as i64],
            )
            .map_err(|e| self.db_err(e))?;
        }
        for (i, (k, v)) in job.factors.iter().enumerate() {
            tx.execute(
                "INSERT INTO factors (job_id, position, name, value) VALUES (?1, ?2, ?3, ?4)",
                params![job.id, i as i64, k, v.to_string()],
            )
            .map_err(|e| self.db_err(e))?;
        }
        tx.commit().map_err(|e| self.db_err(e))
    }

    /// `queued` → `running`; false if the job is not queued (or unknown).
    pub fn set_running(&self, id: &str) -> Result<bool, StoreError> {
        let conn = self.lock();
        let n = conn
            .execute(
                "UPDATE jobs SET status = 'running', started = ?2 WHERE id = ?1 AND status = 'queued'",
                params![id, now_unix()],
            )
            .map_err(|e| self.db_err(e))?;
        Ok(n == 1)
    }

    /// Records the fit (its files already in place) and marks the job `done`, in one
    /// transaction.
    pub fn finish_done(&self, id: &str, fit: &NewFit) -> Result<(), StoreError> {
        let summary = serde_json::to_string(&fit.summary).map_err(|e| StoreError::Corrupt {
            path: self.db_path.clone(),
            id: id.to_string(),
            message: e.to_string(),
        })?;
        let plots = serde_json::json!(fit.plots).to_string();
        let mut conn = self.lock();
        let tx = conn.transaction().map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT OR REPLACE INTO fits (job_id, file, plots, summary) VALUES (?1, ?2, ?3, ?4)",
            params![id, fit.fit_file, plots, summary],
        )
        .map_err(|e| self.db_err(e))?;
        tx.execute(
            "UPDATE jobs SET status = 'done', finished = ?2, error = NULL WHERE id = ?1",
            params![id, now_unix()],
        )
        .map_err(|e| self.db_err(e))?;
        tx.commit().map_err(|e| self.db_err(e))
    }

    /// Marks the job `failed` with a one-line reason.
    pub fn finish_failed(&self, id: &str, message: &str) -> Result<(), StoreError> {
        let conn = self.lock();
        conn.execute(
            "UPDATE jobs SET status = 'failed', finished = ?2, error = ?3 WHERE id = ?1",
            params![id, now_unix(), message],
        )
        .map_err(|e| self.db_err(e))?;
        Ok(())
    }

    /// The job `id`, if known.
    pub fn get(&self, id: &str) -> Result<Option<JobRecord>, StoreError> {
        if !valid_id(id) {
            return Ok(None);
        }
        let conn = self.lock();
        let row = conn
            .query_row(
                &format!("{JOB_SELECT} WHERE j.id = ?1"),
                params![id],
                raw_job,
            )
            .optional()
            .map_err(|e| self.db_err(e))?;
        match row {
            Some(raw) => Ok(Some(self.complete(&conn, raw)?)),
            None => Ok(None),
        }
    }

    /// Jobs matching the filter, newest first.
    pub fn list(&self, filter: &ListFilter) -> Result<Vec<JobRecord>, StoreError> {
        let mut sql = format!("{JOB_SELECT} WHERE 1 = 1");
        let mut args: Vec<rusqlite::types::Value> = Vec::new();
        if let Some(p) = &filter.part {
            args.push(p.clone().into());
            sql.push_str(&format!(" AND j.part = ?{}", args.len()));
        }
        if let Some(m) = &filter.material {
            args.push(serde_json::Value::String(m.clone()).to_string().into());
            sql.push_str(&format!(
                " AND EXISTS (SELECT 1 FROM factors f WHERE f.job_id = j.id AND f.name = 'material' AND f.value = ?{})",
                args.len()
            ));
        }
        if let Some(s) = filter.since {
            args.push(s.into());
            sql.push_str(&format!(" AND j.created >= ?{}", args.len()));
        }
        if let Some(s) = filter.status {
            args.push(s.as_str().to_string().into());
            sql.push_str(&format!(" AND j.status = ?{}", args.len()));
        }
        sql.push_str(" ORDER BY j.created DESC, j.id");
        let conn = self.lock();
        let raws = {
            let mut st = conn.prepare(&sql).map_err(|e| self.db_err(e))?;
            let rows = st
                .query_map(rusqlite::params_from_iter(args), raw_job)
                .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                .map_err(|e| self.db_err(e))?;
            rows
        };
        raws.into_iter()
            .map(|raw| self.complete(&conn, raw))
            .collect()
    }

    fn complete(&self, conn: &Connection, raw: RawJob) -> Result<JobRecord, StoreError> {
        let corrupt = |message: String| StoreError::Corrupt {
            path: self.db_path.clone(),
            id: raw.id.clone(),
            message,
        };
        let status = Status::parse(&raw.status)
            .ok_or_else(|| corrupt(format!("unknown status '{}'", raw.status)))?;
        let scans = {
            let mut st = conn
                .prepare(
                    "SELECT file, name, points, bytes FROM scans WHERE job_id = ?1 ORDER BY view",
                )
                .map_err(|e| self.db_err(e))?;
            let rows = st
                .query_map(params![raw.id], |r| {
                    Ok(ScanRecord {
                        file: r.get(0)?,
                        name: r.get(1)?,
                        points: r.get::<_, i64>(2)?.max(0) as usize,
                        bytes: r.get::<_, i64>(3)?.max(0) as u64,
                    })
                })
                .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                .map_err(|e| self.db_err(e))?;
            rows
        };
        let mut factors = IndexMap::new();
        {
            let mut st = conn
                .prepare("SELECT name, value FROM factors WHERE job_id = ?1 ORDER BY position")
                .map_err(|e| self.db_err(e))?;
            let rows = st
                .query_map(params![raw.id], |r| {
                    Ok((r.get::<_, String>(0)?, r.get::<_, String>(1)?))
                })
                .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                .map_err(|e| self.db_err(e))?;
            for (k, v) in rows {
                let value: serde_json::Value =
                    serde_json::from_str(&v).map_err(|e| corrupt(format!("factor {k}: {e}")))?;
                factors.insert(k, value);
            }
        }
        let fit: Option<(String, String, String)> = conn
            .query_row(
                "SELECT file, plots, summary FROM fits WHERE job_id = ?1",
                params![raw.id],
                |r| Ok((r.get(0)?, r.get(1)?, r.get(2)?)),
            )
            .optional()
            .map_err(|e| self.db_err(e))?;
        let (fit_file, plots, summary) = match fit {
            Some((file, plots, summary)) => (
                Some(file),
                serde_json::from_str(&plots).map_err(|e| corrupt(format!("plots: {e}")))?,
                Some(serde_json::from_str(&summary).map_err(|e| corrupt(format!("summary: {e}")))?),
            ),
            None => (None, Vec::new(), None),
        };
        Ok(JobRecord {
            id: raw.id,
            status,
            part: raw.part,
            cad_name: raw.cad_name,
            cad_file: raw.cad_file,
            effects: raw
                .effects
                .split(',')
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect(),
            factors,
            scans,
            created: raw.created,
            started: raw.started,
            finished: raw.finished,
            error: raw.error,
            fit_file,
            plots,
            summary,
        })
    }
}

const JOB_SELECT: &str = "SELECT j.id, j.status, j.part, j.cad_name, j.cad_file, j.effects, j.created, j.started, j.finished, j.error FROM jobs j";

struct RawJob {
    id: String,
    status: String,
    part: String,
    cad_name: String,
    cad_file: String,
    effects: String,
    created: i64,
    started: Option<i64>,
    finished: Option<i64>,
    error: Option<String>,
}

fn raw_job(r: &rusqlite::Row<'_>) -> rusqlite::Result<RawJob> {
    Ok(RawJob {
        id: r.get(0)?,
        status: r.get(1)?,
        part: r.get(2)?,
        cad_name: r.get(3)?,
        cad_file: r.get(4)?,
        effects: r.get(5)?,
        created: r.get(6)?,
        started: r.get(7)?,
        finished: r.get(8)?,
        error: r.get(9)?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dates_round_trip_against_known_instants() {
        // 2000-03-01 is day 11017; 1970-01-01 is 0; a leap day and a year end
        assert_eq!(iso_utc(0), "1970-01-01T00:00:00Z");
        assert_eq!(iso_utc(11_017 * 86_400), "2000-03-01T00:00:00Z");
        assert_eq!(iso_utc(951_782_400), "2000-02-29T00:00:00Z");
        assert_eq!(iso_utc(1_704_067_199), "2023-12-31T23:59:59Z");
        assert_eq!(parse_time("2023-12-31T23:59:59Z"), Some(1_704_067_199));
        assert_eq!(parse_time("2000-02-29"), Some(951_782_400));
        assert_eq!(parse_time("2000-02-29T01:02"), Some(951_782_400 + 3720));
        assert_eq!(parse_time("1700000000"), Some(1_700_000_000));
        for bad in ["", "2000-13-01", "2000-01", "yesterday", "2000-01-01T25:00"] {
            assert_eq!(parse_time(bad), None, "{bad}");
        }
        for s in [-86_400i64, 0, 1, 1_234_567_890, 4_102_444_800] {
            assert_eq!(parse_time(&iso_utc(s)), Some(s), "{s}");
        }
    }

    #[test]
    fn ids_are_hex_and_anything_else_is_refused() {
        let id = new_id();
        assert!(valid_id(&id), "{id}");
        assert_ne!(id, new_id());
        for bad in [
            "../../etc/passwd",
            "",
            "ABCDEF0123456789abcdef0123456789",
            &id[1..],
        ] {
            assert!(!valid_id(bad), "{bad}");
        }
    }

    #[test]
    fn a_running_job_is_failed_on_reopen_and_orphans_go() {
        let dir = tempfile::tempdir().unwrap();
        let (store, rec) = Store::open(dir.path()).unwrap();
        assert!(rec.queued.is_empty() && rec.failed_running.is_empty());
        let job = |id: &str| NewJob {
            id: id.to_string(),
            part: "tensile-bar".into(),
            cad_name: "tensile-bar".into(),
            cad_file: format!("store/cads/{id}.stl"),
            effects: vec!["curling".into()],
            factors: [("material".to_string(), serde_json::json!("PolyPor"))]
                .into_iter()
                .collect(),
            scans: vec![],
        };
        let (a, b) = (new_id(), new_id());
        store.insert_job(&job(&a)).unwrap();
        store.insert_job(&job(&b)).unwrap();
        assert!(store.set_running(&a).unwrap());
        assert!(!store.set_running(&a).unwrap());
        let orphan = store.folder("fits").join(format!("{}.json", new_id()));
        std::fs::write(&orphan, "{}").unwrap();
        drop(store);
        let (store, rec) = Store::open(dir.path()).unwrap();
        assert_eq!(rec.failed_running, vec![a.clone()]);
        assert_eq!(rec.queued, vec![b.clone()]);
        assert_eq!(rec.removed_orphans, 1);
        assert!(!orphan.exists());
        let ja = store.get(&a).unwrap().unwrap();
        assert_eq!(ja.status, Status::Failed);
        assert!(ja.error.unwrap().contains("stopped during the fit"));
        let by_material = store
            .list(&ListFilter {
                material: Some("PolyPor".into()),
                ..Default::default()
            })
            .unwrap();
        assert_eq!(by_material.len(), 2);
        let none = store
            .list(&ListFilter {
                material: Some("PolyDens".into()),
                ..Default::default()
            })
            .unwrap();
        assert!(none.is_empty());
        assert!(store.get("not-an-id").unwrap().is_none());
    }
}
