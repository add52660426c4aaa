//! The service's store: an index ([`Index`]: SQLite `DATA/warpfit.sqlite` by default, or
//! PostgreSQL with `--store postgres://…`) of jobs, scans, process factors and fits, and the
//! files themselves under `DATA/store/` (with PostgreSQL, one file system shared by every
//! process):
//!
//! | folder | file | written |
//! |---|---|---|
//! | `store/cads` | `ID.stl` (the uploaded CAD, or the reference part as `warpfit part` writes it) | before the job row |
//! | `store/scans` | `ID.N.EXT` (view N as uploaded, byte for byte) | before the job row |
//! | `store/fits` | `ID.json` (the fit file, as `warpfit fit` writes it), `ID.deviations.ply` (its deviation cloud), `ID.view.bin` (the scene of its 3D view) | before the fit row |
//! | `store/plots` | `ID.{deviation,profile,histogram}.png` | before the fit row |
//! | `store/compensated` | `ID.KEY.stl` (compensations by parameter set, a cache within a size budget) | on request |
//!
//! Every file is written to a temporary name in `store/tmp` or beside it and renamed into
//! place; a row is committed only after its files are in place, so a crash leaves at worst an
//! orphan file, which [`Store::open`] removes (with PostgreSQL only orphans older than an
//! hour: another process may be about to commit the row). Ids are 32 random lower-case hex
//! digits ([`new_id`]); [`valid_id`] is checked before an id becomes part of a path. Times
//! are Unix seconds (UTC).

pub mod index;
pub mod postgres;
pub mod records;
pub mod sqlite;
pub mod time;

use std::collections::HashSet;
use std::path::{Path, PathBuf};
use std::time::Duration;

use rand::RngCore;

pub use index::{dead_on_this_host, owner_name, Index};
pub use records::{
    Claim, Counts, Deleted, FitSummary, JobRecord, ListFilter, Listed, NewFit, NewJob, Page,
    ScanRecord, Status, DEFAULT_PAGE, MAX_PAGE,
};
pub use time::{iso_utc, now_unix, parse_time};

/// Errors of the store; each names the database or file and what failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    #[error("{place}: database: {source}")]
    Db {
        place: String,
        #[source]
        source: Box<dyn std::error::Error + Send + Sync>,
    },
    #[error("{path}: {source}")]
    Io {
        path: PathBuf,
        #[source]
        source: std::io::Error,
    },
    #[error("{place}: row {id}: {message}")]
    Corrupt {
        place: String,
        id: String,
        message: String,
    },
    #[error("{place}: {message}")]
    Open { place: String, message: String },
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

/// What [`Store::open`] found and repaired.
#[derive(Clone, Debug, Default)]
pub struct Recovery {
    /// Jobs whose process on this machine died mid-fit: taken again at once.
    pub freed: Vec<String>,
    /// Jobs waiting.
    pub queued: usize,
    /// Files that no record pointed to, removed.
    pub removed_orphans: usize,
}

/// The sub-folders of `store/`.
pub const FOLDERS: [&str; 6] = ["cads", "scans", "fits", "plots", "compensated", "tmp"];

/// The index and the file folders.
pub struct Store {
    root: PathBuf,
    index: Box<dyn Index>,
    /// How old an orphan file must be before it is removed.
    orphan_age: Duration,
}

impl Store {
    /// Opens (or creates) the store on the data folder `root` with the index at `url`
    /// (`None`: SQLite in `root`; `postgres://…`: PostgreSQL), then repairs what a crash can
    /// leave: the leases of this machine's dead processes (`me` is this one, see
    /// [`owner_name`]) end, files no row points to and temporary files are removed.
    pub fn open(root: &Path, url: Option<&str>, me: &str) -> Result<(Store, Recovery), StoreError> {
        for f in FOLDERS {
            let dir = root.join("store").join(f);
            std::fs::create_dir_all(&dir).map_err(|source| StoreError::Io { path: dir, source })?;
        }
        let (index, orphan_age): (Box<dyn Index>, Duration) = match url {
            None => (
                Box::new(sqlite::SqliteIndex::open(root)?),
                Duration::ZERO,
            ),
            Some(u) if u.starts_with("postgres://") || u.starts_with("postgresql://") => (
                Box::new(postgres::PgIndex::open(u)?),
                Duration::from_secs(3600),
            ),
            Some(u) => {
                return Err(StoreError::Open {
                    place: "--store".into(),
                    message: format!(
                        "'{}' is not a postgres://USER@HOST:PORT/DATABASE URL (leave --store out for SQLite in --data)",
                        postgres::redact(u)
                    ),
                })
            }
        };
        let store = Store {
            root: root.to_path_buf(),
            index,
            orphan_age,
        };
        let freed = store
            .index
            .expire_owners(&|owner| dead_on_this_host(owner, me))?;
        let queued = store.index.counts()?.queued;
        let removed_orphans = store.remove_orphans()?;
        Ok((
            store,
            Recovery {
                freed,
                queued,
                removed_orphans,
            },
        ))
    }

    /// The data folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// The index.
    pub fn index(&self) -> &dyn Index {
        self.index.as_ref()
    }

    /// `store/<folder>` inside the data folder.
    pub fn folder(&self, folder: &str) -> PathBuf {
        self.root.join("store").join(folder)
    }

    /// A path relative to the data folder made absolute.
    pub fn path(&self, relative: &str) -> PathBuf {
        self.root.join(relative)
    }

    /// The job `id`, if known.
    pub fn get(&self, id: &str) -> Result<Option<JobRecord>, StoreError> {
        if !valid_id(id) {
            return Ok(None);
        }
        self.index.get(id)
    }

    /// A page of the jobs matching the filter, newest first.
    pub fn list(&self, filter: &ListFilter, page: Page) -> Result<Listed, StoreError> {
        self.index.list(filter, page)
    }

    /// Every job matching the filter, newest first (page by page).
    pub fn list_all(&self, filter: &ListFilter) -> Result<Vec<JobRecord>, StoreError> {
        let mut all = Vec::new();
        loop {
            let page = Page {
                limit: MAX_PAGE,
                offset: all.len(),
            };
            let got = self.index.list(filter, page)?.jobs;
            let n = got.len();
            all.extend(got);
            if n < MAX_PAGE {
                return Ok(all);
            }
        }
    }

    /// Deletes a job that is not running, its rows first, then its files.
    pub fn delete(&self, id: &str) -> Result<Deleted, StoreError> {
        if !valid_id(id) {
            return Ok(Deleted::NotFound);
        }
        let d = self.index.delete(id)?;
        if let Deleted::Gone(_) = &d {
            self.remove_files_of(id)?;
        }
        Ok(d)
    }

    /// Deletes the done and failed jobs that finished before `before` (Unix seconds).
    pub fn remove_finished_before(&self, before: i64) -> Result<Vec<String>, StoreError> {
        let mut gone = Vec::new();
        for id in self.index.finished_before(before)? {
            if let Deleted::Gone(_) = self.delete(&id)? {
                gone.push(id);
            }
        }
        Ok(gone)
    }

    fn remove_files_of(&self, id: &str) -> Result<(), StoreError> {
        let prefix = format!("{id}.");
        for folder in FOLDERS {
            let dir = self.folder(folder);
            let entries = std::fs::read_dir(&dir).map_err(|source| StoreError::Io {
                path: dir.clone(),
                source,
            })?;
            for entry in entries.flatten() {
                if entry.file_name().to_string_lossy().starts_with(&prefix) {
                    let path = entry.path();
                    match std::fs::remove_file(&path) {
                        Ok(()) => {}
                        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                        Err(source) => return Err(StoreError::Io { path, source }),
                    }
                }
            }
        }
        Ok(())
    }

    /// Removes temporary files and files whose id has no row (jobs for inputs, fits for
    /// outputs), if older than the store's orphan age.
    fn remove_orphans(&self) -> Result<usize, StoreError> {
        let (jobs, fits): (HashSet<String>, HashSet<String>) = self.index.ids()?;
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
                if keep || !self.old_enough(&entry) {
                    continue;
                }
                let path = entry.path();
                let gone = if path.is_dir() {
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

    fn old_enough(&self, entry: &std::fs::DirEntry) -> bool {
        if self.orphan_age.is_zero() {
            return true;
        }
        entry
            .metadata()
            .and_then(|m| m.modified())
            .ok()
            .and_then(|t| t.elapsed().ok())
            .is_some_and(|age| age >= self.orphan_age)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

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
}
