//! Scale-out on PostgreSQL: `collic serve --workers 0` (API only) plus two
//! `collic worker` processes sharing a fresh database, the real FitRunner.
//! Eight queued calibrations all finish exactly once; one worker is killed
//! with SIGKILL mid-job and the other takes its job over after the lease
//! expires; a SIGTERM gives a running job back to the queue.
//!
//! Needs the PostgreSQL of `COLLIC_TEST_POSTGRES_URL` (default
//! 127.0.0.1:5432); `COLLIC_SKIP_POSTGRES=1` skips, otherwise a missing server
//! fails the test.

mod support;

use std::collections::HashSet;
use std::process::Command;
use std::time::{Duration, Instant};

use collic_store::{JobFilter, JobStatus, ParameterSetFilter, Store};
use support::{http_text, root, Proc};

const LEASE_SECS: &str = "3";

/// `collic ARGS` on `db` with [`LEASE_SECS`] leases.
fn spawn(args: &[&str], db: &str) -> (Proc, String) {
    support::spawn(args, db, LEASE_SECS)
}

fn job_config(subject: &str, seed: u64, trace: &str, generations: u64) -> String {
    serde_json::json!({
        "subject": subject, "controller": "pd", "scenario": "dil-braking", "objective": "mse",
        "seed": seed,
        "optimiser": {"swarm_size": 8, "generations": generations, "refine": false},
        "trace": {"format": "csv", "content": trace}
    })
    .to_string()
}

fn pid_of_owner(owner: &str) -> Option<u32> {
    owner.split(':').nth(1).and_then(|p| p.parse().ok())
}

#[test]
fn two_workers_and_an_api_on_postgres_run_each_job_exactly_once() {
    support::on_scratch_postgres(scenario);
}

fn scenario(rt: &tokio::runtime::Runtime, url: &str) {
    let dir = tempfile::tempdir().expect("tempdir");
    let trace = dir.path().join("t.csv");
    let st = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args(["synth", "--scenario", "dil-braking", "--controller", "pd"])
        .args([
            "--set",
            "k_p=0.36",
            "--set",
            "k_d=0.103",
            "--set",
            "tau=0.158",
            "-o",
        ])
        .arg(&trace)
        .status()
        .expect("synth");
    assert!(st.success());
    let trace = std::fs::read_to_string(&trace).expect("trace");

    let (_api, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "0"], url);
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .expect("addr")
        .to_string();
    let (code, body) = http_text(&addr, "GET", "/healthz", "");
    assert_eq!(code, 200, "{body}");
    let mut ids = Vec::new();
    for i in 0..8 {
        let (code, body) = http_text(
            &addr,
            "POST",
            "/calibrations",
            &job_config(&format!("w{i:02}"), 10 + i, &trace, 10),
        );
        assert_eq!(code, 202, "{body}");
        let v: serde_json::Value = serde_json::from_str(&body).expect("json");
        ids.push(v["id"].as_str().expect("id").to_string());
    }

    let store = rt.block_on(Store::connect(url)).expect("connect");
    let (mut a, _) = spawn(&["worker", "--workers", "1"], url);
    let (b, _) = spawn(&["worker", "--workers", "1"], url);
    let pid_a = a.0.id();

    // Wait until worker A is well into a job (progress stored), then SIGKILL it.
    let t0 = Instant::now();
    let victim = loop {
        let page = rt
            .block_on(store.list_jobs(&JobFilter {
                status: Some(JobStatus::Running),
                limit: 100,
                ..Default::default()
            }))
            .expect("list");
        let hit = page.items.into_iter().find(|j| {
            j.lease_owner.as_deref().and_then(pid_of_owner) == Some(pid_a)
                && j.progress
                    .as_ref()
                    .and_then(|p| p["iteration"].as_i64())
                    .is_some_and(|i| i >= 1)
        });
        if let Some(job) = hit {
            break job;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(120),
            "worker A never ran a job"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    a.0.kill().expect("kill -9");
    a.0.wait().expect("reap");

    // Everything finishes on worker B.
    let t0 = Instant::now();
    loop {
        let counts = rt.block_on(store.job_counts()).expect("counts");
        let open: i64 = counts
            .iter()
            .filter(|(s, _)| matches!(s, JobStatus::Queued | JobStatus::Running))
            .map(|c| c.1)
            .sum();
        if open == 0 {
            break;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(300),
            "jobs did not finish: {counts:?}"
        );
        std::thread::sleep(Duration::from_millis(200));
    }
    let victim_after = rt.block_on(store.job(&victim.id)).expect("job");
    assert_eq!(
        victim_after.status,
        JobStatus::Succeeded,
        "{victim_after:?}"
    );
    assert_eq!(
        victim_after.attempts, 2,
        "the killed attempt counts, the second worker re-ran it: {victim_after:?}"
    );
    let finished = victim_after.finished_at.expect("finished_at");
    assert!(
        finished >= victim.lease_expires_at.expect("lease") - 50,
        "taken over only after the lease expired"
    );
    let history = rt.block_on(store.history(&victim.id)).expect("history");
    let attempts: HashSet<i64> = history.iter().map(|h| h.attempt).collect();
    assert!(
        attempts.contains(&1) && attempts.contains(&2),
        "{attempts:?}"
    );

    let mut job_ids = HashSet::new();
    for id in &ids {
        let job = rt.block_on(store.job(id)).expect("job");
        assert_eq!(job.status, JobStatus::Succeeded, "{job:?}");
        assert!(job.parameter_set_id.is_some(), "{job:?}");
        job_ids.insert(id.clone());
    }
    let sets = rt
        .block_on(store.list_parameter_sets(&ParameterSetFilter {
            limit: 100,
            ..Default::default()
        }))
        .expect("sets");
    assert_eq!(sets.total, 8, "exactly one parameter set per job");
    let set_jobs: HashSet<String> = sets.items.iter().filter_map(|s| s.job_id.clone()).collect();
    assert_eq!(
        set_jobs, job_ids,
        "no duplicate and no missing parameter sets"
    );
    for s in &sets.items {
        let kp = s.parameters["k_p"].as_f64().expect("k_p");
        assert!(kp.is_finite() && kp > 0.0, "{s:?}");
    }
    let (_, body) = http_text(&addr, "GET", &format!("/calibrations/{}", victim.id), "");
    let v: serde_json::Value = serde_json::from_str(&body).expect("json");
    assert_eq!(v["status"], "succeeded", "{v}");

    // SIGTERM: worker B gives a running job back to the queue and exits.
    let (code, body) = http_text(
        &addr,
        "POST",
        "/calibrations",
        &job_config("term", 99, &trace, 400),
    );
    assert_eq!(code, 202, "{body}");
    let term_id = serde_json::from_str::<serde_json::Value>(&body).expect("json")["id"]
        .as_str()
        .expect("id")
        .to_string();
    let t0 = Instant::now();
    loop {
        let job = rt.block_on(store.job(&term_id)).expect("job");
        if job.status == JobStatus::Running && job.progress.is_some() {
            break;
        }
        assert!(t0.elapsed() < Duration::from_secs(60), "{job:?}");
        std::thread::sleep(Duration::from_millis(20));
    }
    let mut b = b;
    let st = Command::new("kill")
        .args(["-TERM", &b.0.id().to_string()])
        .status()
        .expect("kill -TERM");
    assert!(st.success());
    let t0 = Instant::now();
    let exit = loop {
        if let Some(status) = b.0.try_wait().expect("wait") {
            break status;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(30),
            "worker did not stop on SIGTERM"
        );
        std::thread::sleep(Duration::from_millis(50));
    };
    assert!(exit.success(), "{exit:?}");
    let job = rt.block_on(store.job(&term_id)).expect("job");
    assert_eq!(job.status, JobStatus::Queued, "{job:?}");
    assert_eq!(job.attempts, 0, "the interrupted attempt is not counted");
    assert!(job.lease_owner.is_none());
    rt.block_on(store.close());
}
