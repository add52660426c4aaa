//! The index behind the store: jobs, views, factors, fits, the job queue with its leases, a
//! counter of changes to the stored fits and a cache keyed on it. Two backends implement it
//! with the same meaning: [`super::sqlite`] (embedded, one process) and [`super::postgres`]
//! (several processes on one or several machines).
//!
//! Leases: a process takes a job ([`Index::claim`]) for `lease_ms`, renews it while the fit
//! runs ([`Index::renew`]), and records the end only while it still holds the job. A job whose
//! lease ran out (its process died) is taken again by the next claim. The time of a lease is
//! the database's clock where there is one (PostgreSQL), so the machines' clocks need not
//! agree.

use std::collections::HashSet;

use super::records::{Claim, Counts, Deleted, JobRecord, ListFilter, Listed, NewFit, NewJob, Page};
use super::StoreError;

/// The operations of an index; every one is a single statement or one transaction.
pub trait Index: Send + Sync {
    /// `sqlite` or `postgres`.
    fn kind(&self) -> &'static str;
    /// Where it is, for messages (a path, or the URL without its password).
    fn place(&self) -> String;
    /// Records a submitted job, status `queued`.
    fn insert_job(&self, job: &NewJob) -> Result<(), StoreError>;
    /// Takes the oldest queued job, or a running one whose lease ran out, for `owner`.
    fn claim(&self, owner: &str, lease_ms: i64) -> Result<Option<Claim>, StoreError>;
    /// Extends the leases of every job `owner` runs; returns how many it still holds.
    fn renew(&self, owner: &str, lease_ms: i64) -> Result<usize, StoreError>;
    /// Gives a running job of `owner` back to the queue (a stop before the fit ended); its
    /// attempt is not counted.
    fn release(&self, id: &str, owner: &str) -> Result<bool, StoreError>;
    /// Ends every lease held by an owner that `dead` says is gone, so that its jobs are taken
    /// at once; returns the jobs freed.
    fn expire_owners(&self, dead: &dyn Fn(&str) -> bool) -> Result<Vec<String>, StoreError>;
    /// Records the fit and marks the job `done` if `owner` still holds it (false: the lease was
    /// lost, another process runs the job).
    fn finish_done(&self, id: &str, owner: &str, fit: &NewFit) -> Result<bool, StoreError>;
    /// Marks the job `failed`: held by `owner`, or with `None` whatever its state.
    fn finish_failed(
        &self,
        id: &str,
        owner: Option<&str>,
        message: &str,
    ) -> Result<bool, StoreError>;
    /// The job `id` (a valid id), in one query.
    fn get(&self, id: &str) -> Result<Option<JobRecord>, StoreError>;
    /// A page of the jobs matching `filter`, newest first, in one query.
    fn list(&self, filter: &ListFilter, page: Page) -> Result<Listed, StoreError>;
    /// Jobs queued and running.
    fn counts(&self) -> Result<Counts, StoreError>;
    /// Deletes a job that is not running, with its views, factors and fit.
    fn delete(&self, id: &str) -> Result<Deleted, StoreError>;
    /// Done or failed jobs that finished before `before` (Unix seconds).
    fn finished_before(&self, before: i64) -> Result<Vec<String>, StoreError>;
    /// The ids of all jobs and of all fits.
    fn ids(&self) -> Result<(HashSet<String>, HashSet<String>), StoreError>;
    /// A counter that changes whenever a fit is recorded or deleted.
    fn generation(&self) -> Result<i64, StoreError>;
    /// A cached body, if it was stored at `generation`.
    fn cache_get(&self, key: &str, generation: i64) -> Result<Option<Vec<u8>>, StoreError>;
    /// Stores a body computed at `generation`; entries of older generations go.
    fn cache_put(&self, key: &str, generation: i64, body: &[u8]) -> Result<(), StoreError>;
}

/// This process's name as a job owner: `HOST:PID:NONCE`.
pub fn owner_name() -> String {
    let host = std::fs::read_to_string("/proc/sys/kernel/hostname")
        .or_else(|_| std::fs::read_to_string("/etc/hostname"))
        .map(|h| h.trim().to_string())
        .ok()
        .filter(|h| !h.is_empty() && !h.contains(':'))
        .unwrap_or_else(|| "localhost".to_string());
    format!("{host}:{}:{}", std::process::id(), &super::new_id()[..8])
}

/// Whether `owner` names a process on this machine that no longer runs (its pid is gone, or
/// it is this process under another nonce, i.e. before a restart that reused the pid).
pub fn dead_on_this_host(owner: &str, me: &str) -> bool {
    let mut mine = me.split(':');
    let mut theirs = owner.split(':');
    let (Some(my_host), Some(my_pid)) = (mine.next(), mine.next()) else {
        return false;
    };
    let (Some(host), Some(pid)) = (theirs.next(), theirs.next()) else {
        return false;
    };
    if host != my_host || owner == me {
        return false;
    }
    if pid == my_pid {
        return true;
    }
    match pid.parse::<u32>() {
        Ok(p) => !std::path::Path::new(&format!("/proc/{p}")).exists(),
        Err(_) => false,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_owner_is_dead_only_on_this_host_and_without_its_process() {
        let me = owner_name();
        let host = me.split(':').next().unwrap();
        assert!(!dead_on_this_host(&me, &me));
        // pid 1 always runs; a pid above the kernel's limit never does
        assert!(!dead_on_this_host(&format!("{host}:1:abc"), &me));
        assert!(dead_on_this_host(&format!("{host}:4999999:abc"), &me));
        assert!(dead_on_this_host(
            &format!("{host}:{}:other", std::process::id()),
            &me
        ));
        assert!(!dead_on_this_host("elsewhere:4999999:abc", &me));
        assert!(!dead_on_this_host("garbage", &me));
    }
}
