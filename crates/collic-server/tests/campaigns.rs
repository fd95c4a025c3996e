//! `POST /campaigns` / `GET /campaigns/{id}` on the real server with the
//! deterministic TEST DOUBLE runner (support/runner.rs), on both backends:
//! a zip campaign (manifest inside) with a corrupt file runs to the end with
//! its cluster runs attached; multipart files and .tar.gz work; bad input
//! (empty archive, missing files, 10 000 entries, path traversal, nested
//! archives, unknown controller, ...) is a 4xx problem naming the problem
//! and stores nothing.

mod support;

use std::io::{Cursor, Write};
use std::net::SocketAddr;
use std::time::{Duration, Instant};

use collic_server::ServerConfig;
use collic_store::scratch::{self, ScratchDatabase};
use collic_store::Backend;
use serde_json::{json, Value};
use support::http::{multipart, req, Response};
use support::serve::{self, Running};

struct TestServer {
    addr: SocketAddr,
    server: Running,
    _dir: Option<tempfile::TempDir>,
    scratch: Option<ScratchDatabase>,
}

impl Drop for TestServer {
    fn drop(&mut self) {
        let _ = self.server.stop();
        if let Some(db) = &self.scratch {
            if let Err(e) = db.drop_blocking() {
                eprintln!("could not drop test database {}: {e}", db.name);
            }
        }
    }
}

fn start(backend: Backend) -> Option<TestServer> {
    let (url, dir, scratch) = match backend {
        Backend::Sqlite => {
            let dir = tempfile::tempdir().expect("tempdir");
            let url = dir.path().join("collic.db").to_string_lossy().into_owned();
            (url, Some(dir), None)
        }
        Backend::Postgres => {
            if scratch::skip_postgres() {
                println!("SKIP: COLLIC_SKIP_POSTGRES=1");
                return None;
            }
            let db = ScratchDatabase::create_blocking().unwrap_or_else(|e| {
                panic!(
                    "PostgreSQL at {} is required (set COLLIC_SKIP_POSTGRES=1 to skip): {e}",
                    scratch::admin_url()
                )
            });
            (db.url.clone(), None, Some(db))
        }
    };
    let mut config = ServerConfig::with_db(&url);
    config.bind = "127.0.0.1:0".parse().expect("addr");
    config.lease = Duration::from_secs(2);
    config.workers = 2;
    let server = serve::spawn(config);
    Some(TestServer {
        addr: server.addr,
        server,
        _dir: dir,
        scratch,
    })
}

fn csv_trace(scale: f64) -> String {
    let mut s = String::from("time_s,head_x_rel_t1_m,head_rotz_rel_t1_deg\n");
    for i in 0..=250 {
        let t = i as f64 * 0.01;
        s.push_str(&format!(
            "{t:.2},{:.6},{:.4}\n",
            -0.02 * scale * t * t,
            3.0 * t
        ));
    }
    s
}

fn template() -> Value {
    json!({
        "model": "test-model",
        "scenario": "braking-1g",
        "objective": "mse",
        "window": {"start_s": 1.2, "end_s": 2.2},
        "channels": ["head_x_rel_t1_m"],
        "weights": [1.0],
        "optimiser": {"swarm_size": 4, "generations": 3},
        "seed": 7,
    })
}

fn manifest(files: &[(&str, &str)], controllers: &[&str]) -> Value {
    json!({
        "name": "test pool",
        "controllers": controllers,
        "config": template(),
        "controller_config": {
            "pd": {"bounds": {"k_p": [0.0, 1.5], "k_d": [0.0, 0.3], "tau": [0.02, 0.25]}},
        },
        "files": files.iter().map(|(f, s)| json!({"file": f, "subject": s})).collect::<Vec<_>>(),
        "cluster": {"k": "auto", "k_min": 2, "k_max": 3, "seed": 3},
    })
}

fn zip_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut w = zip::ZipWriter::new(Cursor::new(Vec::new()));
    let opts = zip::write::SimpleFileOptions::default()
        .compression_method(zip::CompressionMethod::Deflated);
    for (name, bytes) in entries {
        w.start_file(*name, opts).expect("zip entry");
        w.write_all(bytes).expect("zip write");
    }
    w.finish().expect("zip finish").into_inner()
}

/// A tar.gz; names are written raw into the header (so bad names can be made).
fn tar_gz_of(entries: &[(&str, &[u8])]) -> Vec<u8> {
    let mut b = tar::Builder::new(Vec::new());
    for (name, bytes) in entries {
        let mut h = tar::Header::new_old();
        let raw = name.as_bytes();
        h.as_old_mut().name[..raw.len()].copy_from_slice(raw);
        h.set_size(bytes.len() as u64);
        h.set_mode(0o644);
        h.set_entry_type(tar::EntryType::Regular);
        h.set_cksum();
        b.append(&h, *bytes).expect("tar append");
    }
    let tar = b.into_inner().expect("tar finish");
    let mut gz = flate2::write::GzEncoder::new(Vec::new(), flate2::Compression::fast());
    gz.write_all(&tar).expect("gz");
    gz.finish().expect("gz finish")
}

fn post(addr: SocketAddr, parts: &[(&str, Option<&str>, &str, &[u8])]) -> Response {
    let (boundary, body) = multipart(parts);
    req("POST", "/campaigns")
        .header(
            "content-type",
            &format!("multipart/form-data; boundary={boundary}"),
        )
        .body(body)
        .send(addr)
}

fn post_archive(addr: SocketAddr, name: &str, bytes: &[u8], manifest: Option<&Value>) -> Response {
    let m = manifest.map(|m| m.to_string());
    let mut parts: Vec<(&str, Option<&str>, &str, &[u8])> = vec![];
    if let Some(m) = &m {
        parts.push(("manifest", None, "application/json", m.as_bytes()));
    }
    parts.push(("archive", Some(name), "application/octet-stream", bytes));
    post(addr, &parts)
}

fn wait_done(addr: SocketAddr, url: &str) -> Value {
    let t0 = Instant::now();
    let mut last_finished = 0;
    loop {
        let r = req("GET", url).send(addr);
        assert_eq!(r.status, 200, "{}", r.text());
        let v = r.json();
        let counts = &v["counts"];
        let sum: i64 = ["queued", "running", "succeeded", "failed", "cancelled"]
            .iter()
            .map(|s| counts[*s].as_i64().expect("count"))
            .sum();
        assert_eq!(sum, v["total"].as_i64().expect("total"), "{v}");
        let finished = v["finished"].as_u64().expect("finished");
        assert!(finished >= last_finished, "finished went back: {v}");
        last_finished = finished;
        let state = &v["cluster"]["state"];
        if v["status"] == "done" {
            // The cluster runs are attached just after the last job ends.
            if state == "done" || state == "none" {
                return v;
            }
            assert!(state == "pending" || state == "running", "{v}");
        } else {
            assert_ne!(
                state, "done",
                "clusters attached before every job ended: {v}"
            );
        }
        assert!(
            t0.elapsed() < Duration::from_secs(60),
            "campaign did not end: {v}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn campaign_with_a_corrupt_file_runs_to_the_end(backend: Backend) {
    let Some(server) = start(backend) else { return };
    let addr = server.addr;
    let mut files: Vec<(String, String, Vec<u8>)> = (0..6)
        .map(|i| {
            (
                format!("s{:02}/run1.csv", i),
                format!("s{i:02}"),
                csv_trace(1.0 + 0.1 * i as f64).into_bytes(),
            )
        })
        .collect();
    files.push((
        "s06/run1.csv".into(),
        "s06".into(),
        b"time_s,head_x_rel_t1_m\n0.0,0\nnot,a number\n".to_vec(),
    ));
    let names: Vec<(&str, &str)> = files
        .iter()
        .map(|(f, s, _)| (f.as_str(), s.as_str()))
        .collect();
    let m = manifest(&names, &["pd", "reflex"]);
    let m_text = m.to_string();
    let mut entries: Vec<(&str, &[u8])> = files
        .iter()
        .map(|(f, _, b)| (f.as_str(), b.as_slice()))
        .collect();
    entries.push(("manifest.json", m_text.as_bytes()));
    let zip = zip_of(&entries);
    let r = post_archive(addr, "pool.zip", &zip, None);
    assert_eq!(r.status, 202, "{}", r.text());
    let created = r.json();
    assert_eq!(created["jobs"], 14, "{created}");
    assert_eq!(created["queued"], 12, "{created}");
    let bad = created["failed_at_submit"].as_array().expect("list");
    assert_eq!(bad.len(), 2, "{created}");
    for b in bad {
        assert!(
            b["reason"]
                .as_str()
                .expect("reason")
                .contains("s06/run1.csv"),
            "{b}"
        );
    }
    let url = created["url"].as_str().expect("url").to_string();
    let done = wait_done(addr, &url);
    assert_eq!(done["counts"]["succeeded"], 12, "{done}");
    assert_eq!(done["counts"]["failed"], 2, "{done}");
    let failures = done["failures"].as_array().expect("failures");
    assert_eq!(failures.len(), 2);
    for f in failures {
        assert_eq!(f["file"], "s06/run1.csv", "{f}");
        assert!(
            f["reason"]
                .as_str()
                .expect("reason")
                .contains("s06/run1.csv"),
            "{f}"
        );
    }
    for j in done["jobs"].as_array().expect("jobs") {
        if j["file"] != "s06/run1.csv" {
            assert_eq!(j["status"], "succeeded", "{j}");
            assert!(j["parameter_set_id"].is_string(), "{j}");
        }
    }
    for c in ["pd", "reflex"] {
        let run = &done["cluster"]["runs"][c];
        let id = run["cluster_run_id"]
            .as_str()
            .unwrap_or_else(|| panic!("{done}"));
        assert_eq!(run["n_sets"], 6, "{run}");
        let r = req("GET", &format!("/clusters/{id}")).send(addr);
        assert_eq!(r.status, 200, "{}", r.text());
        assert_eq!(r.json()["config"]["campaign_id"], created["id"]);
    }

    // Multipart files and a .tar.gz with the manifest as a part.
    let t1 = csv_trace(1.3);
    let t2 = csv_trace(1.4);
    let m2 = manifest(&[("a.csv", "sa"), ("b.csv", "sb")], &["pd"]).to_string();
    let r = post(
        addr,
        &[
            ("manifest", None, "application/json", m2.as_bytes()),
            ("files", Some("a.csv"), "text/csv", t1.as_bytes()),
            ("files", Some("b.csv"), "text/csv", t2.as_bytes()),
        ],
    );
    assert_eq!(r.status, 202, "{}", r.text());
    assert_eq!(r.json()["queued"], 2);
    let tgz = tar_gz_of(&[("a.csv", t1.as_bytes()), ("dir/b.csv", t2.as_bytes())]);
    let m3: Value = json!({
        "controllers": ["pd"], "config": template(),
        "controller_config": {"pd": {"bounds": {"k_p": [0.0, 1.5], "k_d": [0.0, 0.3], "tau": [0.02, 0.25]}}},
        "files": {"a.csv": "ta", "dir/b.csv": "tb"},
    });
    let r = post_archive(addr, "pool.tar.gz", &tgz, Some(&m3));
    assert_eq!(r.status, 202, "{}", r.text());
    let done = wait_done(addr, r.json()["url"].as_str().expect("url"));
    assert_eq!(done["counts"]["succeeded"], 2, "{done}");
    assert_eq!(done["cluster"]["state"], "none");
    let list = req("GET", "/campaigns").send(addr).json();
    assert_eq!(list["total"], 3, "{list}");
}

fn assert_problem(r: &Response, status: u16, needle: &str) {
    assert_eq!(r.status, status, "{}", r.text());
    assert_eq!(
        r.header("content-type"),
        Some("application/problem+json"),
        "{}",
        r.text()
    );
    assert!(
        r.text().contains(needle),
        "problem should name {needle:?}: {}",
        r.text()
    );
}

fn bad_campaigns_are_4xx_problems_and_store_nothing(backend: Backend) {
    let Some(server) = start(backend) else { return };
    let addr = server.addr;
    let t = csv_trace(1.0);
    let good = manifest(&[("a.csv", "sa")], &["pd"]);

    // empty archive
    let r = post_archive(addr, "empty.zip", &zip_of(&[]), Some(&good));
    assert_problem(&r, 422, "empty");
    let r = post_archive(addr, "empty.tar.gz", &tar_gz_of(&[]), Some(&good));
    assert_problem(&r, 422, "empty");
    // manifest naming a missing file
    let m = manifest(&[("a.csv", "sa"), ("missing.csv", "sb")], &["pd"]);
    let r = post_archive(addr, "x.zip", &zip_of(&[("a.csv", t.as_bytes())]), Some(&m));
    assert_problem(&r, 422, "missing.csv");
    // a file the manifest does not name
    let r = post_archive(
        addr,
        "x.zip",
        &zip_of(&[("a.csv", t.as_bytes()), ("b.csv", t.as_bytes())]),
        Some(&good),
    );
    assert_problem(&r, 422, "b.csv");
    // 10 000 manifest entries
    let many: Vec<(String, String)> = (0..10_000)
        .map(|i| (format!("f{i}.csv"), format!("s{i}")))
        .collect();
    let refs: Vec<(&str, &str)> = many.iter().map(|(a, b)| (a.as_str(), b.as_str())).collect();
    let r = post_archive(
        addr,
        "x.zip",
        &zip_of(&[("a.csv", t.as_bytes())]),
        Some(&manifest(&refs, &["pd"])),
    );
    assert_problem(&r, 422, "10000 entries");
    // 10 000 archive members
    let small = b"time_s,x_m\n0,0\n".as_slice();
    let members: Vec<(&str, &[u8])> = refs.iter().map(|(f, _)| (*f, small)).collect();
    let r = post_archive(addr, "big.zip", &zip_of(&members), Some(&good));
    assert_problem(&r, 422, "10000 entries");
    let r = post_archive(addr, "big.tar.gz", &tar_gz_of(&members), Some(&good));
    assert_problem(&r, 422, "more than 1000 files");
    // path traversal
    let r = post_archive(
        addr,
        "x.zip",
        &zip_of(&[("../collic_evil.csv", t.as_bytes())]),
        Some(&good),
    );
    assert_problem(&r, 422, "path traversal");
    assert_problem(&r, 422, "../collic_evil.csv");
    let r = post_archive(
        addr,
        "x.tar.gz",
        &tar_gz_of(&[("/tmp/collic_evil.csv", t.as_bytes())]),
        Some(&good),
    );
    assert_problem(&r, 422, "absolute path");
    let r = post(
        addr,
        &[
            (
                "manifest",
                None,
                "application/json",
                good.to_string().as_bytes(),
            ),
            ("files", Some("../a.csv"), "text/csv", t.as_bytes()),
        ],
    );
    assert_problem(&r, 422, "path traversal");
    assert!(!std::path::Path::new("../collic_evil.csv").exists());
    assert!(!std::path::Path::new("/tmp/collic_evil.csv").exists());
    // nested archive
    let inner = zip_of(&[("a.csv", t.as_bytes())]);
    let r = post_archive(
        addr,
        "x.zip",
        &zip_of(&[("inner.zip", &inner)]),
        Some(&good),
    );
    assert_problem(&r, 422, "nested archives");
    let r = post_archive(addr, "x.zip", &zip_of(&[("a.csv", &inner)]), Some(&good));
    assert_problem(&r, 422, "nested archives");
    // unknown controller
    let m = manifest(&[("a.csv", "sa")], &["pd", "nope"]);
    let r = post_archive(addr, "x.zip", &zip_of(&[("a.csv", t.as_bytes())]), Some(&m));
    assert_problem(&r, 422, "unknown controller \\\"nope\\\"");
    // no manifest, not an archive, wrong media type, a template error
    let r = post_archive(addr, "x.zip", &zip_of(&[("a.csv", t.as_bytes())]), None);
    assert_problem(&r, 422, "manifest");
    let r = post_archive(addr, "x.rar", b"Rar!\x1a\x07", Some(&good));
    assert_problem(&r, 422, "not a .zip");
    let r = req("POST", "/campaigns").json(&good).send(addr);
    assert_problem(&r, 415, "multipart/form-data");
    let mut m = good.clone();
    // A template every file's validation rejects (the runner's checks; the
    // test double rejects this marker field): 422 for the whole campaign.
    m["config"]["optimiser"]["test_fail_validation"] = json!(true);
    let r = post_archive(addr, "x.zip", &zip_of(&[("a.csv", t.as_bytes())]), Some(&m));
    assert_problem(&r, 422, "manifest/config/optimiser/test_fail_validation");

    let list = req("GET", "/campaigns").send(addr).json();
    assert_eq!(list["total"], 0, "nothing stored: {list}");
    let jobs = req("GET", "/calibrations").send(addr).json();
    assert_eq!(jobs["total"], 0, "nothing stored: {jobs}");
    let r = req("GET", "/campaigns/00000000-0000-0000-0000-000000000000").send(addr);
    assert_problem(&r, 404, "campaign");
}

mod sqlite {
    #[test]
    fn campaign_with_a_corrupt_file_runs_to_the_end() {
        super::campaign_with_a_corrupt_file_runs_to_the_end(super::Backend::Sqlite);
    }
    #[test]
    fn bad_campaigns_are_4xx_problems_and_store_nothing() {
        super::bad_campaigns_are_4xx_problems_and_store_nothing(super::Backend::Sqlite);
    }
}

mod postgres {
    #[test]
    fn campaign_with_a_corrupt_file_runs_to_the_end() {
        super::campaign_with_a_corrupt_file_runs_to_the_end(super::Backend::Postgres);
    }
    #[test]
    fn bad_campaigns_are_4xx_problems_and_store_nothing() {
        super::bad_campaigns_are_4xx_problems_and_store_nothing(super::Backend::Postgres);
    }
}
