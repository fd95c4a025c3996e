//! Issue 16 item 2: a job whose worker is killed with SIGKILL at about 60 %
//! of its swarm resumes from its last checkpoint (stored under the lease)
//! and ends with exactly the result of an uninterrupted job of the same
//! config and seed, running only the generations after the checkpoint.
//!
//! SQLite: one `collic serve --workers 1`, killed and started again on the
//! same file. PostgreSQL (`COLLIC_TEST_POSTGRES_URL`, default 127.0.0.1:5432;
//! `COLLIC_SKIP_POSTGRES=1` skips): `collic serve --workers 0` plus two
//! `collic worker`s; the one running the job is killed, the other resumes it.

mod support;

use std::process::Command;
use std::time::{Duration, Instant};

use collic_store::{JobStatus, Store};
use serde_json::{json, Value};
use support::{addr_of, http, root, wait_final, Proc};

const SWARM: u64 = 6;
const GENERATIONS: u64 = 20;

/// `collic ARGS` on `db` with 2 s leases.
fn spawn(args: &[&str], db: &str) -> (Proc, String) {
    support::spawn(args, db, "2")
}

fn trace() -> String {
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("t.csv");
    let st = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args(["synth", "--scenario", "dil-braking", "--controller", "pd"])
        .args([
            "--set", "k_p=0.4", "--set", "k_d=0.08", "--set", "tau=0.12", "-o",
        ])
        .arg(&out)
        .status()
        .expect("synth");
    assert!(st.success());
    std::fs::read_to_string(&out).expect("trace")
}

fn job(subject: &str, trace: &str) -> String {
    json!({
        "subject": subject, "controller": "pd", "scenario": "dil-braking", "objective": "mse",
        "seed": 21, "window": {"start_s": 1.0, "end_s": 1.4}, "bounds": {"tau": [0.1, 0.11]},
        "optimiser": {"swarm_size": SWARM, "generations": GENERATIONS, "refine": false},
        "trace": {"format": "csv", "content": trace}
    })
    .to_string()
}

/// Waits until the job is at >= 60 % of the swarm evaluations the
/// reference job (same config) needed, still in the swarm.
fn wait_60(
    rt: &tokio::runtime::Runtime,
    store: &Store,
    id: &str,
    reference: &Value,
) -> collic_store::Job {
    let pso = reference["result"]["provenance"]["evaluations"]["pso"]
        .as_u64()
        .expect("reference swarm evaluations");
    let t0 = Instant::now();
    loop {
        let j = rt.block_on(store.job(id)).expect("job");
        let evals = j
            .progress
            .as_ref()
            .filter(|p| p["phase"] == "pso")
            .and_then(|p| p["evaluations"].as_u64());
        if j.status == JobStatus::Running && evals.is_some_and(|e| e * 10 >= pso * 6) {
            return j;
        }
        assert!(
            j.status != JobStatus::Succeeded,
            "the job ended before the kill: {j:?}"
        );
        assert!(t0.elapsed() < Duration::from_secs(120), "{j:?}");
        std::thread::sleep(Duration::from_millis(5));
    }
}

fn compare(reference: &Value, resumed: &Value, checkpoint_evals: i64) {
    assert_eq!(reference["status"], "succeeded", "{reference}");
    assert_eq!(resumed["status"], "succeeded", "{resumed}");
    let (a, b) = (&reference["result"], &resumed["result"]);
    assert_eq!(a["parameters"], b["parameters"], "same parameters");
    assert_eq!(a["cost"], b["cost"], "same cost");
    let total_a = a["provenance"]["evaluations"]["total"]
        .as_i64()
        .expect("total");
    let total_b = b["provenance"]["evaluations"]["total"]
        .as_i64()
        .expect("total");
    assert_eq!(total_a, total_b, "same evaluation count");
    let from = &b["provenance"]["resumed_from"];
    assert_eq!(from["stage"], "swarm", "{from}");
    assert_eq!(
        from["evaluations"].as_i64(),
        Some(checkpoint_evals),
        "{from}"
    );
    let this = b["provenance"]["simulations_this_attempt"]
        .as_i64()
        .expect("this attempt");
    assert_eq!(this, total_b - checkpoint_evals);
    // The killed attempt ran at most one generation past its checkpoint, so
    // both attempts together ran at most one generation more.
    println!(
        "uninterrupted {total_a} simulations; resumed: checkpoint at {checkpoint_evals}, \
         {this} simulations after the restart (<= {} in all with the lost generation)",
        checkpoint_evals + SWARM as i64 + this
    );
    assert!(checkpoint_evals + SWARM as i64 + this <= total_a + SWARM as i64);
    let pso = a["provenance"]["evaluations"]["pso"].as_i64().expect("pso");
    assert!(
        2 * checkpoint_evals >= pso,
        "checkpoint at {checkpoint_evals} of {pso}"
    );
}

#[test]
fn killed_worker_resumes_from_checkpoint_on_sqlite() {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("c.db").to_string_lossy().to_string();
    let t = trace();
    let (mut server, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "1"], &db);
    let addr = addr_of(&line);
    let (code, r) = http(&addr, "POST", "/calibrations", &job("ref", &t));
    assert_eq!(code, 202, "{r}");
    let reference = wait_final(
        &addr,
        r["id"].as_str().expect("id"),
        Duration::from_secs(180),
    );
    let (code, r) = http(&addr, "POST", "/calibrations", &job("victim", &t));
    assert_eq!(code, 202, "{r}");
    let id = r["id"].as_str().expect("id").to_string();
    let store = rt.block_on(Store::connect(&db)).expect("store");
    wait_60(&rt, &store, &id, &reference);
    server.0.kill().expect("kill -9");
    server.0.wait().expect("reap");
    let ck = rt
        .block_on(store.checkpoint(&id))
        .expect("checkpoint")
        .expect("a checkpoint was stored");
    assert_eq!(ck.stage, "swarm");
    assert_eq!(ck.attempt, 1);
    rt.block_on(store.close());
    // Restart on the same database: the expired lease is re-queued, resumed.
    let (_server, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "1"], &db);
    let addr = addr_of(&line);
    let resumed = wait_final(&addr, &id, Duration::from_secs(180));
    assert_eq!(resumed["attempts"], 2, "{resumed}");
    compare(&reference, &resumed, ck.evaluations);
}

#[test]
fn killed_worker_resumes_from_checkpoint_on_postgres_with_two_workers() {
    support::on_scratch_postgres(|rt, url| {
        let t = trace();
        let (_api, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "0"], url);
        let addr = addr_of(&line);
        let store = rt.block_on(Store::connect(url)).expect("store");
        let (mut a, _) = spawn(&["worker", "--workers", "1"], url);
        let (code, r) = http(&addr, "POST", "/calibrations", &job("ref", &t));
        assert_eq!(code, 202, "{r}");
        let reference = wait_final(
            &addr,
            r["id"].as_str().expect("id"),
            Duration::from_secs(180),
        );
        let (code, r) = http(&addr, "POST", "/calibrations", &job("victim", &t));
        assert_eq!(code, 202, "{r}");
        let id = r["id"].as_str().expect("id").to_string();
        let running = wait_60(rt, &store, &id, &reference);
        let pid_a = a.0.id();
        assert!(
            running
                .lease_owner
                .as_deref()
                .is_some_and(|o| o.split(':').nth(1) == Some(&pid_a.to_string())),
            "{running:?}"
        );
        let (_b, _) = spawn(&["worker", "--workers", "1"], url);
        a.0.kill().expect("kill -9");
        a.0.wait().expect("reap");
        let ck = rt
            .block_on(store.checkpoint(&id))
            .expect("checkpoint")
            .expect("a checkpoint was stored");
        assert_eq!(ck.stage, "swarm");
        let resumed = wait_final(&addr, &id, Duration::from_secs(180));
        assert_eq!(resumed["attempts"], 2, "{resumed}");
        compare(&reference, &resumed, ck.evaluations);
        rt.block_on(store.close());
    });
}

/// Waits until the job's stored checkpoint is inside one of `stages`,
/// past half of the simulations the reference job needed after its swarm.
fn wait_local(
    rt: &tokio::runtime::Runtime,
    store: &Store,
    id: &str,
    reference: &Value,
    stages: &[&str],
) -> collic_store::Checkpoint {
    let ev = &reference["result"]["provenance"]["evaluations"];
    let pso = ev["pso"].as_i64().expect("pso");
    let total = ev["total"].as_i64().expect("total");
    let t0 = Instant::now();
    loop {
        if let Some(c) = rt.block_on(store.checkpoint(id)).expect("checkpoint") {
            if std::env::var("DEBUG_CK").is_ok() {
                println!("{} {}", c.stage, c.evaluations);
            }
            if stages.contains(&c.stage.as_str()) && 2 * (c.evaluations - pso) >= total - pso {
                return c;
            }
        }
        let j = rt.block_on(store.job(id)).expect("job");
        assert!(
            j.status != JobStatus::Succeeded,
            "the job ended before the kill: {j:?}"
        );
        assert!(t0.elapsed() < Duration::from_secs(120), "{j:?}");
        std::thread::sleep(Duration::from_millis(2));
    }
}

/// Where a kill-inside-the-local-stages test runs.
enum Deployment<'a> {
    /// One `collic serve --workers 1` on this SQLite file, killed and
    /// started again.
    Sqlite(&'a str),
    /// `collic serve --workers 0` and two `collic worker`s on this
    /// PostgreSQL database; the worker holding the job's lease is killed,
    /// the other resumes the job.
    Postgres(&'a str),
}

/// SIGKILL inside a local stage (`wait_for`: the checkpoint stages it may
/// be killed in): the resumed attempt continues from that stage's
/// checkpoint and ends with the uninterrupted job's result; the restarted
/// attempt runs exactly the simulations the uninterrupted job ran after
/// that checkpoint; the swarm and the continued stage say they were
/// resumed.
fn kill_inside_local_stage(
    deployment: Deployment<'_>,
    body: &dyn Fn(&str) -> String,
    wait_for: &[&str],
) {
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let db = match deployment {
        Deployment::Sqlite(d) | Deployment::Postgres(d) => d,
    };
    let (api, line) = match deployment {
        Deployment::Sqlite(_) => spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "1"], db),
        Deployment::Postgres(_) => spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "0"], db),
    };
    let mut addr = addr_of(&line);
    let mut api = Some(api);
    let mut workers = vec![];
    if let Deployment::Postgres(_) = deployment {
        workers.push(spawn(&["worker", "--workers", "1"], db).0);
    }
    let (code, r) = http(&addr, "POST", "/calibrations", &body("ref"));
    assert_eq!(code, 202, "{r}");
    let reference = wait_final(
        &addr,
        r["id"].as_str().expect("id"),
        Duration::from_secs(180),
    );
    assert_eq!(reference["status"], "succeeded", "{reference}");
    let (code, r) = http(&addr, "POST", "/calibrations", &body("victim"));
    assert_eq!(code, 202, "{r}");
    let id = r["id"].as_str().expect("id").to_string();
    let store = rt.block_on(Store::connect(db)).expect("store");
    let seen = wait_local(&rt, &store, &id, &reference, wait_for);
    match deployment {
        Deployment::Sqlite(_) => {
            let mut s = api.take().expect("server");
            s.0.kill().expect("kill -9");
            s.0.wait().expect("reap");
        }
        Deployment::Postgres(_) => {
            let running = rt.block_on(store.job(&id)).expect("job");
            let pid = workers[0].0.id();
            assert!(
                running
                    .lease_owner
                    .as_deref()
                    .is_some_and(|o| o.split(':').nth(1) == Some(&pid.to_string())),
                "{running:?}"
            );
            workers.push(spawn(&["worker", "--workers", "1"], db).0);
            workers[0].0.kill().expect("kill -9");
            workers[0].0.wait().expect("reap");
        }
    }
    let ck = rt
        .block_on(store.checkpoint(&id))
        .expect("checkpoint")
        .expect("a checkpoint was stored");
    assert!(ck.evaluations >= seen.evaluations);
    assert!(
        wait_for.contains(&ck.stage.as_str()) || ck.stage == "fine" || ck.stage == "uncertainty",
        "{}",
        ck.stage
    );
    rt.block_on(store.close());
    let _restarted = match deployment {
        Deployment::Sqlite(_) => {
            let (s, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "1"], db);
            addr = addr_of(&line);
            Some(s)
        }
        Deployment::Postgres(_) => None,
    };
    let resumed = wait_final(&addr, &id, Duration::from_secs(180));
    assert_eq!(resumed["status"], "succeeded", "{resumed}");
    assert_eq!(resumed["attempts"], 2, "{resumed}");
    let (a, b) = (&reference["result"], &resumed["result"]);
    assert_eq!(a["parameters"], b["parameters"], "same parameters");
    assert_eq!(a["cost"], b["cost"], "same cost");
    let total = a["provenance"]["evaluations"]["total"]
        .as_i64()
        .expect("total");
    assert_eq!(
        b["provenance"]["evaluations"]["total"].as_i64(),
        Some(total)
    );
    let from = &b["provenance"]["resumed_from"];
    assert_eq!(from["stage"], json!(ck.stage), "{from}");
    assert_eq!(from["evaluations"].as_i64(), Some(ck.evaluations), "{from}");
    let this = b["provenance"]["simulations_this_attempt"]
        .as_i64()
        .expect("this attempt");
    assert_eq!(this, total - ck.evaluations, "only what came after");
    println!(
        "uninterrupted {total} simulations; killed in {} with its checkpoint at {}: \
         {this} simulations after the restart",
        ck.stage, ck.evaluations
    );
    let reasons = resumed["stop_reasons"].as_array().expect("stop reasons");
    assert_eq!(reasons[0]["stage"], "swarm", "{resumed}");
    assert_eq!(reasons[0]["reason"], "resumed_from", "{resumed}");
    let stages = b["provenance"]["stages"].as_array().expect("stages");
    assert!(
        stages
            .iter()
            .skip(1)
            .any(|s| s["resumed_from"].as_i64() == Some(ck.evaluations)),
        "{stages:?}"
    );
    drop(api);
}

/// The Levenberg–Marquardt multi-start or restart stage, SQLite.
#[test]
fn killed_inside_the_local_stage_resumes_from_its_checkpoint_on_sqlite() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("c.db").to_string_lossy().to_string();
    let t = trace();
    kill_inside_local_stage(
        Deployment::Sqlite(&db),
        &|s| job(s, &t),
        &["multi_start", "restart"],
    );
}

/// The Levenberg–Marquardt multi-start or restart stage, PostgreSQL with
/// two workers.
#[test]
fn killed_inside_the_local_stage_resumes_on_postgres_with_two_workers() {
    let t = trace();
    support::on_scratch_postgres(|_, url| {
        kill_inside_local_stage(
            Deployment::Postgres(url),
            &|s| job(s, &t),
            &["multi_start", "restart"],
        )
    });
}

/// A reflex job killed inside its journalled fine stage (exact-law simplex
/// and Gauss-Newton polish), SQLite.
#[test]
fn reflex_job_killed_inside_its_simplex_resumes_on_sqlite() {
    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("c.db").to_string_lossy().to_string();
    let t = trace();
    let body = |subject: &str| {
        json!({
            "subject": subject, "controller": "reflex", "scenario": "dil-braking",
            "objective": "mse", "seed": 21, "window": {"start_s": 1.0, "end_s": 1.4},
            // A 2.5 ms fine step (half the 5 ms search step, instead of the
            // default 0.5 ms): the same stages and journal, a quarter of the
            // fine stages' RK4 steps. The test checks the resume, not the fit.
            "optimiser": {"swarm_size": SWARM, "generations": 4, "stall": 0, "refine_iterations": 20, "dt": 0.0025},
            "trace": {"format": "csv", "content": t}
        })
        .to_string()
    };
    kill_inside_local_stage(Deployment::Sqlite(&db), &body, &["multi_start", "fine"]);
}
