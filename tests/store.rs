//! One store test suite, run on both indexes: SQLite (the embedded default) and PostgreSQL
//! (a real server started for the test, `tests/pg/start`). Jobs and their records round-trip;
//! the list pages; the queue gives the oldest job first, each job to one owner, again after
//! its lease ran out and not to a process whose lease was lost; stop and release; delete
//! with its files; the cache follows the generation of the stored fits; the retention
//! query. On PostgreSQL, two stores (two processes' connections) claiming at once never take
//! the same job.

mod pg;

use std::collections::HashSet;
use std::path::Path;
use std::sync::Arc;
use std::time::Duration;

use indexmap::IndexMap;
use warpfit::serve::store::{
    new_id, Deleted, FitSummary, ListFilter, NewFit, NewJob, Page, ScanRecord, Status, Store,
};

fn job(id: &str, material: &str, views: usize) -> NewJob {
    let mut factors = IndexMap::new();
    factors.insert("material".to_string(), serde_json::json!(material));
    factors.insert("binder_entry_pct".to_string(), serde_json::json!(15));
    NewJob {
        id: id.to_string(),
        part: "tensile-bar".into(),
        cad_name: "bar.stl".into(),
        cad_file: format!("store/cads/{id}.stl"),
        effects: vec!["curling".into(), "shrinkage".into()],
        factors,
        scans: (0..views)
            .map(|v| ScanRecord {
                file: format!("store/scans/{id}.{v}.ply"),
                name: format!("view{v}.ply"),
                points: 1000 + v,
                bytes: 20_000 + v as u64,
            })
            .collect(),
        // the face each view lay on: given for the two-view job
        rest: if views == 2 {
            vec!["-z".into(), "+z".into()]
        } else {
            vec![]
        },
    }
}

fn fit(id: &str) -> NewFit {
    NewFit {
        fit_file: format!("store/fits/{id}.json"),
        plots: vec!["deviation".into(), "profile".into()],
        summary: FitSummary {
            rms: Some(0.0125),
            rms_before: Some(0.25),
            n_points: Some(1000),
            n_inliers: Some(990),
            effects: vec![serde_json::json!({"effect": "curling", "params": {"h1": 0.42}})],
        },
    }
}

/// Inserts jobs in order (the queue orders by the second of submission, then by insertion).
fn insert(store: &Store, jobs: &[NewJob]) {
    for j in jobs {
        store.index().insert_job(j).unwrap();
    }
}

fn suite(store: &Store, data: &Path) {
    let ids: Vec<String> = (0..5).map(|_| new_id()).collect();
    insert(
        store,
        &[
            job(&ids[0], "PolyPor", 2),
            job(&ids[1], "PolyDens", 1),
            job(&ids[2], "PolyPor", 0),
        ],
    );
    // records round-trip, views and factors in order
    let j = store.get(&ids[0]).unwrap().expect("job 0");
    assert_eq!(j.status, Status::Queued);
    assert_eq!(j.effects, vec!["curling", "shrinkage"]);
    assert_eq!(
        j.factors.keys().collect::<Vec<_>>(),
        vec!["material", "binder_entry_pct"]
    );
    assert_eq!(j.factors["binder_entry_pct"], serde_json::json!(15));
    assert_eq!(j.scans.len(), 2);
    assert_eq!(
        (
            j.scans[1].name.as_str(),
            j.scans[1].points,
            j.scans[1].bytes
        ),
        ("view1.ply", 1001, 20_001)
    );
    assert_eq!((j.attempts, j.owner.as_deref()), (0, None));
    assert_eq!(j.rest, vec!["-z", "+z"]);
    assert!(store.get(&ids[1]).unwrap().unwrap().rest.is_empty());
    assert!(store.get(&new_id()).unwrap().is_none());
    assert!(store.get("../etc").unwrap().is_none());

    // the list: pages, total, filters
    let all = store.list(&ListFilter::default(), Page::default()).unwrap();
    assert_eq!((all.jobs.len(), all.total), (3, 3));
    let p = store
        .list(
            &ListFilter::default(),
            Page {
                limit: 2,
                offset: 0,
            },
        )
        .unwrap();
    assert_eq!((p.jobs.len(), p.total), (2, 3));
    let q = store
        .list(
            &ListFilter::default(),
            Page {
                limit: 2,
                offset: 2,
            },
        )
        .unwrap();
    assert_eq!((q.jobs.len(), q.total), (1, 3));
    let paged: HashSet<String> = p.jobs.iter().chain(&q.jobs).map(|j| j.id.clone()).collect();
    assert_eq!(paged, ids[..3].iter().cloned().collect::<HashSet<_>>());
    let por = store
        .list(
            &ListFilter {
                material: Some("PolyPor".into()),
                ..Default::default()
            },
            Page::default(),
        )
        .unwrap();
    assert_eq!(por.total, 2);
    assert!(por.jobs.iter().all(|j| j.factors["material"] == "PolyPor"));

    // the queue: oldest first, one owner each
    let idx = store.index();
    let lease = 60_000;
    let a = idx.claim("host:1:a", lease).unwrap().expect("a claim");
    assert_eq!((a.id.as_str(), a.attempts), (ids[0].as_str(), 1));
    let b = idx.claim("host:2:b", lease).unwrap().expect("b claim");
    assert_eq!(b.id, ids[1]);
    let running = store.get(&ids[0]).unwrap().unwrap();
    assert_eq!(running.status, Status::Running);
    assert_eq!(running.owner.as_deref(), Some("host:1:a"));
    assert_eq!(idx.counts().unwrap().running, 2);
    assert_eq!(idx.counts().unwrap().queued, 1);

    // only the owner records the end; the generation moves with each recorded fit
    let g0 = idx.generation().unwrap();
    assert!(!idx.finish_done(&ids[0], "host:2:b", &fit(&ids[0])).unwrap());
    assert!(idx.finish_done(&ids[0], "host:1:a", &fit(&ids[0])).unwrap());
    assert!(!idx.finish_done(&ids[0], "host:1:a", &fit(&ids[0])).unwrap());
    assert_eq!(idx.generation().unwrap(), g0 + 1);
    let done = store.get(&ids[0]).unwrap().unwrap();
    assert_eq!(done.status, Status::Done);
    assert_eq!(
        done.fit_file.as_deref(),
        Some(format!("store/fits/{}.json", ids[0]).as_str())
    );
    assert_eq!(done.plots, vec!["deviation", "profile"]);
    assert_eq!(done.summary, Some(fit(&ids[0]).summary));
    assert_eq!(done.owner, None);

    // a lease that runs out: the job goes to the next claim, the first owner lost it
    assert_eq!(idx.renew("host:2:b", 1).unwrap(), 1);
    std::thread::sleep(Duration::from_millis(1100));
    let c = idx.claim("host:3:c", lease).unwrap().expect("c claim");
    assert_eq!((c.id.as_str(), c.attempts), (ids[1].as_str(), 2));
    assert_eq!(idx.renew("host:2:b", lease).unwrap(), 0);
    assert!(!idx
        .finish_failed(&ids[1], Some("host:2:b"), "late")
        .unwrap());
    // a stop gives the job back without counting the attempt
    assert!(idx.release(&ids[1], "host:3:c").unwrap());
    assert!(!idx.release(&ids[1], "host:3:c").unwrap());
    let back = store.get(&ids[1]).unwrap().unwrap();
    assert_eq!(
        (back.status, back.attempts, back.owner),
        (Status::Queued, 1, None)
    );

    // a dead owner's lease ends at once
    let d = idx.claim("host:4:d", lease).unwrap().expect("d claim");
    assert_eq!(d.id, ids[1]);
    let freed = idx.expire_owners(&|o| o == "host:4:d").unwrap();
    assert_eq!(freed, vec![ids[1].clone()]);
    let e = idx.claim("host:5:e", lease).unwrap().expect("e claim");
    assert_eq!((e.id.as_str(), e.attempts), (ids[1].as_str(), 3));
    assert!(idx
        .finish_failed(&ids[1], Some("host:5:e"), "the scan is in inches")
        .unwrap());
    let failed = store.get(&ids[1]).unwrap().unwrap();
    assert_eq!(failed.status, Status::Failed);
    assert_eq!(failed.error.as_deref(), Some("the scan is in inches"));
    let f = idx.claim("host:6:f", lease).unwrap().expect("f claim");
    assert_eq!(f.id, ids[2]);
    assert!(idx.claim("host:6:f", lease).unwrap().is_none());

    // the cache is valid for one generation
    let g = idx.generation().unwrap();
    idx.cache_put("model|x", g, b"model at g").unwrap();
    assert_eq!(
        idx.cache_get("model|x", g).unwrap().as_deref(),
        Some(&b"model at g"[..])
    );
    assert_eq!(idx.cache_get("model|y", g).unwrap(), None);

    // delete: not while running; rows and files otherwise, and the generation moves
    assert!(matches!(store.delete(&ids[2]).unwrap(), Deleted::Running));
    for (folder, name) in [
        ("fits", format!("{}.json", ids[0])),
        ("plots", format!("{}.deviation.png", ids[0])),
        ("compensated", format!("{}.0123456789abcdef.stl", ids[0])),
        ("cads", format!("{}.stl", ids[0])),
        ("scans", format!("{}.0.ply", ids[0])),
        ("cads", format!("{}.stl", ids[1])),
    ] {
        std::fs::write(data.join("store").join(folder).join(name), b"x").unwrap();
    }
    match store.delete(&ids[0]).unwrap() {
        Deleted::Gone(j) => assert_eq!(j.id, ids[0]),
        other => panic!("delete of a done job: {other:?}"),
    }
    assert_eq!(idx.generation().unwrap(), g + 1);
    assert_eq!(idx.cache_get("model|x", g + 1).unwrap(), None);
    assert!(store.get(&ids[0]).unwrap().is_none());
    for folder in ["fits", "plots", "compensated", "cads", "scans"] {
        let left: Vec<String> = std::fs::read_dir(data.join("store").join(folder))
            .unwrap()
            .flatten()
            .map(|e| e.file_name().to_string_lossy().into_owned())
            .filter(|n| n.starts_with(&ids[0]))
            .collect();
        assert!(left.is_empty(), "{folder}: {left:?}");
    }
    assert!(data
        .join("store/cads")
        .join(format!("{}.stl", ids[1]))
        .exists());
    assert!(matches!(store.delete(&ids[0]).unwrap(), Deleted::NotFound));

    // retention: the failed job finished now, so not before a second ago; before the future, yes
    let now = warpfit::serve::store::now_unix();
    assert!(idx.finished_before(now - 1).unwrap().is_empty());
    assert_eq!(
        store.remove_finished_before(now + 10).unwrap(),
        vec![ids[1].clone()]
    );
    assert!(store.get(&ids[1]).unwrap().is_none());
    let (jobs, fits) = idx.ids().unwrap();
    assert_eq!(jobs, [ids[2].clone()].into_iter().collect());
    assert!(fits.is_empty());
}

#[test]
fn the_sqlite_store_passes_the_suite_and_serves_one_process() {
    let data = tempfile::tempdir().unwrap();
    let (store, rec) = Store::open(data.path(), None, "host:1:me").unwrap();
    assert!(rec.freed.is_empty() && rec.queued == 0);
    assert_eq!(store.index().kind(), "sqlite");
    suite(&store, data.path());
    // a second process on the same folder is refused with a message
    let Err(e) = Store::open(data.path(), None, "host:2:other") else {
        panic!("two processes opened one SQLite store");
    };
    assert!(e.to_string().contains("another warpfit serve"), "{e}");
    drop(store);
    // reopened by another process: a job running under a dead owner is freed, an orphan goes
    let (store, _) = Store::open(data.path(), None, "host:7:me").unwrap();
    let orphan = data.path().join(format!("store/fits/{}.json", new_id()));
    std::fs::write(&orphan, "{}").unwrap();
    drop(store);
    let (_store, rec) = Store::open(data.path(), None, "host:8:me").unwrap();
    assert!(!orphan.exists());
    assert!(rec.removed_orphans >= 1);
}

#[test]
fn the_postgres_store_passes_the_suite_and_two_processes_never_take_one_job() {
    let pg = pg::Pg::start();
    let data = tempfile::tempdir().unwrap();
    let (store, _) = Store::open(data.path(), Some(&pg.url), "host:1:me").unwrap();
    assert_eq!(store.index().kind(), "postgres");
    suite(&store, data.path());

    // two processes' stores on one database: 40 jobs, 4 claimers each, every job once
    let (other, _) = Store::open(data.path(), Some(&pg.url), "host:2:other").unwrap();
    let ids: Vec<String> = (0..40).map(|_| new_id()).collect();
    for id in &ids {
        store.index().insert_job(&job(id, "PolyPor", 1)).unwrap();
    }
    let stores = [Arc::new(store), Arc::new(other)];
    let handles: Vec<_> = (0..8)
        .map(|t| {
            let s = stores[t % 2].clone();
            std::thread::spawn(move || {
                let owner = format!("host:{t}:claimer");
                let mut got = Vec::new();
                while let Some(c) = s.index().claim(&owner, 60_000).unwrap() {
                    got.push(c.id);
                }
                got
            })
        })
        .collect();
    let mut taken: Vec<String> = handles
        .into_iter()
        .flat_map(|h| h.join().unwrap())
        .collect();
    let expected: HashSet<String> = ids.iter().cloned().collect();
    // (the suite's last job is still running under a 60 s lease: not taken)
    taken.sort();
    let n = taken.len();
    taken.dedup();
    assert_eq!(n, taken.len(), "a job was taken twice");
    assert_eq!(taken.iter().cloned().collect::<HashSet<_>>(), expected);

    // a wrong URL is a one-line error naming it without the password
    let Err(e) = Store::open(
        data.path(),
        Some("postgres://u:pw@127.0.0.1:1/none"),
        "host:1:me",
    ) else {
        panic!("connected to nothing");
    };
    let text = e.to_string();
    assert!(
        text.contains("postgres://u:***@127.0.0.1:1/none") && !text.contains("pw"),
        "{text}"
    );
}
