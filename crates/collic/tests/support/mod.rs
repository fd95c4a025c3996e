//! What the process-level tests of `collic` share: the repository root,
//! `collic` child processes killed when dropped, a minimal HTTP/1.1
//! client and job polling. (`mod support;` in each test file; every test
//! file is its own crate and uses only some of these.)
#![allow(dead_code)]

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use collic_store::scratch::{self, ScratchDatabase};
use serde_json::Value;

/// The CLI's HTTP client (for its de-chunking).
#[path = "../../src/http.rs"]
mod cli_http;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// A child process killed (if still running) when dropped, pass or fail.
pub struct Proc(pub Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

/// Starts `collic ARGS --db DB --lease-secs LEASE` in the repository root
/// (no API token) and returns it with the first line it printed; the rest
/// of its output is drained.
pub fn spawn(args: &[&str], db: &str, lease_secs: &str) -> (Proc, String) {
    let mut child = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args(args)
        .args(["--db", db, "--lease-secs", lease_secs])
        .env_remove("COLLIC_TOKEN")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("spawn collic");
    let stdout = child.stdout.take().expect("stdout");
    let mut lines = BufReader::new(stdout).lines();
    let first = lines.next().expect("a line").expect("read line");
    std::thread::spawn(move || for _ in lines {});
    (Proc(child), first)
}

/// The `host:port` of a `... http://host:port` line.
pub fn addr_of(line: &str) -> String {
    line.trim()
        .rsplit("http://")
        .next()
        .expect("addr")
        .to_string()
}

/// One request (`Connection: close`) with a body of content type `ctype`:
/// status, the response's content type and body text (a chunked body
/// decoded).
pub fn http_full(
    addr: &str,
    method: &str,
    path: &str,
    ctype: &str,
    body: &[u8],
) -> (u16, String, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(60))).ok();
    let head = format!(
        "{method} {path} HTTP/1.1\r\nHost: {addr}\r\nContent-Type: {ctype}\r\nContent-Length: {}\r\nConnection: close\r\n\r\n",
        body.len()
    );
    s.write_all(head.as_bytes()).expect("write");
    s.write_all(body).expect("write");
    let mut resp = String::new();
    s.read_to_string(&mut resp).expect("read");
    let status = resp
        .split_whitespace()
        .nth(1)
        .and_then(|c| c.parse().ok())
        .unwrap_or(0);
    let (head, body) = resp.split_once("\r\n\r\n").unwrap_or((resp.as_str(), ""));
    let response_type = head
        .lines()
        .find_map(|l| {
            let (k, v) = l.split_once(':')?;
            k.eq_ignore_ascii_case("content-type")
                .then(|| v.trim().to_string())
        })
        .unwrap_or_default();
    let body = if head
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        cli_http::dechunk(body)
    } else {
        body.to_string()
    };
    (status, response_type, body)
}

/// [`http_full`] without the response's content type.
pub fn http_bytes(addr: &str, method: &str, path: &str, ctype: &str, body: &[u8]) -> (u16, String) {
    let (status, _, body) = http_full(addr, method, path, ctype, body);
    (status, body)
}

/// One request with a JSON body: status and body text.
pub fn http_text(addr: &str, method: &str, path: &str, body: &str) -> (u16, String) {
    http_bytes(addr, method, path, "application/json", body.as_bytes())
}

/// [`http_text`] with the body parsed as JSON (`Null` when it is not).
pub fn http(addr: &str, method: &str, path: &str, body: &str) -> (u16, Value) {
    let (status, text) = http_text(addr, method, path, body);
    (status, serde_json::from_str(&text).unwrap_or(Value::Null))
}

/// Polls `GET /calibrations/{id}` until the job has ended (succeeded,
/// failed or cancelled); panics after `timeout`.
pub fn wait_final(addr: &str, id: &str, timeout: Duration) -> Value {
    let t0 = Instant::now();
    loop {
        let (code, v) = http(addr, "GET", &format!("/calibrations/{id}"), "");
        assert_eq!(code, 200, "{v}");
        if matches!(
            v["status"].as_str(),
            Some("succeeded" | "failed" | "cancelled")
        ) {
            return v;
        }
        assert!(t0.elapsed() < timeout, "job {id} did not end: {v}");
        std::thread::sleep(Duration::from_millis(50));
    }
}

/// Runs `test` (a current-thread runtime, the database URL) on a fresh
/// scratch PostgreSQL database (`COLLIC_TEST_POSTGRES_URL`, default
/// 127.0.0.1:5432) and drops the database afterwards, pass or fail;
/// prints a SKIP line instead when `COLLIC_SKIP_POSTGRES=1`. A missing
/// server fails the test.
pub fn on_scratch_postgres(test: impl FnOnce(&tokio::runtime::Runtime, &str)) {
    if scratch::skip_postgres() {
        println!("SKIP: COLLIC_SKIP_POSTGRES=1");
        return;
    }
    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()
        .expect("runtime");
    let db = rt.block_on(ScratchDatabase::create()).unwrap_or_else(|e| {
        panic!(
            "PostgreSQL at {} is required (set COLLIC_SKIP_POSTGRES=1 to skip): {e}",
            scratch::admin_url()
        )
    });
    let url = db.url.clone();
    let result = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| test(&rt, &url)));
    rt.block_on(db.drop_database()).expect("drop database");
    if let Err(panic) = result {
        std::panic::resume_unwind(panic);
    }
}
