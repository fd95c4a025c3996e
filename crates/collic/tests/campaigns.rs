//! Issue 16 acceptance: a campaign of 20 traces x 2 controllers submitted
//! with `collic campaign submit` (one .zip with its manifest) to
//! `collic serve --workers 0` on PostgreSQL, run by two `collic worker`
//! processes with the real FitRunner (tiny fits: a 0.4 s window, a
//! six-particle swarm of three generations, no fine refinement). All 40 jobs end, one parameter set each for the 38 good
//! ones; the campaign's status is consistent at every poll; the corrupt
//! file fails only its own two jobs with a reason naming it; the cluster
//! runs (one per controller) are attached at the end.
//!
//! Needs the PostgreSQL of `COLLIC_TEST_POSTGRES_URL` (default
//! 127.0.0.1:5432); `COLLIC_SKIP_POSTGRES=1` skips.

mod support;

use std::io::{Cursor, Write};
use std::path::PathBuf;
use std::process::Command;
use std::time::{Duration, Instant};

use collic_store::{ParameterSetFilter, Store};
use serde_json::{json, Value};
use support::{addr_of, http, root, wait_final, Proc};

fn get(addr: &str, path: &str) -> (u16, Value) {
    http(addr, "GET", path, "")
}

/// `collic ARGS` on `db` with 3 s leases.
fn spawn(args: &[&str], db: &str) -> (Proc, String) {
    support::spawn(args, db, "3")
}

/// A synthetic PD trace of the braking scenario.
fn synth(dir: &std::path::Path, k_p: f64) -> String {
    let out = dir.join(format!("synth_{k_p}.csv"));
    let st = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args(["synth", "--scenario", "dil-braking", "--controller", "pd"])
        .args([
            "--set",
            &format!("k_p={k_p}"),
            "--set",
            "k_d=0.1",
            "--set",
            "tau=0.12",
        ])
        .arg("-o")
        .arg(&out)
        .status()
        .expect("synth");
    assert!(st.success());
    std::fs::read_to_string(&out).expect("trace")
}

/// `csv` with every non-time column scaled by `f` (another "trial").
fn scaled(csv: &str, f: f64) -> String {
    let mut out = String::new();
    for (i, line) in csv.lines().enumerate() {
        if i == 0 {
            out.push_str(line);
        } else {
            let cells: Vec<String> = line
                .split(',')
                .enumerate()
                .map(|(j, c)| match (j, c.parse::<f64>()) {
                    (0, _) | (_, Err(_)) => c.to_string(),
                    (_, Ok(x)) => format!("{}", x * f),
                })
                .collect();
            out.push_str(&cells.join(","));
        }
        out.push('\n');
    }
    out
}

#[test]
fn campaign_of_20_traces_x_2_controllers_on_postgres_with_two_workers() {
    support::on_scratch_postgres(scenario);
}

fn scenario(rt: &tokio::runtime::Runtime, url: &str) {
    let t_start = Instant::now();
    let dir = tempfile::tempdir().expect("tempdir");
    let bases: Vec<String> = [0.3, 0.45, 0.6, 0.75]
        .iter()
        .map(|k| synth(dir.path(), *k))
        .collect();
    let mut files: Vec<(String, String, Vec<u8>)> = (0..19)
        .map(|i| {
            let csv = scaled(&bases[i % 4], 1.0 + 0.01 * (i / 4) as f64);
            (
                format!("s{i:02}/braking.csv"),
                format!("s{i:02}"),
                csv.into_bytes(),
            )
        })
        .collect();
    files.push((
        "s19/braking.csv".into(),
        "s19".into(),
        b"time_s,head_x_rel_t1_m\n0.000,0\n0.001,\x00\xff garbage\n".to_vec(),
    ));
    let manifest = json!({
        "name": "acceptance pool",
        "controllers": ["mma", "cma"],
        "config": {
            "scenario": "dil-braking", "objective": "mse", "seed": 5,
            "window": {"start_s": 1.0, "end_s": 1.4},
            "optimiser": {"swarm_size": 6, "generations": 3, "refine": false},
        },
        "files": files.iter().map(|(f, s, _)| json!({"file": f, "subject": s})).collect::<Vec<_>>(),
        "cluster": {"k": "auto", "k_min": 2, "k_max": 3, "seed": 2},
    });
    let mut zip = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default();
    for (name, _, bytes) in &files {
        zip.start_file(name.as_str(), opts).expect("entry");
        zip.write_all(bytes).expect("write");
    }
    zip.start_file("manifest.json", opts).expect("entry");
    zip.write_all(manifest.to_string().as_bytes())
        .expect("write");
    let archive = dir.path().join("pool.zip");
    std::fs::write(&archive, zip.finish().expect("zip").into_inner()).expect("write zip");

    let (_api, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "0"], url);
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .expect("addr")
        .to_string();
    let out = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args([
            "campaign",
            "submit",
            "--server",
            &format!("http://{addr}"),
            "--archive",
        ])
        .arg(&archive)
        .output()
        .expect("campaign submit");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let created: Value = serde_json::from_slice(&out.stdout).expect("submit JSON");
    assert_eq!(created["jobs"], 40, "{created}");
    assert_eq!(created["queued"], 38, "{created}");
    let at_submit = created["failed_at_submit"].as_array().expect("list");
    assert_eq!(at_submit.len(), 2, "{created}");
    let id = created["id"].as_str().expect("id").to_string();
    let path = format!("/campaigns/{id}");
    let (code, v) = get(&addr, &path);
    assert_eq!(code, 200, "{v}");
    assert_eq!(v["status"], "queued", "no worker yet: {v}");
    assert_eq!(v["counts"]["queued"], 38, "{v}");
    assert_eq!(v["counts"]["failed"], 2, "{v}");

    let (_a, _) = spawn(&["worker", "--workers", "1"], url);
    let (_b, _) = spawn(&["worker", "--workers", "1"], url);

    // Poll: the status is consistent at every read.
    let t0 = Instant::now();
    let mut last_finished = 0;
    let mut saw_running = false;
    let done = loop {
        let (code, v) = get(&addr, &path);
        assert_eq!(code, 200, "{v}");
        let c = &v["counts"];
        let n = |s: &str| c[s].as_u64().expect("count");
        let sum = n("queued") + n("running") + n("succeeded") + n("failed") + n("cancelled");
        assert_eq!(sum, 40, "{v}");
        assert!(n("running") <= 2, "two workers, one job each: {v}");
        assert!(n("failed") >= 2, "{v}");
        let finished = v["finished"].as_u64().expect("finished");
        assert_eq!(
            finished,
            n("succeeded") + n("failed") + n("cancelled"),
            "{v}"
        );
        assert!(finished >= last_finished, "finished went back: {v}");
        last_finished = finished;
        let progress = v["progress"].as_f64().expect("progress");
        assert!((0.0..=1.0).contains(&progress), "{v}");
        assert!(progress + 1e-9 >= finished as f64 / 40.0, "{v}");
        saw_running |= n("running") > 0;
        let state = v["cluster"]["state"]
            .as_str()
            .expect("cluster state")
            .to_string();
        if v["status"] == "done" {
            if state == "done" {
                break v;
            }
        } else {
            assert!(state == "pending", "clusters before the end: {v}");
        }
        assert!(
            t0.elapsed() < Duration::from_secs(900),
            "campaign did not end: {v}"
        );
        std::thread::sleep(Duration::from_millis(100));
    };
    assert!(saw_running);
    assert_eq!(done["counts"]["succeeded"], 38, "{done}");
    assert_eq!(done["counts"]["failed"], 2, "{done}");
    let failures = done["failures"].as_array().expect("failures");
    assert_eq!(failures.len(), 2, "{done}");
    for f in failures {
        assert_eq!(f["file"], "s19/braking.csv", "{f}");
        let reason = f["reason"].as_str().expect("reason");
        assert!(reason.contains("s19/braking.csv"), "{f}");
    }
    let store = rt.block_on(Store::connect(url)).expect("connect");
    let sets = rt
        .block_on(store.list_parameter_sets(&ParameterSetFilter {
            limit: 100,
            ..Default::default()
        }))
        .expect("sets");
    assert_eq!(sets.total, 38, "one parameter set per good job");
    for j in done["jobs"].as_array().expect("jobs") {
        if j["file"] != "s19/braking.csv" {
            assert_eq!(j["status"], "succeeded", "{j}");
            assert!(j["parameter_set_id"].is_string(), "{j}");
        }
    }
    for c in ["mma", "cma"] {
        let run = &done["cluster"]["runs"][c];
        let run_id = run["cluster_run_id"]
            .as_str()
            .unwrap_or_else(|| panic!("cluster run of {c}: {done}"));
        assert_eq!(run["n_sets"], 19, "{run}");
        let (code, r) = get(&addr, &format!("/clusters/{run_id}"));
        assert_eq!(code, 200, "{r}");
        assert_eq!(r["config"]["campaign_id"].as_str(), Some(id.as_str()));
    }
    let out = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args([
            "campaign",
            "status",
            "--server",
            &format!("http://{addr}"),
            &id,
            "--wait",
        ])
        .output()
        .expect("campaign status");
    assert!(out.status.success());
    let status: Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    assert_eq!(status["cluster"]["state"], "done");
    rt.block_on(store.close());
    println!(
        "campaign of 40 jobs on PostgreSQL with two workers: {:.1} s",
        t_start.elapsed().as_secs_f64()
    );
}

/// Sends a JSON request; returns the status and the JSON body.
fn send_json(addr: &str, method: &str, path: &str, body: &Value) -> (u16, Value) {
    http(addr, method, path, &body.to_string())
}

fn wait_job(addr: &str, id: &str) -> Value {
    wait_final(addr, id, Duration::from_secs(300))
}

/// The problem's field errors (`errors[].field`).
fn fields(v: &Value) -> Vec<String> {
    v["errors"]
        .as_array()
        .into_iter()
        .flatten()
        .filter_map(|e| e["field"].as_str().map(str::to_string))
        .collect()
}

fn serve_sqlite(dir: &std::path::Path) -> (Proc, String) {
    let db = dir.join("c.db").to_string_lossy().to_string();
    let (p, line) = spawn(&["serve", "--bind", "127.0.0.1:0", "--workers", "1"], &db);
    (p, addr_of(&line))
}

/// Issue 16 item 3 through `collic serve` and the real FitRunner (SQLite):
/// a calibration warm-started from a stored parameter set and one from a
/// cluster run's centroid and spread get those points as their warm start
/// (the swarm's first generation holds the set's point; the warm policy
/// skips the delay slices the cold fit ran); unknown ids and clusters are
/// 422s naming the field.
#[test]
fn warm_starts_from_a_parameter_set_and_a_cluster_run_through_the_runner() {
    let dir = tempfile::tempdir().expect("tempdir");
    let trace = synth(dir.path(), 0.4);
    let (_server, addr) = serve_sqlite(dir.path());
    let job = |subject: &str, warm: Option<Value>| {
        let mut v = json!({
            "subject": subject, "controller": "pd", "scenario": "dil-braking", "seed": 3,
            "window": {"start_s": 1.0, "end_s": 1.4}, "bounds": {"tau": [0.1, 0.13]},
            "optimiser": {"swarm_size": 6, "generations": 3, "refine": false},
            "trace": {"format": "csv", "content": trace},
        });
        if let Some(w) = warm {
            v["warm_start"] = w;
        }
        v
    };
    let (code, r) = send_json(&addr, "POST", "/calibrations", &job("cold", None));
    assert_eq!(code, 202, "{r}");
    let cold = wait_job(&addr, r["id"].as_str().expect("id"));
    assert_eq!(cold["status"], "succeeded", "{cold}");
    let set_id = cold["parameter_set_id"].as_str().expect("set").to_string();
    let point = cold["result"]["parameters"].clone();
    let stages = |v: &Value| -> Vec<String> {
        v["result"]["provenance"]["stages"]
            .as_array()
            .expect("stages")
            .iter()
            .map(|s| s["stage"].as_str().unwrap_or("").to_string())
            .collect()
    };
    assert!(stages(&cold).contains(&"delay_slices".to_string()));

    // From the stored parameter set.
    let (code, r) = send_json(
        &addr,
        "POST",
        "/calibrations",
        &job("from-set", Some(json!({"parameter_set": set_id}))),
    );
    assert_eq!(code, 202, "{r}");
    let warm = wait_job(&addr, r["id"].as_str().expect("id"));
    assert_eq!(warm["status"], "succeeded", "{warm}");
    assert_eq!(warm["config"]["warm_start"]["points"][0], point, "{warm}");
    let settings = &warm["result"]["provenance"]["settings"];
    assert_eq!(settings["warm_start"]["points"][0], point);
    assert!(
        !stages(&warm).contains(&"delay_slices".to_string()),
        "the warm policy skips the delay slices: {:?}",
        stages(&warm)
    );
    assert!(
        settings["starts"].as_u64().expect("starts") <= 2,
        "{settings}"
    );
    // The swarm's first generation holds the warm point.
    let names = ["k_p", "k_d", "tau"];
    let want: Vec<f64> = names
        .iter()
        .map(|n| point[*n].as_f64().expect("value"))
        .collect();
    let gen0 = &warm["result"]["provenance"]["curves"]["swarm"]["generations"][0]["positions"];
    let found = gen0.as_array().expect("positions").iter().any(|p| {
        let p: Vec<f64> = p
            .as_array()
            .expect("position")
            .iter()
            .filter_map(Value::as_f64)
            .collect();
        p.len() == 3
            && p.iter()
                .zip(&want)
                .all(|(a, b)| (a - b).abs() <= 1e-9 * b.abs().max(1.0))
    });
    assert!(found, "warm point {want:?} not in generation 0: {gen0}");

    // From a cluster run's centroid and spread.
    let (code, run) = send_json(
        &addr,
        "POST",
        "/clusters",
        &json!({"controller": "pd", "k": 1}),
    );
    assert_eq!(code, 201, "{run}");
    let run_id = run["id"].as_str().expect("run id").to_string();
    let centroid = run["result"]["clusters"][0]["centroid"].clone();
    assert!(centroid.is_object(), "{run}");
    let (code, r) = send_json(
        &addr,
        "POST",
        "/calibrations",
        &job(
            "from-cluster",
            Some(json!({"cluster_run": run_id, "cluster": 0})),
        ),
    );
    assert_eq!(code, 202, "{r}");
    let from_cluster = wait_job(&addr, r["id"].as_str().expect("id"));
    assert_eq!(from_cluster["status"], "succeeded", "{from_cluster}");
    let w = &from_cluster["config"]["warm_start"];
    assert_eq!(w["points"][0], centroid, "{w}");
    assert_eq!(w["samples"], 5, "{w}");
    assert!(
        w["spread"]
            .as_object()
            .is_some_and(|s| s.contains_key("k_p")),
        "{w}"
    );

    // Bad references: 422 naming the field; nothing queued.
    for (warm, field) in [
        (
            json!({"parameter_set": "no-such-set"}),
            "warm_start/parameter_set",
        ),
        (
            json!({"cluster_run": "no-such-run"}),
            "warm_start/cluster_run",
        ),
        (
            json!({"cluster_run": run_id, "cluster": 7}),
            "warm_start/cluster",
        ),
        (
            json!({"points": [{"k_p": 0.4}], "seeds": 3}),
            "warm_start/seeds",
        ),
        (json!({"points": [{"k_p": "high"}]}), "warm_start"),
        (json!({}), "warm_start"),
        (
            json!({"points": [{"k_p": 0.4}], "full_search": "yes"}),
            "warm_start/full_search",
        ),
    ] {
        let (code, v) = send_json(
            &addr,
            "POST",
            "/calibrations",
            &job("bad", Some(warm.clone())),
        );
        assert_eq!(code, 422, "{warm}: {v}");
        assert!(
            fields(&v).iter().any(|f| f.starts_with(field)),
            "{warm}: expected {field} in {v}"
        );
    }
    let (_, list) = get(&addr, "/calibrations?subject=bad");
    assert_eq!(list["total"].as_u64().unwrap_or(0), 0, "{list}");
}

/// Marker positions (mm) of a head moving by `dx` along x relative to a
/// sled standing still: `HEAD` and `SLED`, one frame per sample.
fn c3d_of(dx: &[f64], rate: f32) -> Vec<u8> {
    let frames: Vec<Vec<([f32; 3], bool)>> = dx
        .iter()
        .map(|d| {
            vec![
                ([1100.0 + *d as f32, 20.0, 950.0], true),
                ([1000.0, 20.0, 300.0], true),
            ]
        })
        .collect();
    collic_fit::c3d::write_c3d(&["HEAD", "SLED"], &frames, rate).expect("c3d")
}

/// The `name` column and the sample rate of a CSV trace.
fn column(csv: &str, name: &str) -> (Vec<f64>, f64) {
    let mut lines = csv.lines().filter(|l| !l.starts_with('#'));
    let header: Vec<&str> = lines.next().expect("header").split(',').collect();
    let j = header
        .iter()
        .position(|h| *h == name)
        .unwrap_or_else(|| panic!("no column {name} in {header:?}"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|c| c.parse().expect("number")).collect())
        .collect();
    let dt = rows[1][0] - rows[0][0];
    (rows.iter().map(|r| r[j]).collect(), 1.0 / dt)
}

/// Issue 16 item 4 on SQLite: a campaign with a CSV trace, the same trace
/// as a real C3D file (written by collic-fit's C3D writer, read by the
/// runner's C3D reader) and, when `$COLLIC_SHARED` has one, an NBDL run
/// file (with a byte-order mark and quoted column names): every job succeeds; the NBDL run's job fits the `nbdl-frontal`
/// scenario built from the file, not the template's `dil-braking` (nor its
/// window); `GET /campaigns` lists the campaign with its counts by status.
#[test]
fn campaign_with_csv_c3d_and_nbdl_files_on_sqlite() {
    let dir = tempfile::tempdir().expect("tempdir");
    let csv = synth(dir.path(), 0.45);
    let (dx, rate) = column(&csv, "head_dx_platform_mm");
    assert!(
        dx[0].abs() < 1e-9,
        "the synthetic trace starts at 0: {}",
        dx[0]
    );
    let c3d = c3d_of(&dx, rate as f32);
    let csv_path = dir.path().join("s01.csv");
    let c3d_path = dir.path().join("s01.c3d");
    std::fs::write(&csv_path, &csv).expect("write csv");
    std::fs::write(&c3d_path, &c3d).expect("write c3d");
    let mut paths = vec![csv_path, c3d_path];
    let mut files = vec![
        json!({"file": "s01.csv", "subject": "s01"}),
        json!({"file": "s01.c3d", "subject": "s01",
               "trace": {"head_marker": "HEAD", "platform_marker": "SLED", "axis": "x"}}),
    ];
    let shared = std::env::var("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root().join("../shared"));
    let nbdl = std::fs::read_dir(shared.join("data/nbdl-8g-frontal"))
        .ok()
        .and_then(|d| {
            let mut runs: Vec<PathBuf> = d
                .filter_map(|e| e.ok().map(|e| e.path()))
                .filter(|p| p.extension().is_some_and(|x| x == "csv"))
                .collect();
            runs.sort();
            runs.into_iter().next()
        });
    match &nbdl {
        Some(p) => {
            // As a spreadsheet exports it: a byte-order mark and quoted
            // column names. The runner's run-file parser reads it (the
            // service's own column scan would not see the NBDL columns).
            let text = std::fs::read_to_string(p).expect("read the NBDL run");
            let (header, rows) = text.split_once('\n').expect("header line");
            let quoted: Vec<String> = header.split(',').map(|c| format!("\"{c}\"")).collect();
            let to = dir.path().join("nbdl_run.csv");
            std::fs::write(&to, format!("\u{feff}{}\n{rows}", quoted.join(",")))
                .expect("write the NBDL run");
            paths.push(to);
            files.push(json!({"file": "nbdl_run.csv", "subject": "n01"}));
        }
        None => println!("SKIP (NBDL part): no run under $COLLIC_SHARED/data/nbdl-8g-frontal"),
    }
    let manifest = json!({
        "name": "formats",
        "controllers": ["pd"],
        "config": {
            "scenario": "dil-braking", "objective": "mse", "seed": 5,
            "window": {"start_s": 1.0, "end_s": 1.4},
            "optimiser": {"swarm_size": 6, "generations": 3, "refine": false},
        },
        "files": files,
    });
    let manifest_path = dir.path().join("manifest.json");
    std::fs::write(&manifest_path, manifest.to_string()).expect("manifest");
    let (_server, addr) = serve_sqlite(dir.path());
    let out = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args(["campaign", "submit", "--server", &format!("http://{addr}")])
        .arg("--manifest")
        .arg(&manifest_path)
        .args(&paths)
        .output()
        .expect("campaign submit");
    assert!(
        out.status.success(),
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    let created: Value = serde_json::from_slice(&out.stdout).expect("submit JSON");
    let n = paths.len() as u64;
    assert_eq!(created["jobs"], n, "{created}");
    assert_eq!(created["queued"], n, "{created}");
    let formats: Vec<&str> = created["files"]
        .as_array()
        .expect("files")
        .iter()
        .filter_map(|f| f["format"].as_str())
        .collect();
    assert_eq!(&formats[..2], ["csv", "c3d"], "{created}");
    if nbdl.is_some() {
        assert_eq!(formats[2], "nbdl", "{created}");
    }
    let id = created["id"].as_str().expect("id").to_string();

    // The list has counts by status, consistent with the campaign's.
    let (code, list) = get(&addr, "/campaigns");
    assert_eq!(code, 200, "{list}");
    let item = &list["items"][0];
    assert_eq!(item["id"], json!(id), "{list}");
    assert_eq!(item["jobs"], n, "{item}");
    let sum: u64 = ["queued", "running", "succeeded", "failed", "cancelled"]
        .iter()
        .map(|s| item["counts"][*s].as_u64().expect("count"))
        .sum();
    assert_eq!(sum, n, "{item}");

    let out = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args([
            "campaign",
            "status",
            "--server",
            &format!("http://{addr}"),
            &id,
        ])
        .args(["--wait", "--timeout-secs", "600"])
        .output()
        .expect("campaign status");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let done: Value = serde_json::from_slice(&out.stdout).expect("status JSON");
    assert_eq!(done["counts"]["succeeded"], n, "{done}");
    let jobs = done["jobs"].as_array().expect("jobs");
    let job_of = |file: &str| -> Value {
        let j = jobs.iter().find(|j| j["file"] == file).expect("job");
        get(
            &addr,
            &format!("/calibrations/{}", j["id"].as_str().expect("id")),
        )
        .1
    };
    let (a, b) = (job_of("s01.csv"), job_of("s01.c3d"));
    // The C3D file went through the C3D reader: its own trace format, and
    // (the same motion to f32 precision) a fit like the CSV's.
    assert_eq!(b["config"]["trace"]["format"], "c3d", "{b}");
    let (ca, cb) = (
        a["result"]["cost"].as_f64().expect("cost"),
        b["result"]["cost"].as_f64().expect("cost"),
    );
    println!(
        "CSV job cost {ca:.6e} {}, C3D job cost {cb:.6e} {}",
        a["result"]["parameters"], b["result"]["parameters"]
    );
    // A noise-free trace: both fit to (nearly) nothing; the C3D's f32
    // marker coordinates (about 1e-4 mm) leave a residual of that order.
    assert!(ca < 1e-6 && cb < 1e-6, "{ca} vs {cb}");
    for p in ["k_p", "k_d", "tau"] {
        let (x, y) = (
            a["result"]["parameters"][p].as_f64().expect("value"),
            b["result"]["parameters"][p].as_f64().expect("value"),
        );
        assert!((x - y).abs() <= 0.01 * x.abs(), "{p}: CSV {x}, C3D {y}");
    }
    assert_eq!(a["config"]["scenario"], "dil-braking");
    if nbdl.is_some() {
        let c = job_of("nbdl_run.csv");
        assert_eq!(c["status"], "succeeded", "{c}");
        assert_eq!(c["config"]["scenario"], "nbdl-frontal", "{c}");
        assert!(
            c["config"]["window"].is_null(),
            "the template's window dropped: {c}"
        );
        let stages = &c["result"]["provenance"]["stages"];
        assert!(stages.is_array(), "{c}");
        // fitted on the file's own scenario (its model: the NBDL variant)
        assert_eq!(c["result"]["model_id"], "hyoid-1.2-nbdl", "{c}");
    }
    let (_, list) = get(&addr, "/campaigns");
    assert_eq!(list["items"][0]["counts"]["succeeded"], n, "{list}");
    assert_eq!(list["items"][0]["finished"], n, "{list}");
}
