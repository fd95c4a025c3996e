//! The robustness population of issue 12 through the real service: every
//! trace written by `collic-fit`'s `robustness --traces DIR` example is
//! submitted to `POST /calibrations` of a `collic serve` (SQLite, one
//! worker), and each job's verdict and cost are compared with the library
//! run's (`robustness --json FILE`).
//!
//! ```sh
//! cargo run --release -p collic-fit --example robustness -- pd --traces /tmp/pop --json /tmp/pop/pd.json
//! cargo build --release -p collic
//! cargo run --release -p collic --example service_population -- \
//!     --traces /tmp/pop --expect /tmp/pop/pd.json [--bin target/release/collic]
//! ```

#[path = "../src/http.rs"]
mod http;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1))
        .cloned()
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let bin = PathBuf::from(arg(&args, "--bin").unwrap_or_else(|| "target/release/collic".into()));
    anyhow::ensure!(bin.exists(), "--bin {}: no such file", bin.display());
    let traces = PathBuf::from(arg(&args, "--traces").unwrap_or_else(|| "/tmp/pop".into()));
    let expect: Option<serde_json::Value> = match arg(&args, "--expect") {
        Some(p) => Some(serde_json::from_str(&std::fs::read_to_string(&p)?)?),
        None => None,
    };
    let mut files: Vec<PathBuf> = std::fs::read_dir(&traces)?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.extension().is_some_and(|x| x == "csv"))
        .collect();
    files.sort();
    anyhow::ensure!(!files.is_empty(), "no trace CSV in {}", traces.display());
    let dir = tempfile::tempdir()?;
    let db = dir.path().join("collic.db");
    let mut api = Command::new(&bin)
        .args(["serve", "--bind", "127.0.0.1:0", "--workers", "1", "--db"])
        .arg(&db)
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn()?;
    let mut lines = BufReader::new(api.stdout.take().expect("stdout")).lines();
    let line = lines.next().transpose()?.unwrap_or_default();
    let _api = Proc(api);
    let addr = line
        .trim()
        .rsplit("http://")
        .next()
        .unwrap_or("")
        .to_string();
    let (mut same, mut n) = (0, 0);
    for f in &files {
        let stem = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (controller, subject) = stem.split_once('-').unwrap_or(("pd", "0"));
        let subject: usize = subject.parse().unwrap_or(0);
        let body = serde_json::json!({
            "subject": stem, "controller": controller, "scenario": "dil-braking",
            "objective": "mse", "seed": 1,
            "trace": {"format": "csv", "content": std::fs::read_to_string(f)?},
        });
        let t0 = Instant::now();
        let (code, text) = http::request(&addr, "POST", "/calibrations", &body.to_string())?;
        anyhow::ensure!(code == 202, "submit {stem}: {code} {text}");
        let id = serde_json::from_str::<serde_json::Value>(&text)?["id"]
            .as_str()
            .unwrap_or_default()
            .to_string();
        let job = loop {
            let (code, text) = http::request(&addr, "GET", &format!("/calibrations/{id}"), "")?;
            anyhow::ensure!(code == 200, "GET {id}: {code}");
            let job: serde_json::Value = serde_json::from_str(&text)?;
            match job["status"].as_str() {
                Some("succeeded") => break job,
                Some("failed" | "cancelled") => anyhow::bail!("{stem}: {}", job["error"]),
                _ => {}
            }
            anyhow::ensure!(t0.elapsed() < Duration::from_secs(1800), "{stem} timed out");
            std::thread::sleep(Duration::from_millis(250));
        };
        let verdict = job["verdict"].as_str().unwrap_or("none").to_string();
        let cost = job["result"]["cost"].as_f64().unwrap_or(f64::NAN);
        let lib = expect.as_ref().and_then(|e| {
            e["subjects"]
                .as_array()?
                .iter()
                .find(|s| s["subject"].as_u64() == Some(subject as u64))
                .cloned()
        });
        let (lv, lc) = lib
            .as_ref()
            .map(|l| {
                (
                    l["verdict"].as_str().unwrap_or("none").to_string(),
                    l["cost"].as_f64().unwrap_or(f64::NAN),
                )
            })
            .unwrap_or(("?".into(), f64::NAN));
        n += 1;
        if lv == verdict {
            same += 1;
        }
        println!(
            "{stem}: service {verdict} cost {cost:.6e} | library {lv} cost {lc:.6e} | {} | stops {} | {:.1} s",
            if lv == verdict { "same verdict" } else { "DIFFERENT VERDICT" },
            job["stop_reasons"]
                .as_array()
                .map(|a| a
                    .iter()
                    .map(|s| format!("{} {}", s["stage"].as_str().unwrap_or(""), s["reason"].as_str().unwrap_or("")))
                    .collect::<Vec<_>>()
                    .join(", "))
                .unwrap_or_default(),
            t0.elapsed().as_secs_f64()
        );
    }
    println!("SUMMARY: {same}/{n} verdicts equal to the library run's");
    Ok(())
}
