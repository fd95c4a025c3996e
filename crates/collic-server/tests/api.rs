//! Integration tests of the calibration service: the real server on port 0
//! driven over HTTP, every test on both backends (`<test>::sqlite` on a
//! temporary SQLite file, `<test>::postgres` on a fresh PostgreSQL database
//! from `COLLIC_TEST_POSTGRES_URL`, default 127.0.0.1:5432; set
//! `COLLIC_SKIP_POSTGRES=1` to skip those, otherwise a missing server fails
//! them). The fit is the deterministic TEST DOUBLE in `support/runner.rs`.

mod support;

use std::collections::{BTreeSet, HashSet};
use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use collic_server::ServerConfig;
use collic_store::scratch::{self, ScratchDatabase};
use collic_store::Backend;
use serde_json::{json, Value};
use support::http::{multipart, req};
use support::schema::{check_response, openapi_doc};
use support::serve::{self, Running};

const ZERO_ID: &str = "00000000-0000-0000-0000-000000000000";

/// A fresh database of one backend; a PostgreSQL one is dropped with it.
struct TestDb {
    url: String,
    _dir: Option<tempfile::TempDir>,
    scratch: Option<ScratchDatabase>,
}

impl TestDb {
    /// `None` (after a SKIP line) for PostgreSQL with `COLLIC_SKIP_POSTGRES=1`.
    fn new(backend: Backend) -> Option<Self> {
        match backend {
            Backend::Sqlite => {
                let dir = tempfile::tempdir().expect("tempdir");
                let url = dir.path().join("collic.db").to_string_lossy().into_owned();
                Some(Self {
                    url,
                    _dir: Some(dir),
                    scratch: None,
                })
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
                Some(Self {
                    url: db.url.clone(),
                    _dir: None,
                    scratch: Some(db),
                })
            }
        }
    }
}

impl Drop for TestDb {
    fn drop(&mut self) {
        if let Some(db) = &self.scratch {
            if let Err(e) = db.drop_blocking() {
                eprintln!("could not drop test database {}: {e}", db.name);
            }
        }
    }
}

/// Runs `$name(Backend)` as two tests, `$name::sqlite` and `$name::postgres`.
macro_rules! on_both_backends {
    ($($name:ident),* $(,)?) => {$(
        mod $name {
            #[test]
            fn sqlite() {
                super::$name(super::Backend::Sqlite);
            }
            #[test]
            fn postgres() {
                super::$name(super::Backend::Postgres);
            }
        }
    )*};
}

on_both_backends!(
    full_calibration_over_http_with_sse_progress,
    kill_9_mid_job_then_restart_completes_exactly_once,
    bad_requests_are_4xx_problems_and_server_stays_healthy,
    openapi_document_matches_the_router,
    cors_and_token_apply_as_configured,
    graceful_shutdown_puts_a_running_job_back_in_the_queue,
);

/// An in-process server on its own runtime thread.
/// (Fields drop in order: the server stops before its database goes.)
struct TestServer {
    addr: SocketAddr,
    server: Running,
    db: Option<TestDb>,
}

impl TestServer {
    /// Stops the server gracefully and hands back its database.
    fn shutdown(mut self) -> TestDb {
        self.server.stop().expect("server thread");
        self.db.take().expect("database")
    }
}

/// A server on a fresh database of `backend`; `None` when that backend is skipped.
fn start(backend: Backend, configure: impl FnOnce(&mut ServerConfig)) -> Option<TestServer> {
    let db = TestDb::new(backend)?;
    let mut config = ServerConfig::with_db(&db.url);
    config.bind = "127.0.0.1:0".parse().expect("addr");
    config.lease = Duration::from_secs(2);
    configure(&mut config);
    let server = serve::spawn(config);
    Some(TestServer {
        addr: server.addr,
        server,
        db: Some(db),
    })
}

fn csv_trace(duration: f64) -> String {
    let mut s = String::from("time_s,head_x_rel_t1_m,head_rotz_rel_t1_deg\n");
    let n = (duration / 0.01).round() as usize;
    for i in 0..=n {
        let t = i as f64 * 0.01;
        s.push_str(&format!("{t:.2},{:.6},{:.4}\n", -0.02 * t * t, 3.0 * t));
    }
    s
}

fn config(subject: &str, generations: u64, delay_ms: u64) -> Value {
    json!({
        "subject": subject,
        "controller": "pd",
        "model": "test-model",
        "scenario": "braking-1g",
        "objective": "mse",
        "window": {"start_s": 1.2, "end_s": 2.2},
        "channels": ["head_x_rel_t1_m"],
        "weights": [1.0],
        "bounds": {"k_p": [0.0, 1.5], "k_d": [0.0, 0.3], "tau": [0.02, 0.25]},
        "optimiser": {"swarm_size": 5, "generations": generations, "test_delay_ms": delay_ms},
        "seed": 7,
    })
}

fn json_job(subject: &str, generations: u64, delay_ms: u64) -> Value {
    let mut c = config(subject, generations, delay_ms);
    c["trace"] = json!({"format": "csv", "content": csv_trace(2.5)});
    c
}

fn wait_for(addr: SocketAddr, id: &str, timeout: Duration, done: impl Fn(&Value) -> bool) -> Value {
    let start = Instant::now();
    loop {
        let r = req("GET", &format!("/calibrations/{id}")).send(addr);
        assert_eq!(r.status, 200, "{}", r.text());
        let job = r.json();
        if done(&job) {
            return job;
        }
        assert!(
            start.elapsed() < timeout,
            "timed out waiting; last state {job}"
        );
        std::thread::sleep(Duration::from_millis(50));
    }
}

fn is_final(job: &Value) -> bool {
    matches!(
        job["status"].as_str(),
        Some("succeeded" | "failed" | "cancelled")
    )
}

// ---------------------------------------------------------------- tests

fn full_calibration_over_http_with_sse_progress(backend: Backend) {
    let Some(server) = start(backend, |_| {}) else {
        return;
    };
    let addr = server.addr;
    let doc = openapi_doc();

    let body = json_job("s01", 6, 120);
    let r = req("POST", "/calibrations")
        .header("idempotency-key", "k-1")
        .json(&body)
        .send(addr);
    assert_eq!(r.status, 202, "{}", r.text());
    check_response(&doc, "/calibrations", "post", &r);
    let id = r.json()["id"].as_str().expect("id").to_string();
    assert_eq!(
        r.header("location"),
        Some(format!("/calibrations/{id}").as_str())
    );

    // Follow the events while the job runs: the stream ends after `done`.
    let sse_path = format!("/calibrations/{id}/events");
    let sse = std::thread::spawn(move || {
        req("GET", &sse_path).send_timeout(addr, Duration::from_secs(60))
    });

    // Same key, same request: the same job; same key, other request: 409.
    let again = req("POST", "/calibrations")
        .header("idempotency-key", "k-1")
        .json(&body)
        .send(addr);
    assert_eq!(again.status, 202);
    assert_eq!(again.json()["id"], id.as_str());
    assert_eq!(again.header("idempotent-replayed"), Some("true"));
    let other = req("POST", "/calibrations")
        .header("idempotency-key", "k-1")
        .json(&json_job("s01", 7, 0))
        .send(addr);
    assert_eq!(other.status, 409, "{}", other.text());

    let job = wait_for(addr, &id, Duration::from_secs(30), is_final);
    assert_eq!(job["status"], "succeeded", "{job}");
    let r = req("GET", &format!("/calibrations/{id}")).send(addr);
    check_response(&doc, "/calibrations/{id}", "get", &r);
    let result = &job["result"];
    assert_eq!(result["job_id"], id.as_str());
    assert_eq!(result["controller"], "pd");
    assert!(result["parameters"]["k_p"].as_f64().is_some());
    assert!(result["cost"].as_f64().is_some_and(f64::is_finite));
    assert_eq!(result["seed"], 7);
    assert_eq!(result["model_id"], "test-model");
    assert_eq!(job["attempts"], 1);

    let events = sse.join().expect("sse thread");
    assert_eq!(events.status, 200);
    assert!(events
        .header("content-type")
        .unwrap_or("")
        .starts_with("text/event-stream"));
    let text = events.text();
    let progress = text.matches("event: progress").count();
    assert!(progress >= 2, "expected progress events, got:\n{text}");
    assert!(text.contains("\"iteration\""), "{text}");
    assert_eq!(text.matches("event: done").count(), 1, "{text}");
    assert!(text.contains("\"succeeded\""), "{text}");

    let h = req("GET", &format!("/calibrations/{id}/history")).send(addr);
    assert_eq!(h.status, 200);
    check_response(&doc, "/calibrations/{id}/history", "get", &h);
    let items = h.json()["items"].as_array().expect("items").clone();
    assert_eq!(items.len(), 6);
    assert_eq!(items[5]["iteration"], 5);

    // The subject has its trace (raw kept, hash) and its parameter set.
    let s = req("GET", "/subjects/s01").send(addr);
    assert_eq!(s.status, 200, "{}", s.text());
    check_response(&doc, "/subjects/{id}", "get", &s);
    let subject = s.json();
    let trace = &subject["traces"][0];
    let expected_sha = collic_store::sha256_hex(csv_trace(2.5).as_bytes());
    assert_eq!(trace["sha256"], expected_sha.as_str());
    assert_eq!(subject["parameter_sets"].as_array().map(Vec::len), Some(1));
    let list = req("GET", "/subjects").send(addr);
    check_response(&doc, "/subjects", "get", &list);

    // Multipart upload (CSV file + JSON config part) runs too.
    let cfg = config("s02", 3, 0).to_string();
    let trace_csv = csv_trace(2.5);
    let (boundary, mp) = multipart(&[
        ("config", None, "application/json", cfg.as_bytes()),
        ("trace", Some("s02.csv"), "text/csv", trace_csv.as_bytes()),
    ]);
    let r = req("POST", "/calibrations")
        .header(
            "content-type",
            &format!("multipart/form-data; boundary={boundary}"),
        )
        .body(mp)
        .send(addr);
    assert_eq!(r.status, 202, "{}", r.text());
    let id2 = r.json()["id"].as_str().expect("id").to_string();
    let job2 = wait_for(addr, &id2, Duration::from_secs(30), is_final);
    assert_eq!(job2["status"], "succeeded", "{job2}");

    // Cancel: a long job is cancelled while running; a finished one is a 409.
    let r = req("POST", "/calibrations")
        .json(&json_job("s03", 400, 50))
        .send(addr);
    let id3 = r.json()["id"].as_str().expect("id").to_string();
    wait_for(addr, &id3, Duration::from_secs(30), |j| {
        j["status"] == "running"
    });
    let c = req("POST", &format!("/calibrations/{id3}/cancel")).send(addr);
    assert_eq!(c.status, 202, "{}", c.text());
    check_response(&doc, "/calibrations/{id}/cancel", "post", &c);
    let job3 = wait_for(addr, &id3, Duration::from_secs(30), is_final);
    assert_eq!(job3["status"], "cancelled", "{job3}");
    assert!(job3["result"].is_null());
    let c = req("POST", &format!("/calibrations/{id}/cancel")).send(addr);
    assert_eq!(c.status, 409, "{}", c.text());

    // A failing fit and a panicking runner end as failed jobs with an error; the
    // service carries on.
    for (flag, code) in [("test_fail", "diverged"), ("test_panic", "panic")] {
        let body = with(
            json_job("s04", 2, 0),
            &format!("/optimiser/{flag}"),
            json!(true),
        );
        let r = req("POST", "/calibrations").json(&body).send(addr);
        assert_eq!(r.status, 202, "{}", r.text());
        let id = r.json()["id"].as_str().expect("id").to_string();
        let job = wait_for(addr, &id, Duration::from_secs(30), is_final);
        assert_eq!(job["status"], "failed", "{job}");
        assert_eq!(job["error"]["code"], code, "{job}");
        assert!(job["result"].is_null());
    }

    // Listing with filters and paging.
    let l = req(
        "GET",
        "/calibrations?status=succeeded&controller=pd&limit=1",
    )
    .send(addr);
    assert_eq!(l.status, 200, "{}", l.text());
    check_response(&doc, "/calibrations", "get", &l);
    let page = l.json();
    assert_eq!(page["total"], 2);
    assert_eq!(page["items"].as_array().map(Vec::len), Some(1));
    let l = req("GET", "/calibrations?subject=s03").send(addr).json();
    assert_eq!(l["items"][0]["status"], "cancelled");

    // Parameter sets: list, import with provenance, fetch.
    let ps = req("GET", "/parameter-sets?controller=pd").send(addr);
    check_response(&doc, "/parameter-sets", "get", &ps);
    assert_eq!(ps.json()["total"], 2);
    let import = json!({
        "subject": "lab-b-07",
        "controller": "pd",
        "parameters": {"k_p": 0.448, "k_d": 0.05, "tau": 0.1032},
        "cost": 1.2e-5,
        "model_id": "test-model",
        "model_version": "1",
        "seed": 3,
        "collic_version": "0.0.9",
        "provenance": {"lab": "B", "method": "DiL paper Table 1"},
    });
    let r = req("POST", "/parameter-sets").json(&import).send(addr);
    assert_eq!(r.status, 201, "{}", r.text());
    check_response(&doc, "/parameter-sets", "post", &r);
    let pid = r.json()["id"].as_str().expect("id").to_string();
    let r = req("GET", &format!("/parameter-sets/{pid}")).send(addr);
    check_response(&doc, "/parameter-sets/{id}", "get", &r);
    assert_eq!(r.json()["source"], "import");

    // Catalog, simulations, operations.
    for path in ["/models", "/scenarios", "/controllers"] {
        let r = req("GET", path).send(addr);
        assert_eq!(r.status, 200);
        check_response(&doc, path, "get", &r);
    }
    let r = req("POST", "/simulations")
        .json(&json!({"controller": "pd", "parameters": {"k_p": 0.4}, "duration_s": 0.5}))
        .send(addr);
    assert_eq!(r.status, 200, "{}", r.text());
    check_response(&doc, "/simulations", "post", &r);
    let r = req("GET", "/healthz").send(addr);
    check_response(&doc, "/healthz", "get", &r);
    let m = req("GET", "/metrics").send(addr);
    assert_eq!(m.status, 200);
    let text = m.text();
    assert!(
        text.contains("collic_jobs{status=\"succeeded\"} 2"),
        "{text}"
    );
    assert!(
        text.contains("collic_jobs{status=\"cancelled\"} 1"),
        "{text}"
    );
    assert!(text.contains("collic_evaluations_total"), "{text}");
    assert!(text.contains("collic_http_request_duration_seconds_bucket{method=\"GET\",route=\"/calibrations/{id}\""), "{text}");
}

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn spawn_server(db: &str) -> (Proc, SocketAddr) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_collic-server-test"))
        .args([
            "--bind",
            "127.0.0.1:0",
            "--lease-secs",
            "1",
            "--workers",
            "1",
        ])
        .arg("--db")
        .arg(db)
        .env_remove("COLLIC_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn collic-server-test");
    let stdout = child.stdout.take().expect("stdout");
    let mut lines = BufReader::new(stdout).lines();
    let line = lines.next().expect("a line").expect("read line");
    let addr = line
        .rsplit("http://")
        .next()
        .and_then(|a| a.trim().parse().ok())
        .unwrap_or_else(|| panic!("no address in {line:?}"));
    // Keep draining stdout so the child never blocks on a full pipe.
    std::thread::spawn(move || for _ in lines {});
    (Proc(child), addr)
}

fn kill_9_mid_job_then_restart_completes_exactly_once(backend: Backend) {
    let Some(test_db) = TestDb::new(backend) else {
        return;
    };
    let db = test_db.url.clone();
    let (mut proc1, addr) = spawn_server(&db);

    let imported = req("POST", "/parameter-sets")
        .json(&json!({
            "controller": "pd", "parameters": {"k_p": 0.36}, "model_id": "test-model",
            "model_version": "1", "provenance": {"lab": "A"}
        }))
        .send(addr);
    assert_eq!(imported.status, 201, "{}", imported.text());
    let r = req("POST", "/calibrations")
        .json(&json_job("k01", 20, 100))
        .send(addr);
    assert_eq!(r.status, 202, "{}", r.text());
    let id = r.json()["id"].as_str().expect("id").to_string();
    let r = req("POST", "/calibrations")
        .json(&json_job("k02", 2, 0))
        .send(addr);
    let queued_id = r.json()["id"].as_str().expect("id").to_string();

    // Wait until the first job is well into its fit, then SIGKILL the server.
    wait_for(addr, &id, Duration::from_secs(30), |j| {
        j["progress"]["iteration"].as_i64().is_some_and(|i| i >= 4)
    });
    proc1.0.kill().expect("kill -9");
    proc1.0.wait().expect("reap");

    let (_proc2, addr) = spawn_server(&db);
    let job = wait_for(addr, &id, Duration::from_secs(60), is_final);
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["attempts"], 2, "the killed attempt counts: {job}");
    let queued = wait_for(addr, &queued_id, Duration::from_secs(60), is_final);
    assert_eq!(queued["status"], "succeeded", "{queued}");

    let sets = req("GET", "/parameter-sets?subject=k01").send(addr).json();
    assert_eq!(
        sets["total"], 1,
        "exactly one parameter set for the job: {sets}"
    );
    assert_eq!(sets["items"][0]["job_id"], id.as_str());
    let all = req("GET", "/parameter-sets").send(addr).json();
    assert_eq!(all["total"], 3, "import + two jobs, nothing lost: {all}");
    let history = req("GET", &format!("/calibrations/{id}/history"))
        .send(addr)
        .json();
    let attempts: BTreeSet<i64> = history["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter_map(|e| e["attempt"].as_i64())
        .collect();
    assert_eq!(
        attempts,
        BTreeSet::from([1, 2]),
        "history of both attempts kept"
    );
    let second: Vec<&Value> = history["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter(|e| e["attempt"] == 2)
        .collect();
    assert_eq!(second.len(), 20);
}

struct Case {
    name: &'static str,
    method: &'static str,
    path: String,
    headers: Vec<(&'static str, String)>,
    body: Vec<u8>,
    status: u16,
}

fn case(name: &'static str, method: &'static str, path: &str, status: u16) -> Case {
    Case {
        name,
        method,
        path: path.to_string(),
        headers: vec![("authorization", "Bearer s3cret".to_string())],
        body: Vec::new(),
        status,
    }
}

impl Case {
    fn json(mut self, v: &Value) -> Self {
        self.headers
            .push(("content-type", "application/json".into()));
        self.body = v.to_string().into_bytes();
        self
    }
    fn raw(mut self, ctype: &str, body: &[u8]) -> Self {
        if !ctype.is_empty() {
            self.headers.push(("content-type", ctype.into()));
        }
        self.body = body.to_vec();
        self
    }
    fn hdr(mut self, name: &'static str, value: &str) -> Self {
        self.headers.push((name, value.into()));
        self
    }
    fn no_auth(mut self) -> Self {
        self.headers.retain(|(n, _)| *n != "authorization");
        self
    }
    fn auth(self, v: &str) -> Self {
        let mut s = self.no_auth();
        s.headers.push(("authorization", v.into()));
        s
    }
    fn multipart(mut self, parts: &[(&str, Option<&str>, &str, &[u8])]) -> Self {
        let (b, body) = multipart(parts);
        self.headers
            .push(("content-type", format!("multipart/form-data; boundary={b}")));
        self.body = body;
        self
    }
}

fn with(mut v: Value, pointer: &str, new: Value) -> Value {
    let (parent, key) = pointer.rsplit_once('/').expect("pointer");
    let target = if parent.is_empty() {
        &mut v
    } else {
        v.pointer_mut(parent).expect("parent")
    };
    match target {
        Value::Object(m) => {
            if new.is_null() {
                m.remove(key);
            } else {
                m.insert(key.to_string(), new);
            }
        }
        other => panic!("not an object at {parent}: {other}"),
    }
    v
}

fn with_csv(csv: &str) -> Value {
    let mut c = config("bad", 3, 0);
    c["trace"] = json!({"format": "csv", "content": csv});
    c
}

fn bad_requests_are_4xx_problems_and_server_stays_healthy(backend: Backend) {
    let Some(server) = start(backend, |c| {
        c.token = Some("s3cret".into());
        c.limits.max_trace_samples = 1000;
    }) else {
        return;
    };
    let addr = server.addr;
    let good = json_job("bad", 3, 0);
    let cfg = config("bad", 3, 0).to_string();
    let csv = csv_trace(2.5);
    let long_csv = csv_trace(15.0); // 1501 samples > 1000
    let huge = vec![b' '; 33 * 1024 * 1024];

    // A finished job for the idempotency case.
    let r = req("POST", "/calibrations")
        .header("authorization", "Bearer s3cret")
        .header("idempotency-key", "dup")
        .json(&good)
        .send(addr);
    assert_eq!(r.status, 202, "{}", r.text());

    let cases = vec![
        case("no token", "POST", "/calibrations", 401).json(&good).no_auth(),
        case("wrong token", "POST", "/calibrations", 401).json(&good).auth("Bearer nope"),
        case("basic auth instead of bearer", "POST", "/parameter-sets", 401).json(&json!({})).auth("Basic czNjcmV0"),
        case("text/plain body", "POST", "/calibrations", 415).raw("text/plain", b"hello"),
        case("no content type", "POST", "/calibrations", 415).raw("", b"{}"),
        case("malformed JSON", "POST", "/calibrations", 400).raw("application/json", b"{\"subject\": "),
        case("NaN literal in JSON", "POST", "/calibrations", 400).raw("application/json", b"{\"seed\": NaN}"),
        case("JSON array body", "POST", "/calibrations", 422).json(&json!([])),
        case("missing trace", "POST", "/calibrations", 422).json(&config("bad", 3, 0)),
        case("missing subject", "POST", "/calibrations", 422).json(&with(good.clone(), "/subject", Value::Null)),
        case("subject with spaces", "POST", "/calibrations", 422).json(&with(good.clone(), "/subject", json!("a b"))),
        case("runner rejects config", "POST", "/calibrations", 422).json(&with(good.clone(), "/optimiser/test_fail_validation", json!(true))),
        case("trace too long", "POST", "/calibrations", 413).json(&with_csv(&long_csv)),
        case("body over 32 MB", "POST", "/calibrations", 413).raw("application/json", &huge),
        case("multipart without trace", "POST", "/calibrations", 400).multipart(&[("config", None, "application/json", cfg.as_bytes())]),
        case("multipart without config", "POST", "/calibrations", 400).multipart(&[("trace", Some("t.csv"), "text/csv", csv.as_bytes())]),
        case("multipart config not JSON", "POST", "/calibrations", 400).multipart(&[
            ("config", None, "application/json", b"{oops"),
            ("trace", Some("t.csv"), "text/csv", csv.as_bytes()),
        ]),
        case("multipart unknown part", "POST", "/calibrations", 400).multipart(&[("extra", None, "text/plain", b"x")]),
        case("multipart broken framing", "POST", "/calibrations", 400).raw("multipart/form-data; boundary=xyz", b"--xyz\r\nnonsense"),
        case("multipart without boundary", "POST", "/calibrations", 400).raw("multipart/form-data", b"--x\r\n"),
        case("C3D in a JSON body", "POST", "/calibrations", 422).json(&with(good.clone(), "/trace/format", json!("c3d"))),
        case("idempotency key reused", "POST", "/calibrations", 409)
            .json(&with(good.clone(), "/seed", json!(99)))
            .hdr("idempotency-key", "dup"),
        case("empty idempotency key", "POST", "/calibrations", 400).json(&good).hdr("idempotency-key", ""),
        case("unknown job", "GET", &format!("/calibrations/{ZERO_ID}"), 404),
        case("junk job id", "GET", "/calibrations/..%2F..%2Fetc", 404),
        case("events of unknown job", "GET", &format!("/calibrations/{ZERO_ID}/events"), 404),
        case("history of unknown job", "GET", &format!("/calibrations/{ZERO_ID}/history"), 404),
        case("cancel unknown job", "POST", &format!("/calibrations/{ZERO_ID}/cancel"), 404),
        case("bad status filter", "GET", "/calibrations?status=done", 400),
        case("non-numeric limit", "GET", "/calibrations?limit=abc", 400),
        case("limit too big", "GET", "/parameter-sets?limit=100000", 400),
        case("negative offset", "GET", "/subjects?offset=-1", 400),
        case("unknown subject", "GET", "/subjects/nobody", 404),
        case("unknown parameter set", "GET", &format!("/parameter-sets/{ZERO_ID}"), 404),
        case("no such route", "GET", "/nope", 404),
        case("wrong method", "DELETE", "/calibrations", 405),
        case("wrong method on item", "PUT", &format!("/calibrations/{ZERO_ID}"), 405),
        case("import without provenance", "POST", "/parameter-sets", 422).json(&json!({
            "controller": "pd", "parameters": {"k_p": 0.4}, "model_id": "m", "model_version": "1"
        })),
        case("import non-numeric value", "POST", "/parameter-sets", 422).json(&json!({
            "controller": "pd", "parameters": {"k_p": "high"}, "model_id": "m", "model_version": "1",
            "provenance": {"lab": "x"}
        })),
        case("import unknown parameter", "POST", "/parameter-sets", 422).json(&json!({
            "controller": "pd", "parameters": {"gain": 1.0}, "model_id": "m", "model_version": "1",
            "provenance": {"lab": "x"}
        })),
        case("import as CSV", "POST", "/parameter-sets", 415).raw("text/csv", b"k_p\n0.4\n"),
        case("simulation unknown controller", "POST", "/simulations", 422).json(&json!({"controller": "lqr"})),
        case("simulation bad duration", "POST", "/simulations", 422).json(&json!({"controller": "pd", "duration_s": -1})),
        case("simulation malformed JSON", "POST", "/simulations", 400).raw("application/json", b"{,}"),
    ];
    // The calibration request itself (controller, model, scenario, window,
    // channels, bounds, optimiser, the trace's content) is the runner's to
    // check: crates/collic/tests/serve.rs sends those cases to the product.
    assert!(cases.len() >= 30);

    let mut failures = Vec::new();
    let mut names = HashSet::new();
    for c in &cases {
        assert!(names.insert(c.name), "duplicate case name {}", c.name);
        let mut r = req(c.method, &c.path).body(c.body.clone());
        for (n, v) in &c.headers {
            r = r.header(n, v);
        }
        let resp = r.send(addr);
        let ctype = resp.header("content-type").unwrap_or("").to_string();
        let problem: Option<Value> = serde_json::from_slice(&resp.body).ok();
        let well_formed = problem.as_ref().is_some_and(|p| {
            p["type"].is_string()
                && p["title"].is_string()
                && p["status"] == resp.status
                && p["detail"].is_string()
        });
        let has_field = problem
            .as_ref()
            .is_some_and(|p| p["field"].is_string() && p["reason"].is_string());
        let needs_field = matches!(resp.status, 422 | 413);
        if resp.status != c.status
            || !ctype.starts_with("application/problem+json")
            || !well_formed
            || (needs_field && !has_field)
        {
            failures.push(format!(
                "{}: got {} {} {}",
                c.name,
                resp.status,
                ctype,
                resp.text()
            ));
        }
        assert!(resp.status < 500, "{}: 5xx {}", c.name, resp.text());
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases failed:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );

    let h = req("GET", "/healthz").send(addr);
    assert_eq!(h.status, 200);
    assert_eq!(h.json()["status"], "ok");
    let m = req("GET", "/metrics").send(addr).text();
    assert!(!m.contains("status=\"5"), "a 5xx was recorded:\n{m}");
    // The valid job still completes.
    let list = req("GET", "/calibrations?subject=bad").send(addr).json();
    let id = list["items"][0]["id"].as_str().expect("job").to_string();
    let job = wait_for(addr, &id, Duration::from_secs(30), is_final);
    assert_eq!(job["status"], "succeeded");
}

fn openapi_document_matches_the_router(backend: Backend) {
    let doc = openapi_doc();
    assert_eq!(
        doc["openapi"].as_str().map(|v| v.starts_with("3.1")),
        Some(true)
    );

    // Same set of (method, path) in the document and in the router.
    let methods = ["get", "post", "put", "patch", "delete"];
    let mut documented = BTreeSet::new();
    for (path, item) in doc["paths"].as_object().expect("paths") {
        for m in methods {
            if item.get(m).is_some() {
                documented.insert((m.to_uppercase(), path.clone()));
            }
        }
    }
    let served: BTreeSet<(String, String)> = collic_server::routes()
        .into_iter()
        .map(|(m, p)| (m.to_string(), p.to_string()))
        .collect();
    assert_eq!(
        documented, served,
        "api/openapi.yaml and the router disagree"
    );

    // Every $ref resolves and every operation documents its responses.
    fn refs(v: &Value, out: &mut Vec<String>) {
        match v {
            Value::Object(m) => {
                if let Some(Value::String(r)) = m.get("$ref") {
                    out.push(r.clone());
                }
                m.values().for_each(|x| refs(x, out));
            }
            Value::Array(a) => a.iter().for_each(|x| refs(x, out)),
            _ => {}
        }
    }
    let mut all = Vec::new();
    refs(&doc, &mut all);
    for r in &all {
        assert!(
            doc.pointer(r.trim_start_matches('#')).is_some(),
            "dangling $ref {r}"
        );
    }
    let used: HashSet<String> = all
        .iter()
        .filter_map(|r| r.rsplit('/').next().map(String::from))
        .collect();
    for name in doc["components"]["schemas"]
        .as_object()
        .expect("schemas")
        .keys()
    {
        assert!(used.contains(name), "schema {name} is never used");
    }

    // The live server answers every documented route (not the no-route
    // fallback, not 405) and its answer is documented with a matching schema.
    let Some(server) = start(backend, |_| {}) else {
        return;
    };
    let served_doc = req("GET", "/openapi.json").send(server.addr);
    assert_eq!(served_doc.status, 200);
    assert_eq!(served_doc.json(), doc, "/openapi.json is api/openapi.yaml");
    for (method, path) in &documented {
        if path.ends_with("/events") {
            continue; // streams; covered by the full-calibration test
        }
        let concrete = path.replace("{id}", ZERO_ID);
        let mut r = req(method, &concrete);
        if method == "POST" {
            r = r.json(&json!({}));
        }
        let resp = r.send(server.addr);
        let body: Value = serde_json::from_slice(&resp.body).unwrap_or(Value::Null);
        assert_ne!(
            body["type"], "urn:collic:problem:no-route",
            "{method} {path}"
        );
        assert_ne!(resp.status, 405, "{method} {path}");
        assert!(resp.status < 500, "{method} {path}: {}", resp.text());
        check_response(&doc, path, &method.to_lowercase(), &resp);
    }
}

fn cors_and_token_apply_as_configured(backend: Backend) {
    let Some(server) = start(backend, |c| {
        c.token = Some("tok".into());
        c.cors_origins = vec!["http://lab.example".into()];
    }) else {
        return;
    };
    let addr = server.addr;
    let pre = req("OPTIONS", "/calibrations")
        .header("origin", "http://lab.example")
        .header("access-control-request-method", "POST")
        .header(
            "access-control-request-headers",
            "authorization, content-type",
        )
        .send(addr);
    assert!(pre.status < 300, "{} {}", pre.status, pre.text());
    assert_eq!(
        pre.header("access-control-allow-origin"),
        Some("http://lab.example")
    );
    let get = req("GET", "/healthz")
        .header("origin", "http://lab.example")
        .send(addr);
    assert_eq!(
        get.header("access-control-allow-origin"),
        Some("http://lab.example")
    );
    let other = req("GET", "/healthz")
        .header("origin", "http://evil.example")
        .send(addr);
    assert_eq!(other.header("access-control-allow-origin"), None);
    // Reads need no token; every mutating route does.
    assert_eq!(req("GET", "/calibrations").send(addr).status, 200);
    for path in [
        "/calibrations".to_string(),
        format!("/calibrations/{ZERO_ID}/cancel"),
        "/parameter-sets".to_string(),
        "/simulations".to_string(),
    ] {
        let r = req("POST", &path).json(&json!({})).send(addr);
        assert_eq!(r.status, 401, "{path}: {}", r.text());
        assert_eq!(r.header("www-authenticate"), Some("Bearer"));
        let r = req("POST", &path)
            .header("authorization", "Bearer tok")
            .json(&json!({}))
            .send(addr);
        assert_ne!(r.status, 401, "{path}");
    }
}

fn graceful_shutdown_puts_a_running_job_back_in_the_queue(backend: Backend) {
    let Some(server) = start(backend, |_| {}) else {
        return;
    };
    let addr = server.addr;
    let r = req("POST", "/calibrations")
        .json(&json_job("g01", 400, 50))
        .send(addr);
    let id = r.json()["id"].as_str().expect("id").to_string();
    wait_for(addr, &id, Duration::from_secs(30), |j| {
        j["status"] == "running"
    });
    let db = server.shutdown();
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("rt");
    let job = rt.block_on(async {
        let store = collic_store::Store::connect(&db.url).await.expect("open");
        assert_eq!(store.backend(), backend);
        let job = store.job(&id).await.expect("job");
        store.close().await;
        job
    });
    assert_eq!(job.status, collic_store::JobStatus::Queued, "{job:?}");
    assert_eq!(job.attempts, 0, "an interrupted attempt is not counted");
    assert!(job.lease_owner.is_none());
}

#[test]
fn dashboard_is_served_without_a_token_with_types_and_cache_headers() {
    // The dashboard does not touch the database: SQLite is enough.
    let server = start(Backend::Sqlite, |c| c.token = Some("s3cret".into()))
        .expect("the SQLite backend is never skipped");
    let index = req("GET", "/").send(server.addr);
    assert_eq!(index.status, 200, "{}", index.text());
    assert_eq!(
        index.header("content-type"),
        Some("text/html; charset=utf-8")
    );
    assert_eq!(index.header("cache-control"), Some("no-cache"));
    assert!(index.text().contains("/assets/app.js"));
    for (name, ty) in [
        ("app.js", "text/javascript; charset=utf-8"),
        ("app.css", "text/css; charset=utf-8"),
    ] {
        assert!(collic_server::dashboard::asset_names().contains(&name));
        let r = req("GET", &format!("/assets/{name}")).send(server.addr);
        assert_eq!(r.status, 200, "{name}: {}", r.text());
        assert_eq!(r.header("content-type"), Some(ty), "{name}");
        assert_eq!(r.header("x-content-type-options"), Some("nosniff"));
        let tag = r.header("etag").expect("etag").to_string();
        let again = req("GET", &format!("/assets/{name}"))
            .header("if-none-match", &tag)
            .send(server.addr);
        assert_eq!(again.status, 304, "{name} revalidates");
        assert!(again.body.is_empty());
    }
    let missing = req("GET", "/assets/nope.js").send(server.addr);
    assert_eq!(missing.status, 404);
    assert!(missing
        .header("content-type")
        .is_some_and(|t| t.starts_with("application/problem+json")));
    // Not API routes: absent from the route table (and the OpenAPI document).
    assert!(!collic_server::routes().iter().any(|(_, p)| *p == "/"));
    // Mutating calls still need the token.
    let post = req("POST", "/").send(server.addr);
    assert!(
        post.status == 401 || post.status == 405,
        "POST / -> {}",
        post.status
    );
}
