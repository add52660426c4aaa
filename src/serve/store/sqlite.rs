//! The embedded index: SQLite (`DATA/warpfit.sqlite`, rusqlite bundled, WAL, synchronous
//! FULL), for one process. The data folder is locked (`DATA/warpfit.lock`) while the process
//! runs, so a second `warpfit serve` on it stops with a message instead of sharing the queue;
//! several processes share a PostgreSQL index instead. Leases use this machine's clock (ms).

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::sync::Mutex;

use rusqlite::{params, Connection, OptionalExtension};

use super::index::Index;
use super::records::{
    rest_column, Claim, Counts, Deleted, JobRecord, ListFilter, Listed, NewFit, NewJob, Page,
    RawJob,
};
use super::time::{now_ms, now_unix};
use super::StoreError;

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
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value INTEGER NOT NULL);
CREATE TABLE IF NOT EXISTS cache (key TEXT PRIMARY KEY, generation INTEGER NOT NULL, body BLOB NOT NULL);
CREATE INDEX IF NOT EXISTS jobs_created ON jobs(created);
CREATE INDEX IF NOT EXISTS factors_name ON factors(name, value);
";

/// Columns added after the first release (a store made then gains them on open).
const ADDED_COLUMNS: [(&str, &str); 4] = [
    ("owner", "TEXT"),
    ("lease_until", "INTEGER"),
    ("attempts", "INTEGER NOT NULL DEFAULT 0"),
    ("rest", "TEXT"),
];

/// The job columns, the views and factors as JSON arrays, the fit, and the count of all rows
/// the filter matches: a whole page in one statement.
const JOB_SELECT: &str = "SELECT j.id, j.status, j.part, j.cad_name, j.cad_file, j.effects, j.created, j.started, j.finished, j.error, j.attempts, j.owner,
 (SELECT json_group_array(json_array(s.file, s.name, s.points, s.bytes) ORDER BY s.view) FROM scans s WHERE s.job_id = j.id),
 (SELECT json_group_array(json_array(f.name, f.value) ORDER BY f.position) FROM factors f WHERE f.job_id = j.id),
 fi.file, fi.plots, fi.summary, count(*) OVER (), j.rest
 FROM jobs j LEFT JOIN fits fi ON fi.job_id = j.id";

fn raw_job(r: &rusqlite::Row<'_>) -> rusqlite::Result<(RawJob, i64)> {
    Ok((
        RawJob {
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
            attempts: r.get(10)?,
            owner: r.get(11)?,
            scans: r.get(12)?,
            factors: r.get(13)?,
            fit_file: r.get(14)?,
            plots: r.get(15)?,
            summary: r.get(16)?,
            rest: r.get(18)?,
        },
        r.get(17)?,
    ))
}

/// The SQLite index of one data folder.
pub struct SqliteIndex {
    db_path: PathBuf,
    conn: Mutex<Connection>,
    /// Held open for the lock on `DATA/warpfit.lock`.
    _lock: std::fs::File,
}

impl SqliteIndex {
    /// Opens (or creates) `root/warpfit.sqlite`, locking the folder for this process.
    pub fn open(root: &Path) -> Result<SqliteIndex, StoreError> {
        let lock_path = root.join("warpfit.lock");
        let lock = std::fs::OpenOptions::new()
            .create(true)
            .truncate(false)
            .write(true)
            .open(&lock_path)
            .map_err(|source| StoreError::Io {
                path: lock_path.clone(),
                source,
            })?;
        if lock.try_lock().is_err() {
            return Err(StoreError::Open {
                place: root.display().to_string(),
                message: "another warpfit serve uses this data folder (SQLite serves one process; for several, give them one --store postgres://…)".into(),
            });
        }
        let db_path = root.join("warpfit.sqlite");
        let place = db_path.display().to_string();
        let db = |source: rusqlite::Error| StoreError::Db {
            place: place.clone(),
            source: Box::new(source),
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
        let have: HashSet<String> = conn
            .prepare("SELECT name FROM pragma_table_info('jobs')")
            .and_then(|mut st| {
                st.query_map([], |r| r.get::<_, String>(0))?
                    .collect::<Result<_, _>>()
            })
            .map_err(db)?;
        for (col, ty) in ADDED_COLUMNS {
            if !have.contains(col) {
                conn.execute_batch(&format!("ALTER TABLE jobs ADD COLUMN {col} {ty}"))
                    .map_err(db)?;
            }
        }
        Ok(SqliteIndex {
            db_path,
            conn: Mutex::new(conn),
            _lock: lock,
        })
    }

    fn db_err(&self, source: rusqlite::Error) -> StoreError {
        StoreError::Db {
            place: self.place(),
            source: Box::new(source),
        }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Connection> {
        // a panic while holding the lock cannot leave a half transaction (rusqlite rolls back
        // on drop), so a poisoned lock is still usable
        self.conn.lock().unwrap_or_else(|p| p.into_inner())
    }

    fn assemble(&self, raw: RawJob) -> Result<JobRecord, StoreError> {
        let id = raw.id.clone();
        raw.assemble().map_err(|message| StoreError::Corrupt {
            place: self.place(),
            id,
            message,
        })
    }
}

impl Index for SqliteIndex {
    fn kind(&self) -> &'static str {
        "sqlite"
    }

    fn place(&self) -> String {
        self.db_path.display().to_string()
    }

    fn insert_job(&self, job: &NewJob) -> Result<(), StoreError> {
        let mut conn = self.lock();
        let tx = conn.transaction().map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT INTO jobs (id, status, part, cad_name, cad_file, effects, created, attempts, rest) VALUES (?1, 'queued', ?2, ?3, ?4, ?5, ?6, 0, ?7)",
            params![job.id, job.part, job.cad_name, job.cad_file, job.effects.join(","), now_unix(), rest_column(&job.rest)],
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

    fn claim(&self, owner: &str, lease_ms: i64) -> Result<Option<Claim>, StoreError> {
        let now = now_ms();
        let conn = self.lock();
        conn.query_row(
            "UPDATE jobs SET status = 'running', owner = ?1, lease_until = ?2 + ?3, started = ?4, attempts = attempts + 1
             WHERE id = (SELECT id FROM jobs WHERE status = 'queued' OR (status = 'running' AND (lease_until IS NULL OR lease_until < ?2))
                         ORDER BY created, rowid LIMIT 1)
             RETURNING id, attempts",
            params![owner, now, lease_ms, now / 1000],
            |r| {
                Ok(Claim {
                    id: r.get(0)?,
                    attempts: r.get::<_, i64>(1)?.clamp(0, u32::MAX as i64) as u32,
                })
            },
        )
        .optional()
        .map_err(|e| self.db_err(e))
    }

    fn renew(&self, owner: &str, lease_ms: i64) -> Result<usize, StoreError> {
        let conn = self.lock();
        conn.execute(
            "UPDATE jobs SET lease_until = ?2 WHERE owner = ?1 AND status = 'running'",
            params![owner, now_ms() + lease_ms],
        )
        .map_err(|e| self.db_err(e))
    }

    fn release(&self, id: &str, owner: &str) -> Result<bool, StoreError> {
        let conn = self.lock();
        let n = conn
            .execute(
                "UPDATE jobs SET status = 'queued', owner = NULL, lease_until = NULL, started = NULL, attempts = max(attempts - 1, 0)
                 WHERE id = ?1 AND owner = ?2 AND status = 'running'",
                params![id, owner],
            )
            .map_err(|e| self.db_err(e))?;
        Ok(n == 1)
    }

    fn expire_owners(&self, dead: &dyn Fn(&str) -> bool) -> Result<Vec<String>, StoreError> {
        let conn = self.lock();
        let running: Vec<(String, String)> = conn
            .prepare("SELECT id, owner FROM jobs WHERE status = 'running' AND owner IS NOT NULL ORDER BY created, rowid")
            .and_then(|mut st| {
                st.query_map([], |r| Ok((r.get(0)?, r.get(1)?)))?
                    .collect::<Result<_, _>>()
            })
            .map_err(|e| self.db_err(e))?;
        let mut freed = Vec::new();
        for (id, owner) in running {
            if dead(&owner) {
                conn.execute(
                    "UPDATE jobs SET lease_until = 0 WHERE id = ?1 AND owner = ?2 AND status = 'running'",
                    params![id, owner],
                )
                .map_err(|e| self.db_err(e))?;
                freed.push(id);
            }
        }
        // rows of the first release: running without an owner, from a process now gone
        let orphaned: Vec<String> = conn
            .prepare("SELECT id FROM jobs WHERE status = 'running' AND owner IS NULL ORDER BY created, rowid")
            .and_then(|mut st| st.query_map([], |r| r.get(0))?.collect::<Result<_, _>>())
            .map_err(|e| self.db_err(e))?;
        freed.extend(orphaned);
        Ok(freed)
    }

    fn finish_done(&self, id: &str, owner: &str, fit: &NewFit) -> Result<bool, StoreError> {
        let summary = serde_json::to_string(&fit.summary).map_err(|e| StoreError::Corrupt {
            place: self.place(),
            id: id.to_string(),
            message: e.to_string(),
        })?;
        let plots = serde_json::json!(fit.plots).to_string();
        let mut conn = self.lock();
        let tx = conn.transaction().map_err(|e| self.db_err(e))?;
        let n = tx
            .execute(
                "UPDATE jobs SET status = 'done', finished = ?3, error = NULL, owner = NULL, lease_until = NULL
                 WHERE id = ?1 AND owner = ?2 AND status = 'running'",
                params![id, owner, now_unix()],
            )
            .map_err(|e| self.db_err(e))?;
        if n != 1 {
            return Ok(false);
        }
        tx.execute(
            "INSERT OR REPLACE INTO fits (job_id, file, plots, summary) VALUES (?1, ?2, ?3, ?4)",
            params![id, fit.fit_file, plots, summary],
        )
        .map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT INTO meta (key, value) VALUES ('generation', 1) ON CONFLICT (key) DO UPDATE SET value = value + 1",
            [],
        )
        .map_err(|e| self.db_err(e))?;
        tx.commit().map_err(|e| self.db_err(e))?;
        Ok(true)
    }

    fn finish_failed(
        &self,
        id: &str,
        owner: Option<&str>,
        message: &str,
    ) -> Result<bool, StoreError> {
        let conn = self.lock();
        let n = conn
            .execute(
                "UPDATE jobs SET status = 'failed', finished = ?2, error = ?3, owner = NULL, lease_until = NULL
                 WHERE id = ?1 AND (?4 IS NULL OR (owner = ?4 AND status = 'running'))",
                params![id, now_unix(), message, owner],
            )
            .map_err(|e| self.db_err(e))?;
        Ok(n == 1)
    }

    fn get(&self, id: &str) -> Result<Option<JobRecord>, StoreError> {
        let raw = {
            let conn = self.lock();
            conn.query_row(
                &format!("{JOB_SELECT} WHERE j.id = ?1"),
                params![id],
                raw_job,
            )
            .optional()
            .map_err(|e| self.db_err(e))?
        };
        raw.map(|(r, _)| self.assemble(r)).transpose()
    }

    fn list(&self, filter: &ListFilter, page: Page) -> Result<Listed, StoreError> {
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
        args.push((page.limit as i64).into());
        args.push((page.offset as i64).into());
        sql.push_str(&format!(
            " ORDER BY j.created DESC, j.id LIMIT ?{} OFFSET ?{}",
            args.len() - 1,
            args.len()
        ));
        let rows: Vec<(RawJob, i64)> = {
            let conn = self.lock();
            let mut st = conn.prepare(&sql).map_err(|e| self.db_err(e))?;
            let rows = st
                .query_map(rusqlite::params_from_iter(args), raw_job)
                .and_then(|rows| rows.collect::<Result<Vec<_>, _>>())
                .map_err(|e| self.db_err(e))?;
            rows
        };
        let total = rows.first().map_or(0, |(_, n)| (*n).max(0) as usize);
        let jobs = rows
            .into_iter()
            .map(|(r, _)| self.assemble(r))
            .collect::<Result<_, _>>()?;
        Ok(Listed { jobs, total })
    }

    fn counts(&self) -> Result<Counts, StoreError> {
        let conn = self.lock();
        conn.query_row(
            "SELECT count(*) FILTER (WHERE status = 'queued'), count(*) FILTER (WHERE status = 'running') FROM jobs",
            [],
            |r| {
                Ok(Counts {
                    queued: r.get::<_, i64>(0)?.max(0) as usize,
                    running: r.get::<_, i64>(1)?.max(0) as usize,
                })
            },
        )
        .map_err(|e| self.db_err(e))
    }

    fn delete(&self, id: &str) -> Result<Deleted, StoreError> {
        let Some(job) = self.get(id)? else {
            return Ok(Deleted::NotFound);
        };
        let mut conn = self.lock();
        let tx = conn.transaction().map_err(|e| self.db_err(e))?;
        let status: Option<String> = tx
            .query_row("SELECT status FROM jobs WHERE id = ?1", params![id], |r| {
                r.get(0)
            })
            .optional()
            .map_err(|e| self.db_err(e))?;
        match status.as_deref() {
            None => return Ok(Deleted::NotFound),
            Some("running") => return Ok(Deleted::Running),
            Some(_) => {}
        }
        let had_fit = tx
            .execute("DELETE FROM fits WHERE job_id = ?1", params![id])
            .map_err(|e| self.db_err(e))?;
        for sql in [
            "DELETE FROM scans WHERE job_id = ?1",
            "DELETE FROM factors WHERE job_id = ?1",
            "DELETE FROM jobs WHERE id = ?1",
        ] {
            tx.execute(sql, params![id]).map_err(|e| self.db_err(e))?;
        }
        if had_fit > 0 {
            tx.execute(
                "INSERT INTO meta (key, value) VALUES ('generation', 1) ON CONFLICT (key) DO UPDATE SET value = value + 1",
                [],
            )
            .map_err(|e| self.db_err(e))?;
        }
        tx.commit().map_err(|e| self.db_err(e))?;
        Ok(Deleted::Gone(Box::new(job)))
    }

    fn finished_before(&self, before: i64) -> Result<Vec<String>, StoreError> {
        let conn = self.lock();
        conn.prepare("SELECT id FROM jobs WHERE status IN ('done', 'failed') AND finished < ?1 ORDER BY finished, id")
            .and_then(|mut st| {
                st.query_map(params![before], |r| r.get(0))?
                    .collect::<Result<_, _>>()
            })
            .map_err(|e| self.db_err(e))
    }

    fn ids(&self) -> Result<(HashSet<String>, HashSet<String>), StoreError> {
        let conn = self.lock();
        let ids = |sql: &str| -> Result<HashSet<String>, StoreError> {
            conn.prepare(sql)
                .and_then(|mut st| {
                    st.query_map([], |r| r.get::<_, String>(0))?
                        .collect::<Result<_, _>>()
                })
                .map_err(|e| self.db_err(e))
        };
        Ok((ids("SELECT id FROM jobs")?, ids("SELECT job_id FROM fits")?))
    }

    fn generation(&self) -> Result<i64, StoreError> {
        let conn = self.lock();
        conn.query_row(
            "SELECT coalesce((SELECT value FROM meta WHERE key = 'generation'), 0)",
            [],
            |r| r.get(0),
        )
        .map_err(|e| self.db_err(e))
    }

    fn cache_get(&self, key: &str, generation: i64) -> Result<Option<Vec<u8>>, StoreError> {
        let conn = self.lock();
        conn.query_row(
            "SELECT body FROM cache WHERE key = ?1 AND generation = ?2",
            params![key, generation],
            |r| r.get(0),
        )
        .optional()
        .map_err(|e| self.db_err(e))
    }

    fn cache_put(&self, key: &str, generation: i64, body: &[u8]) -> Result<(), StoreError> {
        let mut conn = self.lock();
        let tx = conn.transaction().map_err(|e| self.db_err(e))?;
        tx.execute(
            "DELETE FROM cache WHERE generation < ?1",
            params![generation],
        )
        .map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT INTO cache (key, generation, body) VALUES (?1, ?2, ?3)
             ON CONFLICT (key) DO UPDATE SET generation = excluded.generation, body = excluded.body",
            params![key, generation, body],
        )
        .map_err(|e| self.db_err(e))?;
        tx.commit().map_err(|e| self.db_err(e))
    }
}
