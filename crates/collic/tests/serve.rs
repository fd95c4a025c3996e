//! The product service end to end: `collic serve` with the real collic-fit
//! runner, a synthesised trace POSTed over HTTP, the job polled to its result.

mod support;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use support::{addr_of, http_bytes, http_full, http_text, root, wait_final, Proc};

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
    let mut child = Proc(
        Command::new(env!("CARGO_BIN_EXE_collic"))
            .current_dir(root())
            .args(["serve", "--bind", "127.0.0.1:0", "--workers", "2", "--db"])
            .arg(dir.join("collic.db"))
            .stdout(Stdio::piped())
            .stderr(Stdio::null())
            .spawn()
            .unwrap(),
    );
    let mut line = String::new();
    BufReader::new(child.0.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = addr_of(&line);
    let (code, body) = http_text(&addr, "GET", "/healthz", "");
    assert_eq!(code, 200, "{body}");
    let csv_text = std::fs::read_to_string(&trace).unwrap();
    let cfg = serde_json::json!({
        "subject": "e2e", "controller": "pd", "scenario": "dil-braking", "objective": "mse", "seed": 2,
        "optimiser": {"swarm_size": 20, "generations": 20, "refine": true},
        "trace": {"format": "csv", "content": csv_text}
    });
    let (code, body) = http_text(&addr, "POST", "/calibrations", &cfg.to_string());
    assert_eq!(code, 202, "{body}");
    let id = job_id(&body);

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
    let c3d_id = job_id(&body);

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
    let (code, body) = http_text(
        &addr,
        "POST",
        "/calibrations",
        &inline_cfg(&bad_inline).to_string(),
    );
    assert_eq!(code, 422, "{body}");
    assert!(body.contains("scenario/duration"), "{body}");
    let (code, body) = http_text(
        &addr,
        "POST",
        "/calibrations",
        &inline_cfg(&inline).to_string(),
    );
    assert_eq!(code, 202, "{body}");
    let inline_id = job_id(&body);

    // a bad request is a 4xx problem, not a 500
    let (code, body) = http_text(
        &addr,
        "POST",
        "/calibrations",
        r#"{"subject":"x","controller":"nope"}"#,
    );
    assert!((400..500).contains(&code), "{code} {body}");
    let wait = |id: &str| wait_final(&addr, id, Duration::from_secs(400));
    let job = wait(&id);
    let c3d_job = wait(&c3d_id);
    let inline_job = wait(&inline_id);
    drop(child);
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

// ------------------------------------------------------------------ issue 14

/// `collic <args>` run in `dir`; panics with its stderr on failure.
fn collic_in(dir: &std::path::Path, args: &[&str]) -> String {
    let out = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(dir)
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "collic {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

/// A fresh, empty folder (nothing of the repository in it).
fn empty_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("collic-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// `collic serve` started in `dir`; returns the child and its address. Its
/// stderr goes to `dir/serve.log`.
fn serve_in(dir: &std::path::Path) -> (Proc, String) {
    let log = std::fs::File::create(dir.join("serve.log")).unwrap();
    let mut child = Command::new(env!("CARGO_BIN_EXE_collic"))
        .current_dir(dir)
        .env_remove("COLLIC_MODELS")
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--workers",
            "1",
            "--db",
            "collic.db",
        ])
        .stdout(Stdio::piped())
        .stderr(log)
        .spawn()
        .unwrap();
    let mut line = String::new();
    BufReader::new(child.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    (Proc(child), addr_of(&line))
}

/// The demo trace of `collic demo` (DiL braking, PD Table 1, 0.5 mm noise).
fn demo_trace(dir: &std::path::Path) -> String {
    collic_in(
        dir,
        &[
            "synth",
            "--scenario",
            "dil-braking",
            "--controller",
            "pd",
            "--set",
            "k_p=0.448",
            "--set",
            "k_d=0.05",
            "--set",
            "tau=0.1032",
            "--noise-std",
            "0.5",
            "--seed",
            "7",
            "-o",
            "demo-trace.csv",
        ],
    );
    std::fs::read_to_string(dir.join("demo-trace.csv")).unwrap()
}

fn multipart(parts: &[(&str, Option<&str>, &str, &[u8])]) -> Vec<u8> {
    let mut b = Vec::new();
    for (name, file, ctype, data) in parts {
        b.extend_from_slice(b"--XyZ\r\nContent-Disposition: form-data; name=\"");
        b.extend_from_slice(name.as_bytes());
        b.push(b'"');
        if let Some(f) = file {
            b.extend_from_slice(format!("; filename=\"{f}\"").as_bytes());
        }
        b.extend_from_slice(format!("\r\nContent-Type: {ctype}\r\n\r\n").as_bytes());
        b.extend_from_slice(data);
        b.extend_from_slice(b"\r\n");
    }
    b.extend_from_slice(b"--XyZ--\r\n");
    b
}

const MULTIPART: &str = "multipart/form-data; boundary=XyZ";

/// The job `id` once it has ended (at most 600 s).
fn wait_done(addr: &str, id: &str) -> serde_json::Value {
    wait_final(addr, id, Duration::from_secs(600))
}

fn job_id(body: &str) -> String {
    serde_json::from_str::<serde_json::Value>(body).unwrap()["id"]
        .as_str()
        .unwrap()
        .to_string()
}

/// Sets `pointer` (`/a/b`) in a JSON object; `null` removes the key.
fn with(mut v: serde_json::Value, pointer: &str, new: serde_json::Value) -> serde_json::Value {
    let (parent, key) = pointer.rsplit_once('/').unwrap();
    let target = if parent.is_empty() {
        &mut v
    } else {
        v.pointer_mut(parent).unwrap()
    };
    let m = target.as_object_mut().unwrap();
    if new.is_null() {
        m.remove(key);
    } else {
        m.insert(key.to_string(), new);
    }
    v
}

/// One bad request: name, path, content type, body, expected status, the
/// field the problem must name.
type Case = (
    &'static str,
    &'static str,
    &'static str,
    Vec<u8>,
    u16,
    Option<&'static str>,
);

/// Every request a worker would reject is a 422 at submission naming the
/// field (the issue's misspelt `optimizer` / `controler`, a trace without the
/// scenario's channel, time 1e308, ...), every bad request a 4xx
/// problem+json, never a 5xx; the server, started in an empty folder, logs
/// what it serves, stays healthy, calibrates the demo trace and simulates
/// exactly what `collic simulate` does.
#[test]
fn serve_from_an_empty_folder_rejects_bad_requests_and_calibrates_the_demo_trace() {
    use serde_json::{json, Value};
    let dir = empty_dir("empty-serve");
    let csv = demo_trace(&dir);
    let (server, addr) = serve_in(&dir);
    let good = json!({
        "subject": "demo", "controller": "pd", "scenario": "dil-braking", "seed": 4,
        "optimiser": {"swarm_size": 4, "generations": 2, "refine_iterations": 2},
        "trace": {"format": "csv", "content": csv},
    });
    let with_csv = |text: &str| with(good.clone(), "/trace/content", json!(text));
    let cfg_no_trace = with(good.clone(), "/trace", Value::Null);
    let c3d_cfg = with(
        good.clone(),
        "/trace",
        json!({"format": "c3d", "head_marker": "HEAD", "platform_marker": "SLED", "axis": "x"}),
    );
    let inline = serde_json::to_value(
        collic_control::Scenario::builtin("dil-braking", &Default::default()).unwrap(),
    )
    .unwrap();
    let too_long = with(inline.clone(), "/duration", json!(100.0));
    let negative = with(inline.clone(), "/duration", json!(-1.0));
    let cfg_text = |v: &Value| v.to_string().into_bytes();
    let plain_cfg = cfg_text(&cfg_no_trace);
    let csv_part: (&str, Option<&str>, &str, &[u8]) =
        ("trace", Some("t.csv"), "text/csv", csv.as_bytes());
    let latin1: &[u8] = b"time_s,head_dx_platform_mm\n0,0\n1,\xff\n3,1\n";
    let pelvis = "time_s,pelvis_rot_deg\n0,0\n1,1\n2,2\n3,3\n";
    let sim = json!({"controller": "pd", "scenario": "dil-braking", "parameters": {"k_p": 0.448}});
    // (name, path, content type, body, status, field the problem must name)
    let mut cases: Vec<Case> = vec![];
    let mut json_case = |name: &'static str, v: Value, status: u16, field: Option<&'static str>| {
        cases.push((
            name,
            "/calibrations",
            "application/json",
            cfg_text(&v),
            status,
            field,
        ));
    };
    // the issue's four 202-then-fail requests
    json_case(
        "misspelt optimizer",
        with(good.clone(), "/optimizer", json!({"swarm_size": 4})),
        422,
        Some("optimizer"),
    );
    json_case(
        "misspelt controler",
        with(good.clone(), "/controler", json!("pd")),
        422,
        Some("controler"),
    );
    json_case(
        "trace without the scenario's channel",
        with_csv(pelvis),
        422,
        Some("trace"),
    );
    json_case(
        "trace time 1e308",
        with_csv("time_s,head_dx_platform_mm\n0,0\n0.1,1\n1e308,2\n"),
        422,
        Some("trace"),
    );
    // unknown fields at every depth
    json_case(
        "unknown top-level field",
        with(good.clone(), "/foo", json!(1)),
        422,
        Some("foo"),
    );
    json_case(
        "window in milliseconds",
        with(
            good.clone(),
            "/window",
            json!({"start_ms": 1200, "end_ms": 2200}),
        ),
        422,
        Some("window/"),
    );
    json_case(
        "unknown optimiser field",
        with(good.clone(), "/optimiser/swarm", json!(4)),
        422,
        Some("optimiser/swarm"),
    );
    json_case(
        "unknown trace field",
        with(good.clone(), "/trace/fromat", json!("csv")),
        422,
        Some("trace/fromat"),
    );
    json_case(
        "unknown objective field",
        with(good.clone(), "/objective", json!({"kind": "mse", "p": 2})),
        422,
        Some("objective"),
    );
    // names
    json_case(
        "unknown controller",
        with(good.clone(), "/controller", json!("lqr")),
        422,
        Some("controller"),
    );
    json_case(
        "missing controller",
        with(good.clone(), "/controller", Value::Null),
        422,
        None,
    );
    json_case(
        "unknown model",
        with(good.clone(), "/model", json!("hyoid-9")),
        422,
        Some("model"),
    );
    json_case(
        "unknown scenario",
        with(good.clone(), "/scenario", json!("moon")),
        422,
        Some("scenario"),
    );
    json_case(
        "bad built-in scenario parameter",
        with(good.clone(), "/scenario", json!("jari-rear-3.6g:seat=3")),
        422,
        Some("scenario"),
    );
    json_case(
        "scenario as a number",
        with(good.clone(), "/scenario", json!(3)),
        422,
        Some("scenario"),
    );
    json_case(
        "inline scenario over the cap",
        with(good.clone(), "/scenario", too_long),
        422,
        Some("scenario/duration"),
    );
    json_case(
        "inline scenario negative duration",
        with(good.clone(), "/scenario", negative),
        422,
        Some("scenario/duration"),
    );
    json_case(
        "unknown objective",
        with(good.clone(), "/objective", json!("mae")),
        422,
        Some("objective"),
    );
    // bounds, free, fixed
    json_case(
        "inverted bounds",
        with(good.clone(), "/bounds", json!({"k_p": [1.0, 0.2]})),
        422,
        Some("bounds/k_p"),
    );
    json_case(
        "NaN bound as string",
        with(good.clone(), "/bounds", json!({"k_p": ["NaN", 1.0]})),
        422,
        Some("bounds/k_p/0"),
    );
    json_case(
        "three bounds",
        with(good.clone(), "/bounds", json!({"k_p": [0.0, 0.5, 1.0]})),
        422,
        Some("bounds/k_p"),
    );
    json_case(
        "bound of unknown parameter",
        with(good.clone(), "/bounds", json!({"k_i": [0.0, 1.0]})),
        422,
        Some("bounds/k_i"),
    );
    json_case(
        "bounds beyond the schema",
        with(good.clone(), "/bounds", json!({"k_p": [0.0, 50.0]})),
        422,
        Some("bounds/k_p"),
    );
    json_case(
        "unknown free parameter",
        with(good.clone(), "/free", json!(["k_q"])),
        422,
        Some("free"),
    );
    json_case(
        "fixed and free",
        with(good.clone(), "/fixed", json!({"k_p": 0.4})),
        422,
        Some("fixed/k_p"),
    );
    json_case(
        "fixed value as text",
        with(good.clone(), "/fixed", json!({"k_p": "high"})),
        422,
        Some("fixed/k_p"),
    );
    // window
    json_case(
        "window outside the trace",
        with(
            good.clone(),
            "/window",
            json!({"start_s": 1.2, "end_s": 10.0}),
        ),
        422,
        Some("window"),
    );
    json_case(
        "window end before start",
        with(
            good.clone(),
            "/window",
            json!({"start_s": 2.0, "end_s": 1.0}),
        ),
        422,
        Some("window/end_s"),
    );
    json_case(
        "window negative start",
        with(
            good.clone(),
            "/window",
            json!({"start_s": -1.0, "end_s": 1.0}),
        ),
        422,
        Some("window/start_s"),
    );
    json_case(
        "window at 1e308 s",
        with(
            good.clone(),
            "/window",
            json!({"start_s": 1.0, "end_s": 1e308}),
        ),
        422,
        Some("window/end_s"),
    );
    json_case(
        "window step zero",
        with(
            good.clone(),
            "/window",
            json!({"start_s": 1.2, "end_s": 2.2, "step_s": 0.0}),
        ),
        422,
        Some("window/step_s"),
    );
    // optimiser and seed
    json_case(
        "swarm over cap",
        with(good.clone(), "/optimiser/swarm_size", json!(100000)),
        422,
        Some("optimiser/swarm_size"),
    );
    json_case(
        "swarm zero",
        with(good.clone(), "/optimiser/swarm_size", json!(0)),
        422,
        Some("optimiser/swarm_size"),
    );
    json_case(
        "zero generations",
        with(good.clone(), "/optimiser/generations", json!(0)),
        422,
        Some("optimiser/generations"),
    );
    json_case(
        "generations over cap",
        with(good.clone(), "/optimiser/generations", json!(5000)),
        422,
        Some("optimiser/generations"),
    );
    json_case(
        "step above 20 ms",
        with(good.clone(), "/optimiser/dt", json!(0.5)),
        422,
        Some("optimiser/dt"),
    );
    json_case(
        "negative seed",
        with(good.clone(), "/seed", json!(-1)),
        422,
        Some("seed"),
    );
    json_case(
        "seed as text",
        with(good.clone(), "/seed", json!("one")),
        422,
        Some("seed"),
    );
    json_case(
        "co-contraction floor 2",
        with(good.clone(), "/min_stim", json!(2.0)),
        422,
        Some("min_stim"),
    );
    // channels and weights
    json_case(
        "unknown channel",
        with(good.clone(), "/channels", json!(["head_y_m"])),
        422,
        Some("channels"),
    );
    json_case(
        "weights mismatch",
        with(
            with(good.clone(), "/channels", json!(["head_dx_platform_mm"])),
            "/weights",
            json!([1.0, 2.0]),
        ),
        422,
        Some("weights"),
    );
    json_case(
        "negative weight",
        with(
            with(good.clone(), "/channels", json!(["head_dx_platform_mm"])),
            "/weights",
            json!([-1.0]),
        ),
        422,
        Some("weights/0"),
    );
    json_case(
        "weights without channels",
        with(good.clone(), "/weights", json!([1.0])),
        422,
        Some("weights"),
    );
    json_case(
        "several traces",
        with(good.clone(), "/traces", json!([{}])),
        422,
        None,
    );
    // the trace's content, parsed as the worker parses it
    json_case(
        "trace value 1e300",
        with_csv("time_s,head_dx_platform_mm\n0,0\n1,1e300\n3,2\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV with NaN",
        with_csv("time_s,head_dx_platform_mm\n0,0\n1,NaN\n3,0\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV with inf",
        with_csv("time_s,head_dx_platform_mm\n0,0\n1,inf\n3,0\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV without header",
        with_csv("0,0\n1,1\n3,2\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV unknown unit",
        with_csv("time_s,head_dx_platform_furlongs\n0,0\n1,1\n3,2\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV ragged rows",
        with_csv("time_s,head_dx_platform_mm\n0,0\n1\n3,2\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV time going back",
        with_csv("time_s,head_dx_platform_mm\n0,0\n2,0\n1,0\n"),
        422,
        Some("trace"),
    );
    json_case(
        "CSV text in a number",
        with_csv("time_s,head_dx_platform_mm\n0,zero\n1,0\n3,0\n"),
        422,
        Some("trace"),
    );
    json_case("CSV empty", with_csv(""), 422, Some("trace"));
    json_case(
        "CSV header only",
        with_csv("time_s,head_dx_platform_mm\n"),
        422,
        Some("trace"),
    );
    json_case(
        "trace shorter than the window",
        with_csv("time_s,head_dx_platform_mm\n0,0\n0.5,1\n1,2\n"),
        422,
        Some("window"),
    );
    json_case(
        "marker fields on a CSV trace",
        with(good.clone(), "/trace/head_marker", json!("HEAD")),
        422,
        Some("trace/format"),
    );
    // the envelope
    json_case(
        "missing subject",
        with(good.clone(), "/subject", Value::Null),
        422,
        Some("subject"),
    );
    json_case(
        "subject with spaces",
        with(good.clone(), "/subject", json!("a b")),
        422,
        Some("subject"),
    );
    json_case("JSON array body", json!([]), 422, None);
    json_case("missing trace", cfg_no_trace.clone(), 422, Some("trace"));
    json_case(
        "trace content not text",
        with(good.clone(), "/trace/content", json!(5)),
        422,
        Some("trace/content"),
    );
    json_case(
        "C3D in a JSON body",
        with(good.clone(), "/trace/format", json!("c3d")),
        422,
        Some("trace/format"),
    );
    cases.push((
        "malformed JSON",
        "/calibrations",
        "application/json",
        b"{\"subject\": ".to_vec(),
        400,
        None,
    ));
    cases.push((
        "text/plain body",
        "/calibrations",
        "text/plain",
        b"hello".to_vec(),
        415,
        None,
    ));
    // every form of the multipart body
    let mp = |parts: &[(&str, Option<&str>, &str, &[u8])]| multipart(parts);
    let misspelt = cfg_text(&with(cfg_no_trace.clone(), "/optimizer", json!({})));
    let c3d_text = cfg_text(&c3d_cfg);
    let c3d_no_marker = cfg_text(&with(c3d_cfg.clone(), "/trace/head_marker", Value::Null));
    let mut c3d_header = vec![0u8; 1024];
    c3d_header[0] = 2;
    c3d_header[1] = 0x50;
    let mut mp_case =
        |name: &'static str, body: Vec<u8>, status: u16, field: Option<&'static str>| {
            cases.push((name, "/calibrations", MULTIPART, body, status, field));
        };
    mp_case(
        "multipart misspelt optimizer",
        mp(&[("config", None, "application/json", &misspelt), csv_part]),
        422,
        Some("optimizer"),
    );
    mp_case(
        "multipart trace without the channel",
        mp(&[
            ("config", None, "application/json", &plain_cfg),
            ("trace", Some("t.csv"), "text/csv", pelvis.as_bytes()),
        ]),
        422,
        Some("trace"),
    );
    mp_case(
        "multipart CSV not UTF-8",
        mp(&[
            ("config", None, "application/json", &plain_cfg),
            ("trace", Some("t.csv"), "text/csv", latin1),
        ]),
        422,
        Some("trace"),
    );
    mp_case(
        "multipart without trace",
        mp(&[("config", None, "application/json", &plain_cfg)]),
        400,
        None,
    );
    mp_case("multipart without config", mp(&[csv_part]), 400, None);
    mp_case(
        "multipart config not JSON",
        mp(&[("config", None, "application/json", b"{oops"), csv_part]),
        400,
        None,
    );
    mp_case(
        "multipart unknown part",
        mp(&[("extra", None, "text/plain", b"x")]),
        400,
        None,
    );
    mp_case(
        "multipart C3D garbage",
        mp(&[
            ("config", None, "application/json", &c3d_text),
            (
                "trace",
                Some("t.c3d"),
                "application/octet-stream",
                b"not a c3d file",
            ),
        ]),
        422,
        Some("trace"),
    );
    mp_case(
        "multipart C3D without head marker",
        mp(&[
            ("config", None, "application/json", &c3d_no_marker),
            (
                "trace",
                Some("t.c3d"),
                "application/octet-stream",
                &c3d_header,
            ),
        ]),
        422,
        Some("trace/head_marker"),
    );
    mp_case(
        "multipart C3D not declared",
        mp(&[
            ("config", None, "application/json", &plain_cfg),
            (
                "trace",
                Some("t.c3d"),
                "application/octet-stream",
                &c3d_header,
            ),
        ]),
        422,
        Some("trace/format"),
    );
    cases.push((
        "multipart broken framing",
        "/calibrations",
        "multipart/form-data; boundary=xyz",
        b"--xyz\r\nnonsense".to_vec(),
        400,
        None,
    ));
    // simulations
    let mut sim_case = |name: &'static str, v: Value, status: u16, field: Option<&'static str>| {
        cases.push((
            name,
            "/simulations",
            "application/json",
            cfg_text(&v),
            status,
            field,
        ));
    };
    sim_case(
        "simulation unknown controller",
        with(sim.clone(), "/controller", json!("lqr")),
        422,
        Some("controller"),
    );
    sim_case(
        "simulation negative duration",
        with(sim.clone(), "/duration_s", json!(-1.0)),
        422,
        Some("duration_s"),
    );
    sim_case(
        "simulation over the duration cap",
        with(sim.clone(), "/duration_s", json!(100.0)),
        422,
        Some("duration_s"),
    );
    sim_case(
        "simulation misspelt parameters",
        with(sim.clone(), "/params", json!({})),
        422,
        Some("params"),
    );
    sim_case(
        "simulation unknown parameter",
        with(sim.clone(), "/parameters", json!({"k_q": 1.0})),
        422,
        Some("parameters"),
    );
    sim_case(
        "simulation unknown scenario",
        with(sim.clone(), "/scenario", json!("moon")),
        422,
        Some("scenario"),
    );
    sim_case(
        "simulation unknown model",
        with(sim.clone(), "/model", json!("nope")),
        422,
        Some("model"),
    );
    cases.push((
        "simulation malformed JSON",
        "/simulations",
        "application/json",
        b"{,}".to_vec(),
        400,
        None,
    ));
    assert!(cases.len() >= 50, "{} cases", cases.len());

    let mut failures = vec![];
    for (name, path, ctype, body, status, field) in &cases {
        let (code, rtype, text) = http_full(&addr, "POST", path, ctype, body);
        assert!(code < 500, "{name}: 5xx {text}");
        let p: Value = serde_json::from_str(&text).unwrap_or_default();
        let named = p["errors"]
            .as_array()
            .map(|e| {
                e.iter()
                    .filter_map(|f| f["field"].as_str())
                    .collect::<Vec<_>>()
            })
            .unwrap_or_default();
        let ok = code == *status
            && rtype.starts_with("application/problem+json")
            && p["status"] == code
            && p["detail"].is_string()
            && (code != 422 || p["field"].is_string())
            && field.is_none_or(|f| named.iter().any(|n| n.starts_with(f)))
            && !text.contains("/tmp/");
        if !ok {
            failures.push(format!("{name}: {code} {rtype} {text}"));
        }
    }
    assert!(
        failures.is_empty(),
        "{} of {} cases:\n{}",
        failures.len(),
        cases.len(),
        failures.join("\n")
    );
    let (code, body) = http_text(&addr, "GET", "/healthz", "");
    assert_eq!(code, 200, "{body}");
    let (_, metrics) = http_text(&addr, "GET", "/metrics", "");
    assert!(
        !metrics.contains("status=\"5"),
        "a 5xx was recorded:\n{metrics}"
    );

    // Nothing was queued by the bad requests; the demo trace calibrates.
    let (_, list) = http_text(&addr, "GET", "/calibrations", "");
    assert_eq!(
        serde_json::from_str::<Value>(&list).unwrap()["total"],
        0,
        "{list}"
    );
    let (code, body) = http_text(&addr, "POST", "/calibrations", &good.to_string());
    assert_eq!(code, 202, "{body}");
    let job = wait_done(&addr, &job_id(&body));
    assert_eq!(job["status"], "succeeded", "{job}");
    assert_eq!(job["result"]["model_id"], "hyoid-1.2");

    // A job that fails on its trace in the worker (queued straight into the
    // store, as by an older server that did not check it): its error names
    // the trace, never a server path.
    let bad_job = tokio::runtime::Runtime::new().unwrap().block_on(async {
        let store = collic_store::Store::open(&dir.join("collic.db"))
            .await
            .unwrap();
        let submitted = store
            .submit_job(collic_store::NewJob {
                subject_id: "demo".into(),
                trace: collic_store::NewTrace {
                    format: collic_store::TraceFormat::Csv,
                    filename: Some("run.csv".into()),
                    raw: pelvis.as_bytes().to_vec(),
                },
                controller: "pd".into(),
                config: with(good.clone(), "/trace", json!({"format": "csv"})),
                idempotency_key: None,
                request_sha256: None,
                max_attempts: 1,
            })
            .await
            .unwrap();
        store.close().await;
        match submitted {
            collic_store::Submitted::Created(j) | collic_store::Submitted::Existing(j) => j.id,
        }
    });
    let failed = wait_done(&addr, &bad_job);
    let error = failed["error"].to_string();
    assert_eq!(failed["status"], "failed", "{failed}");
    assert!(error.contains("trace"), "{failed}");
    let tmp = std::env::temp_dir().to_string_lossy().to_string();
    assert!(
        !failed.to_string().contains("/tmp") && !error.contains(&tmp) && !error.contains("run.csv"),
        "a server path in the error: {failed}"
    );

    // POST /simulations = `collic simulate --scenario` to 1e-9.
    let (code, body) = http_text(&addr, "POST", "/simulations", &sim.to_string());
    assert_eq!(code, 200, "{body}");
    let served: Value = serde_json::from_str(&body).unwrap();
    collic_in(
        &dir,
        &[
            "simulate",
            "--scenario",
            "dil-braking",
            "--controller",
            "pd",
            "--param",
            "k_p=0.448",
            "-o",
            "sim.json",
        ],
    );
    let cli: Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("sim.json")).unwrap()).unwrap();
    let (a, b) = (
        served["channels"].as_object().unwrap(),
        cli["channels"].as_object().unwrap(),
    );
    assert_eq!(a.keys().collect::<Vec<_>>(), b.keys().collect::<Vec<_>>());
    assert!(a.contains_key("scenario_head_dx_platform_m"));
    let mut worst = 0.0f64;
    for (k, v) in a {
        let (x, y) = (v.as_array().unwrap(), b[k].as_array().unwrap());
        assert_eq!(x.len(), y.len(), "{k}");
        for (p, q) in x.iter().zip(y) {
            worst = worst.max((p.as_f64().unwrap() - q.as_f64().unwrap()).abs());
        }
    }
    assert!(worst <= 1e-9, "largest difference {worst}");

    drop(server);
    let log = std::fs::read_to_string(dir.join("serve.log")).unwrap();
    assert!(
        log.contains("models: hyoid-1.2")
            && log.contains("scenarios: dil-braking")
            && log.contains("controllers: reflex"),
        "{log}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// One calibration, four ways in (the library's request API, `collic
/// calibrate`, a JSON body, a multipart upload), with the same seed (k_p
/// free, k_d and tau fixed, a tiny budget): the same fitted parameters to
/// the bit.
#[test]
fn the_same_request_fits_the_same_through_library_cli_json_and_multipart() {
    use collic_fit::request::{CalibrationRequest, Models, RequestLimits};
    use serde_json::json;
    let dir = empty_dir("same-fit");
    let csv = demo_trace(&dir);
    let optimiser = json!({"swarm_size": 4, "generations": 2, "refine_iterations": 2});
    // library
    let req = CalibrationRequest::from_json(&json!({
        "controller": "pd", "scenario": "dil-braking", "seed": 5, "optimiser": optimiser, "trace": {},
        "free": ["k_p"], "fixed": {"k_d": 0.05, "tau": 0.1032},
    }))
    .unwrap();
    let models = Models::new(collic_model::library::ModelLibrary::bundled());
    let p = req
        .problem(&[Some(csv.as_bytes())], &models, &RequestLimits::default())
        .unwrap();
    let fit = collic_fit::calibrate(&p.problem, &p.options, None, None).unwrap();
    let lib: Vec<u64> = fit.fitted.iter().map(|f| f.value.to_bits()).collect();
    // command line
    collic_in(
        &dir,
        &[
            "calibrate",
            "--scenario",
            "dil-braking",
            "--controller",
            "pd",
            "--trace",
            "demo-trace.csv",
            "--seed",
            "5",
            "--swarm",
            "4",
            "--generations",
            "2",
            "--refine-iterations",
            "2",
            "--free",
            "k_p",
            "--set",
            "k_d=0.05",
            "--set",
            "tau=0.1032",
            "--quiet",
            "-o",
            "fit.json",
        ],
    );
    let cli: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.join("fit.json")).unwrap()).unwrap();
    let bits = |names_values: Vec<(String, f64)>| -> Vec<u64> {
        fit.fitted
            .iter()
            .map(|f| {
                names_values
                    .iter()
                    .find(|(n, _)| n == &f.name)
                    .map(|(_, v)| v.to_bits())
                    .unwrap_or(0)
            })
            .collect()
    };
    let cli_fit: Vec<(String, f64)> = cli["fitted"]
        .as_array()
        .unwrap()
        .iter()
        .map(|f| {
            (
                f["name"].as_str().unwrap().to_string(),
                f["value"].as_f64().unwrap(),
            )
        })
        .collect();
    assert_eq!(bits(cli_fit), lib, "CLI vs library");
    // HTTP: JSON and multipart
    let (server, addr) = serve_in(&dir);
    let config = json!({
        "subject": "same", "controller": "pd", "scenario": "dil-braking", "seed": 5, "optimiser": optimiser,
        "free": ["k_p"], "fixed": {"k_d": 0.05, "tau": 0.1032},
    });
    let body = with(
        config.clone(),
        "/trace",
        json!({"format": "csv", "content": csv}),
    );
    let (code, b) = http_text(&addr, "POST", "/calibrations", &body.to_string());
    assert_eq!(code, 202, "{b}");
    let json_job = job_id(&b);
    let mp = multipart(&[
        (
            "config",
            None,
            "application/json",
            config.to_string().as_bytes(),
        ),
        ("trace", Some("demo-trace.csv"), "text/csv", csv.as_bytes()),
    ]);
    let (code, b) = http_bytes(&addr, "POST", "/calibrations", MULTIPART, &mp);
    assert_eq!(code, 202, "{b}");
    let mp_job = job_id(&b);
    for (how, id) in [("JSON", json_job), ("multipart", mp_job)] {
        let job = wait_done(&addr, &id);
        assert_eq!(job["status"], "succeeded", "{how}: {job}");
        let got: Vec<(String, f64)> = job["result"]["parameters"]
            .as_object()
            .unwrap()
            .iter()
            .map(|(k, v)| (k.clone(), v.as_f64().unwrap()))
            .collect();
        assert_eq!(bits(got), lib, "{how} vs library");
    }
    drop(server);
    std::fs::remove_dir_all(&dir).ok();
}

/// `collic serve` on a non-loopback address without a token warns at start
/// (with a token it does not); `--models DIR` adds its models to the bundled
/// ones, and the startup log lists them.
#[test]
fn serve_warns_on_an_open_bind_and_adds_a_models_folder() {
    let dir = empty_dir("open-bind");
    let extra = dir.join("extra");
    std::fs::create_dir_all(&extra).unwrap();
    std::fs::copy(
        root().join("models/hyoid-1.2.json"),
        extra.join("my-model.json"),
    )
    .unwrap();
    let start = |token: Option<&str>| -> String {
        let log = dir.join("serve.log");
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_collic"));
        cmd.current_dir(&dir)
            .env_remove("COLLIC_MODELS")
            .env_remove("COLLIC_TOKEN")
            .args(["serve", "--bind", "0.0.0.0:0", "--workers", "0", "--db"])
            .arg(dir.join("open.db"))
            .arg("--models")
            .arg(&extra)
            .stdout(Stdio::piped())
            .stderr(std::fs::File::create(&log).unwrap());
        if let Some(t) = token {
            cmd.args(["--token", t]);
        }
        let mut child = cmd.spawn().unwrap();
        let mut line = String::new();
        BufReader::new(child.stdout.take().unwrap())
            .read_line(&mut line)
            .unwrap();
        assert!(line.contains("listening"), "{line}");
        // the warning follows the listening line: give it a moment
        let t0 = Instant::now();
        let mut text = String::new();
        while t0.elapsed() < Duration::from_secs(5) {
            text = std::fs::read_to_string(&log).unwrap_or_default();
            if text.contains("database ") {
                break;
            }
            std::thread::sleep(Duration::from_millis(50));
        }
        let _ = child.kill();
        let _ = child.wait();
        text
    };
    let open = start(None);
    assert!(
        open.contains("WARNING") && open.contains("without a token"),
        "{open}"
    );
    assert!(
        open.contains("models: hyoid-1.2") && open.contains("my-model"),
        "{open}"
    );
    let closed = start(Some("s3cret"));
    assert!(!closed.contains("WARNING"), "{closed}");
    std::fs::remove_dir_all(&dir).ok();
}

/// The first run file of `$COLLIC_SHARED/data/nbdl-8g-frontal` (default
/// `../shared`): its file name and bytes; `None` when the folder is absent.
fn first_nbdl_run() -> Option<(String, Vec<u8>)> {
    let shared = std::env::var("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root().join("../shared"));
    let runs = collic_control::nbdl::run_files(&shared.join("data/nbdl-8g-frontal")).ok()?;
    let p = runs.first()?;
    Some((
        p.file_name()?.to_string_lossy().into_owned(),
        std::fs::read(p).ok()?,
    ))
}

/// Issue 13 over HTTP: an NBDL run file uploaded as the trace of `POST
/// /calibrations` with scenario `nbdl-frontal` is fitted by the real runner
/// with the scenario built from the file itself (T1 input, head references),
/// on the NBDL model variant, to the bit of the library fit of the same
/// request; a broken run file (a NaN, a missing column) is a 422
/// problem+json naming `trace/<column>` and stores nothing.
#[test]
fn serve_fits_an_uploaded_nbdl_run_file_and_refuses_a_broken_one() {
    use collic_fit::request::{CalibrationRequest, Models, RequestLimits};
    use serde_json::json;
    let Some((name, bytes)) = first_nbdl_run() else {
        println!("SKIP: no NBDL run under $COLLIC_SHARED/data/nbdl-8g-frontal");
        return;
    };
    let dir = empty_dir("nbdl-upload");
    let config = json!({
        "subject": "nbdl-upload", "controller": "pd", "scenario": "nbdl-frontal",
        "objective": "iso18571", "seed": 3,
        "optimiser": {"swarm_size": 4, "generations": 2, "refine_iterations": 2},
    });
    // The library fit of the same request (the upload is the run).
    let req =
        CalibrationRequest::from_json(&with(config.clone(), "/trace", json!({ "name": name })))
            .unwrap();
    let models = Models::new(collic_model::library::ModelLibrary::bundled());
    let p = req
        .problem(&[Some(&bytes)], &models, &RequestLimits::default())
        .unwrap();
    let fit = collic_fit::calibrate(&p.problem, &p.options, None, None).unwrap();

    let (server, addr) = serve_in(&dir);
    let post = |file: &[u8]| {
        let mp = multipart(&[
            (
                "config",
                None,
                "application/json",
                config.to_string().as_bytes(),
            ),
            ("trace", Some(name.as_str()), "text/csv", file),
        ]);
        http_full(&addr, "POST", "/calibrations", MULTIPART, &mp)
    };
    let (code, _, b) = post(&bytes);
    assert_eq!(code, 202, "{b}");
    let job = wait_done(&addr, &job_id(&b));
    assert_eq!(job["status"], "succeeded", "{job}");
    for f in &fit.fitted {
        let got = job["result"]["parameters"][&f.name]
            .as_f64()
            .unwrap_or_else(|| panic!("{} missing: {job}", f.name));
        assert_eq!(got.to_bits(), f.value.to_bits(), "{}: {job}", f.name);
    }
    assert!(
        job.to_string().contains("hyoid-1.2-nbdl"),
        "an nbdl-frontal upload runs on the NBDL model variant: {job}"
    );
    let (_, list_before) = http_text(&addr, "GET", "/calibrations", "");

    // A NaN in a data row, and a file without its head rotation column.
    let text = String::from_utf8(bytes.clone()).unwrap();
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let header: Vec<String> = lines[0].split(',').map(str::to_string).collect();
    let col = header
        .iter()
        .position(|c| *c == "head_x_rel_t1_mm")
        .unwrap();
    let mut cells: Vec<String> = lines[5].split(',').map(str::to_string).collect();
    cells[col] = "NaN".into();
    lines[5] = cells.join(",");
    let nan = lines.join("\n");
    let rot = header.iter().position(|c| *c == "head_roty_deg").unwrap();
    let no_rot: String = text
        .lines()
        .map(|l| {
            let c: Vec<&str> = l.split(',').collect();
            c.iter()
                .enumerate()
                .filter(|(i, _)| *i != rot)
                .map(|(_, v)| *v)
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect::<Vec<_>>()
        .join("\n");
    for (what, file, column) in [
        ("NaN", nan.as_bytes(), "head_x_rel_t1"),
        ("missing column", no_rot.as_bytes(), "head_roty"),
    ] {
        let (code, ctype, b) = post(file);
        assert_eq!(code, 422, "{what}: {b}");
        assert!(
            ctype.starts_with("application/problem+json"),
            "{what}: {ctype}"
        );
        assert!(
            b.contains("trace/") && b.contains(column),
            "{what}: the problem names trace/{column}: {b}"
        );
    }
    let (_, list_after) = http_text(&addr, "GET", "/calibrations", "");
    assert_eq!(list_before, list_after, "a refused upload stores nothing");
    drop(server);
    std::fs::remove_dir_all(&dir).ok();
}
