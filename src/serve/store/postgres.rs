//! The shared index: PostgreSQL (the `postgres` crate, synchronous; called from worker and
//! blocking threads only), for several `warpfit serve` processes on one database. The job
//! queue is the `jobs` table: a process takes the oldest job with `SELECT … FOR UPDATE SKIP
//! LOCKED`, so two processes never take the same one, and holds it under a lease on the
//! database's clock (`lease_until`, ms) that it renews while the fit runs. A job whose lease
//! ran out (its process died) is taken by the next claim, from any process.

use std::collections::HashSet;
use std::sync::Mutex;

use postgres::types::ToSql;
use postgres::{Client, NoTls};

use super::index::Index;
use super::records::{
    rest_column, Claim, Counts, Deleted, JobRecord, ListFilter, Listed, NewFit, NewJob, Page,
    RawJob,
};
use super::time::now_unix;
use super::StoreError;

const SCHEMA: &str = "
CREATE TABLE IF NOT EXISTS jobs (
    seq BIGSERIAL,
    id TEXT PRIMARY KEY,
    status TEXT NOT NULL CHECK (status IN ('queued', 'running', 'done', 'failed')),
    part TEXT NOT NULL,
    cad_name TEXT NOT NULL,
    cad_file TEXT NOT NULL,
    effects TEXT NOT NULL,
    created BIGINT NOT NULL,
    started BIGINT,
    finished BIGINT,
    error TEXT,
    owner TEXT,
    lease_until BIGINT,
    attempts INTEGER NOT NULL DEFAULT 0,
    rest TEXT
);
ALTER TABLE jobs ADD COLUMN IF NOT EXISTS rest TEXT;
CREATE TABLE IF NOT EXISTS scans (
    job_id TEXT NOT NULL REFERENCES jobs(id),
    view INTEGER NOT NULL,
    file TEXT NOT NULL,
    name TEXT NOT NULL,
    points BIGINT NOT NULL,
    bytes BIGINT NOT NULL,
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
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value BIGINT NOT NULL);
CREATE TABLE IF NOT EXISTS cache (key TEXT PRIMARY KEY, generation BIGINT NOT NULL, body BYTEA NOT NULL);
CREATE INDEX IF NOT EXISTS jobs_created ON jobs(created);
CREATE INDEX IF NOT EXISTS jobs_queue ON jobs(status, created, seq);
CREATE INDEX IF NOT EXISTS factors_name ON factors(name, value);
";

/// The database's clock in ms.
const NOW_MS: &str = "(extract(epoch from clock_timestamp()) * 1000)::bigint";

/// As in the SQLite index: a whole page in one statement.
const JOB_SELECT: &str = "SELECT j.id, j.status, j.part, j.cad_name, j.cad_file, j.effects, j.created, j.started, j.finished, j.error, j.attempts::bigint, j.owner,
 (SELECT coalesce(json_agg(json_build_array(s.file, s.name, s.points, s.bytes) ORDER BY s.view), '[]'::json)::text FROM scans s WHERE s.job_id = j.id),
 (SELECT coalesce(json_agg(json_build_array(f.name, f.value) ORDER BY f.position), '[]'::json)::text FROM factors f WHERE f.job_id = j.id),
 fi.file, fi.plots, fi.summary, count(*) OVER (), j.rest
 FROM jobs j LEFT JOIN fits fi ON fi.job_id = j.id";

const BUMP_GENERATION: &str = "INSERT INTO meta (key, value) VALUES ('generation', 1) ON CONFLICT (key) DO UPDATE SET value = meta.value + 1";

fn raw_job(r: &postgres::Row) -> Result<(RawJob, i64), postgres::Error> {
    Ok((
        RawJob {
            id: r.try_get(0)?,
            status: r.try_get(1)?,
            part: r.try_get(2)?,
            cad_name: r.try_get(3)?,
            cad_file: r.try_get(4)?,
            effects: r.try_get(5)?,
            created: r.try_get(6)?,
            started: r.try_get(7)?,
            finished: r.try_get(8)?,
            error: r.try_get(9)?,
            attempts: r.try_get(10)?,
            owner: r.try_get(11)?,
            scans: r.try_get(12)?,
            factors: r.try_get(13)?,
            fit_file: r.try_get(14)?,
            plots: r.try_get(15)?,
            summary: r.try_get(16)?,
            rest: r.try_get(18)?,
        },
        r.try_get(17)?,
    ))
}

/// A `postgres://` URL with its password hidden.
pub fn redact(url: &str) -> String {
    let Some((scheme, rest)) = url.split_once("://") else {
        return url.to_string();
    };
    match rest.split_once('@') {
        Some((user, host)) if user.contains(':') => {
            let name = user.split(':').next().unwrap_or("");
            format!("{scheme}://{name}:***@{host}")
        }
        _ => url.to_string(),
    }
}

/// The PostgreSQL index: one connection per process, opened again when it breaks.
pub struct PgIndex {
    url: String,
    client: Mutex<Client>,
}

fn connect(url: &str) -> Result<Client, postgres::Error> {
    let mut config: postgres::Config = url.parse()?;
    config.connect_timeout(std::time::Duration::from_secs(10));
    config.application_name("warpfit serve");
    config.connect(NoTls)
}

impl PgIndex {
    /// Connects and makes the tables (once, under an advisory lock, whichever process
    /// comes first).
    pub fn open(url: &str) -> Result<PgIndex, StoreError> {
        let place = redact(url);
        let db = |e: postgres::Error| StoreError::Db {
            place: place.clone(),
            source: Box::new(e),
        };
        let mut client = connect(url).map_err(db)?;
        let mut tx = client.transaction().map_err(db)?;
        tx.execute("SELECT pg_advisory_xact_lock(7215001)", &[])
            .map_err(db)?;
        tx.batch_execute(SCHEMA).map_err(db)?;
        tx.commit().map_err(db)?;
        Ok(PgIndex {
            url: url.to_string(),
            client: Mutex::new(client),
        })
    }

    fn db_err(&self, source: postgres::Error) -> StoreError {
        StoreError::Db {
            place: self.place(),
            source: Box::new(source),
        }
    }

    /// The connection, opened again if the server closed it.
    fn client(&self) -> Result<std::sync::MutexGuard<'_, Client>, StoreError> {
        let mut c = self.client.lock().unwrap_or_else(|p| p.into_inner());
        if c.is_closed() {
            *c = connect(&self.url).map_err(|e| self.db_err(e))?;
        }
        Ok(c)
    }

    fn assemble(&self, raw: RawJob) -> Result<JobRecord, StoreError> {
        let id = raw.id.clone();
        raw.assemble().map_err(|message| StoreError::Corrupt {
            place: self.place(),
            id,
            message,
        })
    }

    fn strings(&self, sql: &str, args: &[&(dyn ToSql + Sync)]) -> Result<Vec<String>, StoreError> {
        let rows = self
            .client()?
            .query(sql, args)
            .map_err(|e| self.db_err(e))?;
        rows.iter()
            .map(|r| r.try_get::<_, String>(0).map_err(|e| self.db_err(e)))
            .collect()
    }
}

impl Index for PgIndex {
    fn kind(&self) -> &'static str {
        "postgres"
    }

    fn place(&self) -> String {
        redact(&self.url)
    }

    fn insert_job(&self, job: &NewJob) -> Result<(), StoreError> {
        let mut c = self.client()?;
        let mut tx = c.transaction().map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT INTO jobs (id, status, part, cad_name, cad_file, effects, created, attempts, rest) VALUES ($1, 'queued', $2, $3, $4, $5, $6, 0, $7)",
            &[&job.id, &job.part, &job.cad_name, &job.cad_file, &job.effects.join(","), &now_unix(), &rest_column(&job.rest)],
        )
        .map_err(|e| self.db_err(e))?;
        for (i, s) in job.scans.iter().enumerate() {
            tx.execute(
                "INSERT INTO scans (job_id, view, file, name, points, bytes) VALUES ($1, $2, $3, $4, $5, $6)",
                &[&job.id, &(i as i32), &s.file, &s.name, &(s.points as i64), &(s.bytes as i64)],
            )
            .map_err(|e| self.db_err(e))?;
        }
        for (i, (k, v)) in job.factors.iter().enumerate() {
            tx.execute(
                "INSERT INTO factors (job_id, position, name, value) VALUES ($1, $2, $3, $4)",
                &[&job.id, &(i as i32), k, &v.to_string()],
            )
            .map_err(|e| self.db_err(e))?;
        }
        tx.commit().map_err(|e| self.db_err(e))
    }

    fn claim(&self, owner: &str, lease_ms: i64) -> Result<Option<Claim>, StoreError> {
        let sql = format!(
            "WITH next AS (
                SELECT id FROM jobs
                WHERE status = 'queued' OR (status = 'running' AND (lease_until IS NULL OR lease_until < {NOW_MS}))
                ORDER BY created, seq LIMIT 1 FOR UPDATE SKIP LOCKED)
             UPDATE jobs j SET status = 'running', owner = $1, lease_until = {NOW_MS} + $2::bigint,
                 started = $3::bigint, attempts = j.attempts + 1
             FROM next WHERE j.id = next.id
             RETURNING j.id, j.attempts"
        );
        let row = self
            .client()?
            .query_opt(&sql, &[&owner, &lease_ms, &now_unix()])
            .map_err(|e| self.db_err(e))?;
        row.map(|r| {
            Ok(Claim {
                id: r.try_get(0).map_err(|e| self.db_err(e))?,
                attempts: r.try_get::<_, i32>(1).map_err(|e| self.db_err(e))?.max(0) as u32,
            })
        })
        .transpose()
    }

    fn renew(&self, owner: &str, lease_ms: i64) -> Result<usize, StoreError> {
        let sql = format!(
            "UPDATE jobs SET lease_until = {NOW_MS} + $2::bigint WHERE owner = $1 AND status = 'running'"
        );
        let n = self
            .client()?
            .execute(&sql, &[&owner, &lease_ms])
            .map_err(|e| self.db_err(e))?;
        Ok(n as usize)
    }

    fn release(&self, id: &str, owner: &str) -> Result<bool, StoreError> {
        let n = self
            .client()?
            .execute(
                "UPDATE jobs SET status = 'queued', owner = NULL, lease_until = NULL, started = NULL, attempts = greatest(attempts - 1, 0)
                 WHERE id = $1 AND owner = $2 AND status = 'running'",
                &[&id, &owner],
            )
            .map_err(|e| self.db_err(e))?;
        Ok(n == 1)
    }

    fn expire_owners(&self, dead: &dyn Fn(&str) -> bool) -> Result<Vec<String>, StoreError> {
        let rows = self
            .client()?
            .query(
                "SELECT id, owner FROM jobs WHERE status = 'running' AND owner IS NOT NULL ORDER BY created, seq",
                &[],
            )
            .map_err(|e| self.db_err(e))?;
        let mut freed = Vec::new();
        for r in rows {
            let id: String = r.try_get(0).map_err(|e| self.db_err(e))?;
            let owner: String = r.try_get(1).map_err(|e| self.db_err(e))?;
            if dead(&owner) {
                self.client()?
                    .execute(
                        "UPDATE jobs SET lease_until = 0 WHERE id = $1 AND owner = $2 AND status = 'running'",
                        &[&id, &owner],
                    )
                    .map_err(|e| self.db_err(e))?;
                freed.push(id);
            }
        }
        Ok(freed)
    }

    fn finish_done(&self, id: &str, owner: &str, fit: &NewFit) -> Result<bool, StoreError> {
        let summary = serde_json::to_string(&fit.summary).map_err(|e| StoreError::Corrupt {
            place: self.place(),
            id: id.to_string(),
            message: e.to_string(),
        })?;
        let plots = serde_json::json!(fit.plots).to_string();
        let mut c = self.client()?;
        let mut tx = c.transaction().map_err(|e| self.db_err(e))?;
        let n = tx
            .execute(
                "UPDATE jobs SET status = 'done', finished = $3::bigint, error = NULL, owner = NULL, lease_until = NULL
                 WHERE id = $1 AND owner = $2 AND status = 'running'",
                &[&id, &owner, &now_unix()],
            )
            .map_err(|e| self.db_err(e))?;
        if n != 1 {
            return Ok(false);
        }
        tx.execute(
            "INSERT INTO fits (job_id, file, plots, summary) VALUES ($1, $2, $3, $4)
             ON CONFLICT (job_id) DO UPDATE SET file = excluded.file, plots = excluded.plots, summary = excluded.summary",
            &[&id, &fit.fit_file, &plots, &summary],
        )
        .map_err(|e| self.db_err(e))?;
        tx.execute(BUMP_GENERATION, &[])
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
        let n = self
            .client()?
            .execute(
                "UPDATE jobs SET status = 'failed', finished = $2::bigint, error = $3, owner = NULL, lease_until = NULL
                 WHERE id = $1 AND ($4::text IS NULL OR (owner = $4::text AND status = 'running'))",
                &[&id, &now_unix(), &message, &owner],
            )
            .map_err(|e| self.db_err(e))?;
        Ok(n == 1)
    }

    fn get(&self, id: &str) -> Result<Option<JobRecord>, StoreError> {
        let row = self
            .client()?
            .query_opt(&format!("{JOB_SELECT} WHERE j.id = $1"), &[&id])
            .map_err(|e| self.db_err(e))?;
        match row {
            Some(r) => {
                let (raw, _) = raw_job(&r).map_err(|e| self.db_err(e))?;
                Ok(Some(self.assemble(raw)?))
            }
            None => Ok(None),
        }
    }

    fn list(&self, filter: &ListFilter, page: Page) -> Result<Listed, StoreError> {
        let mut sql = format!("{JOB_SELECT} WHERE true");
        let mut args: Vec<Box<dyn ToSql + Sync>> = Vec::new();
        if let Some(p) = &filter.part {
            args.push(Box::new(p.clone()));
            sql.push_str(&format!(" AND j.part = ${}", args.len()));
        }
        if let Some(m) = &filter.material {
            args.push(Box::new(serde_json::Value::String(m.clone()).to_string()));
            sql.push_str(&format!(
                " AND EXISTS (SELECT 1 FROM factors f WHERE f.job_id = j.id AND f.name = 'material' AND f.value = ${})",
                args.len()
            ));
        }
        if let Some(s) = filter.since {
            args.push(Box::new(s));
            sql.push_str(&format!(" AND j.created >= ${}::bigint", args.len()));
        }
        if let Some(s) = filter.status {
            args.push(Box::new(s.as_str().to_string()));
            sql.push_str(&format!(" AND j.status = ${}", args.len()));
        }
        args.push(Box::new(page.limit as i64));
        args.push(Box::new(page.offset as i64));
        sql.push_str(&format!(
            " ORDER BY j.created DESC, j.id LIMIT ${}::bigint OFFSET ${}::bigint",
            args.len() - 1,
            args.len()
        ));
        let refs: Vec<&(dyn ToSql + Sync)> = args.iter().map(|a| a.as_ref()).collect();
        let rows = self
            .client()?
            .query(&sql, &refs)
            .map_err(|e| self.db_err(e))?;
        let mut total = 0;
        let mut jobs = Vec::with_capacity(rows.len());
        for r in &rows {
            let (raw, n) = raw_job(r).map_err(|e| self.db_err(e))?;
            total = n.max(0) as usize;
            jobs.push(self.assemble(raw)?);
        }
        Ok(Listed { jobs, total })
    }

    fn counts(&self) -> Result<Counts, StoreError> {
        let r = self
            .client()?
            .query_one(
                "SELECT count(*) FILTER (WHERE status = 'queued'), count(*) FILTER (WHERE status = 'running') FROM jobs",
                &[],
            )
            .map_err(|e| self.db_err(e))?;
        let get = |i: usize| -> Result<usize, StoreError> {
            Ok(r.try_get::<_, i64>(i).map_err(|e| self.db_err(e))?.max(0) as usize)
        };
        Ok(Counts {
            queued: get(0)?,
            running: get(1)?,
        })
    }

    fn delete(&self, id: &str) -> Result<Deleted, StoreError> {
        let Some(job) = self.get(id)? else {
            return Ok(Deleted::NotFound);
        };
        let mut c = self.client()?;
        let mut tx = c.transaction().map_err(|e| self.db_err(e))?;
        let status: Option<String> = tx
            .query_opt("SELECT status FROM jobs WHERE id = $1 FOR UPDATE", &[&id])
            .map_err(|e| self.db_err(e))?
            .map(|r| r.try_get(0))
            .transpose()
            .map_err(|e| self.db_err(e))?;
        match status.as_deref() {
            None => return Ok(Deleted::NotFound),
            Some("running") => return Ok(Deleted::Running),
            Some(_) => {}
        }
        let had_fit = tx
            .execute("DELETE FROM fits WHERE job_id = $1", &[&id])
            .map_err(|e| self.db_err(e))?;
        for sql in [
            "DELETE FROM scans WHERE job_id = $1",
            "DELETE FROM factors WHERE job_id = $1",
            "DELETE FROM jobs WHERE id = $1",
        ] {
            tx.execute(sql, &[&id]).map_err(|e| self.db_err(e))?;
        }
        if had_fit > 0 {
            tx.execute(BUMP_GENERATION, &[])
                .map_err(|e| self.db_err(e))?;
        }
        tx.commit().map_err(|e| self.db_err(e))?;
        Ok(Deleted::Gone(Box::new(job)))
    }

    fn finished_before(&self, before: i64) -> Result<Vec<String>, StoreError> {
        self.strings(
            "SELECT id FROM jobs WHERE status IN ('done', 'failed') AND finished < $1::bigint ORDER BY finished, id",
            &[&before],
        )
    }

    fn ids(&self) -> Result<(HashSet<String>, HashSet<String>), StoreError> {
        Ok((
            self.strings("SELECT id FROM jobs", &[])?
                .into_iter()
                .collect(),
            self.strings("SELECT job_id FROM fits", &[])?
                .into_iter()
                .collect(),
        ))
    }

    fn generation(&self) -> Result<i64, StoreError> {
        let r = self
            .client()?
            .query_one(
                "SELECT coalesce((SELECT value FROM meta WHERE key = 'generation'), 0)::bigint",
                &[],
            )
            .map_err(|e| self.db_err(e))?;
        r.try_get(0).map_err(|e| self.db_err(e))
    }

    fn cache_get(&self, key: &str, generation: i64) -> Result<Option<Vec<u8>>, StoreError> {
        let row = self
            .client()?
            .query_opt(
                "SELECT body FROM cache WHERE key = $1 AND generation = $2::bigint",
                &[&key, &generation],
            )
            .map_err(|e| self.db_err(e))?;
        row.map(|r| r.try_get(0).map_err(|e| self.db_err(e)))
            .transpose()
    }

    fn cache_put(&self, key: &str, generation: i64, body: &[u8]) -> Result<(), StoreError> {
        let mut c = self.client()?;
        let mut tx = c.transaction().map_err(|e| self.db_err(e))?;
        tx.execute(
            "DELETE FROM cache WHERE generation < $1::bigint",
            &[&generation],
        )
        .map_err(|e| self.db_err(e))?;
        tx.execute(
            "INSERT INTO cache (key, generation, body) VALUES ($1, $2::bigint, $3)
             ON CONFLICT (key) DO UPDATE SET generation = excluded.generation, body = excluded.body",
            &[&key, &generation, &body],
        )
        .map_err(|e| self.db_err(e))?;
        tx.commit().map_err(|e| self.db_err(e))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn passwords_are_hidden_in_messages() {
        assert_eq!(
            redact("postgres://warp:s3cret@db.plant:5432/warpfit"),
            "postgres://warp:***@db.plant:5432/warpfit"
        );
        assert_eq!(
            redact("postgres://warp@db:5432/warpfit"),
            "postgres://warp@db:5432/warpfit"
        );
        assert_eq!(redact("nonsense"), "nonsense");
    }
}
