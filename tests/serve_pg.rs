//! Two `warpfit serve` processes on one PostgreSQL database (a real server started for the
//! test, `tests/pg/start`) and one data folder: 12 fits posted across both are each done
//! exactly once; `kill -9` of the process running a fit gets that fit run again by the
//! other once its lease ran out; the served fit equals `warpfit fit`'s byte for byte.

mod pg;
mod service;

use std::time::{Duration, Instant};

use service::*;

fn cli_fit(dir: &std::path::Path, scan: &str, out: &str) -> Vec<u8> {
    let o = cli(
        dir,
        &[
            "fit",
            "--cad",
            "bar.stl",
            "--scan",
            scan,
            "--effects",
            "curling",
            "--factors",
            FACTORS,
            "-o",
            out,
            "-q",
            "--no-plots",
        ],
    );
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    read(dir, out)
}

#[test]
fn two_processes_on_one_database_do_each_fit_once_and_take_over_a_dead_ones() {
    let pg = pg::Pg::start();
    let w = work();
    let dir = w.path();
    let data = tempfile::tempdir().unwrap();
    let logs = tempfile::tempdir().unwrap();
    let args = ["--store", pg.url.as_str(), "--workers", "1", "--lease", "3"];
    let start =
        |name: &str| Server::start_with(data.path(), &args, &[], Some(&logs.path().join(name)));
    let mut servers = [start("a.err"), start("b.err")];
    let health = servers[1].json("/healthz");
    assert_eq!(health["store"], "postgres", "{health}");

    // 12 fits posted across both
    let ids: Vec<String> = (0..12)
        .map(|i| accepted(&servers[i % 2].post_fit(&bar_fields(dir), None)))
        .collect();
    for id in &ids {
        let v = servers[0].wait(id, Duration::from_secs(300));
        assert_eq!(v["status"], "done", "{v}");
        assert_eq!(v["attempts"], 1, "{v}");
        assert_eq!(
            servers[1].json(&format!("/api/fits/{id}"))["status"],
            "done"
        );
    }
    let (la, lb) = (servers[0].log_text(), servers[1].log_text());
    for id in &ids {
        let n = la.matches(&format!("fit {id} done")).count()
            + lb.matches(&format!("fit {id} done")).count();
        assert_eq!(n, 1, "fit {id} was done {n} times:\n{la}\n---\n{lb}");
    }
    for (name, log) in [("a", &la), ("b", &lb)] {
        assert!(
            log.contains(" done in "),
            "process {name} did no fit:\n{log}"
        );
    }
    let listed = servers[1].get("/api/fits?limit=5");
    assert_eq!(listed.header("x-total-count"), Some("12"));

    // the served fit file is warpfit fit's, from either process
    let cli_bytes = cli_fit(dir, "scan.xyz", "cli.json");
    for s in &servers {
        let served = s.get(&format!("/api/fits/{}/fit.json", ids[0]));
        assert!(served.body == cli_bytes, "{}", served.text());
    }

    // kill -9 the process running a long fit: the other takes it over after the lease
    let ply = std::fs::read(repo().join("scans/bar-curl.ply")).unwrap();
    std::fs::write(dir.join("bar-curl.ply"), &ply).unwrap();
    let long = accepted(&servers[0].post_fit(
        &[
            Field::File("cad", "bar.stl".into(), read(dir, "bar.stl")),
            Field::File("scan", "bar-curl.ply".into(), ply),
            Field::Text("effects", "curling".into()),
            Field::Text("factors", FACTORS.into()),
        ],
        None,
    ));
    let t0 = Instant::now();
    let worker = loop {
        let v = servers[0].json(&format!("/api/fits/{long}"));
        if v["status"] == "running" {
            break v["worker"].as_str().expect("worker").to_string();
        }
        assert_eq!(v["status"], "queued", "{v}");
        assert!(t0.elapsed() < Duration::from_secs(60), "never started");
        std::thread::sleep(Duration::from_millis(20));
    };
    let runner = servers
        .iter()
        .position(|s| worker.contains(&format!(":{}:", s.child.id())))
        .unwrap_or_else(|| panic!("no process is {worker}"));
    std::thread::sleep(Duration::from_millis(300));
    servers[runner].kill();
    let other = &servers[1 - runner];
    let v = other.wait(&long, Duration::from_secs(300));
    assert_eq!(v["status"], "done", "{v}");
    assert_eq!(v["attempts"], 2, "{v}");
    let cli_long = cli_fit(dir, "bar-curl.ply", "cli-long.json");
    let served = other.get(&format!("/api/fits/{long}/fit.json"));
    assert!(
        served.body == cli_long,
        "the fit run again after the kill differs from warpfit fit's"
    );
    other.assert_up();
}
