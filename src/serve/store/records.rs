//! What the index holds, as both backends hand it over: jobs, their views and factors, the
//! fits, and the requests that change them.

use indexmap::IndexMap;
use serde::Serialize;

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

    pub fn parse(s: &str) -> Option<Status> {
        Some(match s {
            "queued" => Status::Queued,
            "running" => Status::Running,
            "done" => Status::Done,
            "failed" => Status::Failed,
            _ => return None,
        })
    }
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
    /// The face of the CAD each scan lay on (`rest`, one per scan), if given.
    pub rest: Vec<String>,
    pub created: i64,
    pub started: Option<i64>,
    pub finished: Option<i64>,
    pub error: Option<String>,
    /// How many times a process took the job (1 for a fit run once; more after its process
    /// died or was stopped before the fit ended).
    pub attempts: u32,
    /// The process that holds the job while it runs (`HOST:PID:NONCE`).
    pub owner: Option<String>,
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
    /// The face of the CAD each scan lay on (`rest`, one per scan; empty: not given).
    pub rest: Vec<String>,
}

/// A finished fit (its files already in place).
#[derive(Clone, Debug)]
pub struct NewFit {
    pub fit_file: String,
    pub plots: Vec<String>,
    pub summary: FitSummary,
}

/// Filters of [`super::Store::list`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ListFilter {
    pub part: Option<String>,
    pub material: Option<String>,
    pub since: Option<i64>,
    pub status: Option<Status>,
}

impl ListFilter {
    /// A stable text of the filter (a cache key).
    pub fn key(&self) -> String {
        format!(
            "part={:?}&material={:?}&since={:?}&status={:?}",
            self.part,
            self.material,
            self.since,
            self.status.map(Status::as_str)
        )
    }
}

/// A page of the list: at most `limit` jobs after skipping `offset`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Page {
    pub limit: usize,
    pub offset: usize,
}

/// The default page size of the list.
pub const DEFAULT_PAGE: usize = 100;
/// The largest page the list gives.
pub const MAX_PAGE: usize = 1000;

impl Default for Page {
    fn default() -> Self {
        Page {
            limit: DEFAULT_PAGE,
            offset: 0,
        }
    }
}

/// One page of the list and the number of jobs that match the filter.
#[derive(Clone, Debug)]
pub struct Listed {
    pub jobs: Vec<JobRecord>,
    /// All matching jobs (0 when the page lies beyond the end).
    pub total: usize,
}

/// A job taken by a process.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Claim {
    pub id: String,
    /// 1 the first time; more when an earlier process did not finish it.
    pub attempts: u32,
}

/// Jobs waiting and running.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counts {
    pub queued: usize,
    pub running: usize,
}

/// What a delete did.
#[derive(Clone, Debug)]
pub enum Deleted {
    /// The rows are gone; the files are the caller's to remove.
    Gone(Box<JobRecord>),
    /// The job is running: it cannot be deleted now.
    Running,
    NotFound,
}

/// The `rest` column of a job: the faces comma-separated, NULL when none were given.
pub fn rest_column(rest: &[String]) -> Option<String> {
    (!rest.is_empty()).then(|| rest.join(","))
}

/// A job row as the single list query returns it: the job's columns, its scans and factors
/// as JSON arrays, its fit columns.
pub struct RawJob {
    pub id: String,
    pub status: String,
    pub part: String,
    pub cad_name: String,
    pub cad_file: String,
    pub effects: String,
    pub created: i64,
    pub started: Option<i64>,
    pub finished: Option<i64>,
    pub error: Option<String>,
    pub attempts: i64,
    pub owner: Option<String>,
    /// `[[file, name, points, bytes], …]` in view order.
    pub scans: String,
    /// `[[name, value-as-JSON-text], …]` in position order.
    pub factors: String,
    pub fit_file: Option<String>,
    pub plots: Option<String>,
    pub summary: Option<String>,
    /// The `rest` faces, comma-separated (NULL: not given).
    pub rest: Option<String>,
}

impl RawJob {
    /// The record, or what is wrong with the row.
    pub fn assemble(self) -> Result<JobRecord, String> {
        let status = Status::parse(&self.status)
            .ok_or_else(|| format!("unknown status '{}'", self.status))?;
        let scan_rows: Vec<(String, String, i64, i64)> =
            serde_json::from_str(&self.scans).map_err(|e| format!("scans: {e}"))?;
        let scans = scan_rows
            .into_iter()
            .map(|(file, name, points, bytes)| ScanRecord {
                file,
                name,
                points: points.max(0) as usize,
                bytes: bytes.max(0) as u64,
            })
            .collect();
        let factor_rows: Vec<(String, String)> =
            serde_json::from_str(&self.factors).map_err(|e| format!("factors: {e}"))?;
        let mut factors = IndexMap::new();
        for (k, v) in factor_rows {
            let value: serde_json::Value =
                serde_json::from_str(&v).map_err(|e| format!("factor {k}: {e}"))?;
            factors.insert(k, value);
        }
        let plots = match &self.plots {
            Some(p) => serde_json::from_str(p).map_err(|e| format!("plots: {e}"))?,
            None => Vec::new(),
        };
        let summary = match &self.summary {
            Some(s) => Some(serde_json::from_str(s).map_err(|e| format!("summary: {e}"))?),
            None => None,
        };
        Ok(JobRecord {
            id: self.id,
            status,
            part: self.part,
            cad_name: self.cad_name,
            cad_file: self.cad_file,
            effects: self
                .effects
                .split(',')
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect(),
            factors,
            scans,
            rest: self
                .rest
                .unwrap_or_default()
                .split(',')
                .filter(|s| !s.is_empty())
                .map(str::to_string)
                .collect(),
            created: self.created,
            started: self.started,
            finished: self.finished,
            error: self.error,
            attempts: self.attempts.clamp(0, u32::MAX as i64) as u32,
            owner: self.owner,
            fit_file: self.fit_file,
            plots,
            summary,
        })
    }
}
