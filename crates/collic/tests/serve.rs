//! The product service end to end: `collic serve` with the real collic-fit
//! runner, a synthesised trace POSTed over HTTP, the job polled to its result.

use std::io::{BufRead, BufReader, Read, Write};
use std::net::TcpStream;
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn http(addr: &str, method: &str, path: &str, body: &str) -> (u16, String) {
    http_bytes(addr, method, path, "application/json", body.as_bytes())
}

fn http_bytes(addr: &str, method: &str, path: &str, ctype: &str, body: &[u8]) -> (u16, String) {
    let mut s = TcpStream::connect(addr).expect("connect");
    s.set_read_timeout(Some(Duration::from_secs(30))).ok();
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
    let body = resp
        .split_once("\r\n\r\n")
        .map(|x| x.1.to_string())
        .unwrap_or_default();
    // de-chunk if needed
    let body = if resp
        .to_ascii_lowercase()
        .contains("transfer-encoding: chunked")
    {
        let mut out = String::new();
        let mut rest = body.as_str();
        while let Some((len, tail)) = rest.split_once("\r\n") {
            let n = usize::from_str_radix(len.trim(), 16).unwrap_or(0);
            if n == 0 || tail.len() < n {
                break;
            }
            out.push_str(&tail[..n]);
            rest = tail[n..].trim_start_matches("\r\n");
        }
        out
    } else {
        body
    };
    (status, body)
}

#[test]
fn serve_fits_a_posted_trace_with_the_real_runner() {
    let dir = std::env::temp_dir().join(format!("collic-serve-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let trace = dir.join("t.csv");
    let st = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args([
            "synth",
            "--scenario",
            "dil-braking",
            "--controller",
            "pd",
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
        .unwrap();
    assert!(st.success());
    let mut child = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(root())
        .args(["serve", "--bind", "127.0.0.1:0", "--workers", "2", "--db"])
        .arg(dir.join("collic.db"))
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line.trim().rsplit("http://").next().unwrap().to_string();
    let (code, body) = http(&addr, "GET", "/healthz", "");
    assert_eq!(code, 200, "{body}");
    let csv_text = std::fs::read_to_string(&trace).unwrap();
    let cfg = serde_json::json!({
        "subject": "e2e", "controller": "pd", "scenario": "dil-braking", "objective": "mse", "seed": 2,
        "optimiser": {"swarm_size": 20, "generations": 20, "refine": true},
        "trace": {"format": "csv", "content": csv_text}
    });
    let (code, body) = http(&addr, "POST", "/calibrations", &cfg.to_string());
    assert_eq!(code, 202, "{body}");
    let id = serde_json::from_str::<serde_json::Value>(&body).unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();

    // The same trace as a C3D file: sled and head markers in a lab frame
    // (the platform translates 1 m ahead of the lab origin).
    let parsed = collic_fit::Trace::parse(&csv_text, "t.csv").unwrap();
    let dx = parsed.column("head_dx_platform").unwrap();
    let frames: Vec<Vec<([f32; 3], bool)>> = dx
        .values
        .iter()
        .map(|d| {
            let sled = [1000.0f32, 20.0, 300.0];
            let head = [sled[0] + 100.0 + *d as f32, sled[1], sled[2] + 650.0];
            vec![(head, true), (sled, true)]
        })
        .collect();
    let rate = 1.0 / (parsed.time[1] - parsed.time[0]);
    let c3d = collic_fit::c3d::write_c3d(&["HEAD", "SLED"], &frames, rate as f32).unwrap();
    let c3d_config = |head: &str| {
        serde_json::json!({
            "subject": "e2e-c3d", "controller": "pd", "scenario": "dil-braking", "objective": "mse",
            "seed": 2, "optimiser": {"swarm_size": 20, "generations": 20, "refine": true},
            "trace": {"format": "c3d", "head_marker": head, "platform_marker": "SLED", "axis": "x"}
        })
    };
    let multipart = |config: &serde_json::Value| {
        let mut b = Vec::new();
        b.extend_from_slice(b"--XyZ\r\nContent-Disposition: form-data; name=\"config\"\r\nContent-Type: application/json\r\n\r\n");
        b.extend_from_slice(config.to_string().as_bytes());
        b.extend_from_slice(b"\r\n--XyZ\r\nContent-Disposition: form-data; name=\"trace\"; filename=\"run.c3d\"\r\nContent-Type: application/octet-stream\r\n\r\n");
        b.extend_from_slice(&c3d);
        b.extend_from_slice(b"\r\n--XyZ--\r\n");
        b
    };
    let ctype = "multipart/form-data; boundary=XyZ";
    // A marker the file lacks is refused at submission, naming the field.
    let (code, body) = http_bytes(
        &addr,
        "POST",
        "/calibrations",
        ctype,
        &multipart(&c3d_config("NOSE")),
    );
    assert_eq!(code, 422, "{body}");
    assert!(
        body.contains("trace/head_marker") && body.contains("HEAD, SLED"),
        "{body}"
    );
    let (code, body) = http_bytes(
        &addr,
        "POST",
        "/calibrations",
        ctype,
        &multipart(&c3d_config("HEAD")),
    );
    assert_eq!(code, 202, "{body}");
    let c3d_id = serde_json::from_str::<serde_json::Value>(&body).unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();

    // An inline scenario (the built-in one, sent as an object) with a small budget.
    let inline = serde_json::to_value(
        collic_control::Scenario::builtin("dil-braking", &Default::default()).unwrap(),
    )
    .unwrap();
    let mut bad_inline = inline.clone();
    bad_inline["duration"] = serde_json::json!(-1.0);
    let inline_cfg = |sc: &serde_json::Value| {
        serde_json::json!({
            "subject": "e2e-inline", "controller": "pd", "scenario": sc, "objective": "mse", "seed": 3,
            "optimiser": {"swarm_size": 6, "generations": 2, "refine": false},
            "trace": {"format": "csv", "content": csv_text}
        })
    };
    let (code, body) = http(
        &addr,
        "POST",
        "/calibrations",
        &inline_cfg(&bad_inline).to_string(),
    );
    assert_eq!(code, 422, "{body}");
    assert!(body.contains("scenario/duration"), "{body}");
    let (code, body) = http(
        &addr,
        "POST",
        "/calibrations",
        &inline_cfg(&inline).to_string(),
    );
    assert_eq!(code, 202, "{body}");
    let inline_id = serde_json::from_str::<serde_json::Value>(&body).unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string();

    // a bad request is a 4xx problem, not a 500
    let (code, body) = http(
        &addr,
        "POST",
        "/calibrations",
        r#"{"subject":"x","controller":"nope"}"#,
    );
    assert!((400..500).contains(&code), "{code} {body}");
    let wait = |id: &str| {
        let t0 = Instant::now();
        loop {
            let (_, b) = http(&addr, "GET", &format!("/calibrations/{id}"), "");
            let j: serde_json::Value = serde_json::from_str(&b).unwrap_or_default();
            let s = j["status"].as_str().unwrap_or("").to_string();
            if s != "queued" && s != "running" {
                break j;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(400),
                "job did not finish: {j}"
            );
            std::thread::sleep(Duration::from_millis(500));
        }
    };
    let job = wait(&id);
    let c3d_job = wait(&c3d_id);
    let inline_job = wait(&inline_id);
    let _ = child.kill();
    let _ = child.wait();
    std::fs::remove_dir_all(&dir).ok();
    for job in [&job, &c3d_job] {
        assert_eq!(job["status"], "succeeded", "{job}");
        let p = &job["result"]["parameters"];
        for (k, truth) in [("k_p", 0.36), ("k_d", 0.103), ("tau", 0.158)] {
            let v = p[k].as_f64().unwrap();
            assert!(
                (v - truth).abs() / truth < 0.05,
                "{k} = {v}, truth {truth}: {job}"
            );
        }
    }
    assert_eq!(inline_job["status"], "succeeded", "{inline_job}");
    assert!(inline_job["result"]["cost"].as_f64().unwrap().is_finite());
    assert_eq!(job["result"]["model_id"], "hyoid-1.2");
}
