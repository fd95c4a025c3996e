//! Throughput of `collic worker` processes on PostgreSQL: 1 vs 2 (or more)
//! workers, the real FitRunner, an API started with `--workers 0`.
//!
//! ```sh
//! cargo build --release -p collic
//! cargo run --release -p collic --example bench_workers -- \
//!     [--bin target/release/collic] [--jobs 8] [--workers 1,2] [--generations 10]
//! ```
//!
//! Each round submits `--jobs` calibrations (DiL braking, PD, swarm 8, no
//! refinement) to a fresh PostgreSQL database (`COLLIC_TEST_POSTGRES_URL`,
//! default 127.0.0.1:5432), starts N single-threaded worker processes, and
//! times the wall clock from their start until every job is final. Prints
//! jobs per minute per round and the ratio to the first round.

#[path = "../src/http.rs"]
mod http;

use std::io::{BufRead, BufReader};
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use collic_store::scratch::ScratchDatabase;
use collic_store::{JobStatus, Store};

struct Proc(Child);

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

fn http_post(addr: &str, path: &str, body: &str) -> anyhow::Result<(u16, String)> {
    http::request(addr, "POST", path, body)
}

fn arg(args: &[String], name: &str) -> Option<String> {
    args.iter()
        .position(|a| a == name)
        .and_then(|i| args.get(i + 1).cloned())
}

fn main() -> anyhow::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let bin = PathBuf::from(arg(&args, "--bin").unwrap_or_else(|| "target/release/collic".into()));
    anyhow::ensure!(
        bin.exists(),
        "--bin {}: no such file (build it first)",
        bin.display()
    );
    let jobs: usize = arg(&args, "--jobs").unwrap_or_else(|| "8".into()).parse()?;
    let generations: u64 = arg(&args, "--generations")
        .unwrap_or_else(|| "10".into())
        .parse()?;
    let rounds: Vec<usize> = arg(&args, "--workers")
        .unwrap_or_else(|| "1,2".into())
        .split(',')
        .map(|w| w.trim().parse())
        .collect::<Result<_, _>>()?;

    let rt = tokio::runtime::Builder::new_current_thread()
        .enable_all()
        .build()?;
    let db = rt.block_on(ScratchDatabase::create())?;
    let result = run(&rt, &bin, &db.url, jobs, generations, &rounds);
    rt.block_on(db.drop_database())?;
    result
}

fn run(
    rt: &tokio::runtime::Runtime,
    bin: &PathBuf,
    url: &str,
    jobs: usize,
    generations: u64,
    rounds: &[usize],
) -> anyhow::Result<()> {
    let dir = tempfile::tempdir()?;
    let trace = dir.path().join("t.csv");
    let st = Command::new(bin)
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
        .status()?;
    anyhow::ensure!(st.success(), "collic synth failed");
    let trace = std::fs::read_to_string(&trace)?;
    let mut api = Command::new(bin)
        .args([
            "serve",
            "--bind",
            "127.0.0.1:0",
            "--workers",
            "0",
            "--db",
            url,
        ])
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
    let store = rt.block_on(Store::connect(url))?;
    let mut first_rate = None;
    for (round, &n) in rounds.iter().enumerate() {
        for i in 0..jobs {
            let body = serde_json::json!({
                "subject": format!("bench{round}-{i}"), "controller": "pd", "scenario": "dil-braking",
                "objective": "mse", "seed": i,
                "optimiser": {"swarm_size": 8, "generations": generations, "refine": false},
                "trace": {"format": "csv", "content": trace}
            });
            let (code, text) = http_post(&addr, "/calibrations", &body.to_string())?;
            anyhow::ensure!(code == 202, "submit: {code} {text}");
        }
        let t0 = Instant::now();
        let workers: Vec<Proc> = (0..n)
            .map(|_| {
                Command::new(bin)
                    .args(["worker", "--workers", "1", "--db", url])
                    .stdout(Stdio::null())
                    .stderr(Stdio::null())
                    .spawn()
                    .map(Proc)
            })
            .collect::<Result<_, _>>()?;
        loop {
            let counts = rt.block_on(store.job_counts())?;
            let open: i64 = counts
                .iter()
                .filter(|(s, _)| matches!(s, JobStatus::Queued | JobStatus::Running))
                .map(|c| c.1)
                .sum();
            if open == 0 {
                break;
            }
            anyhow::ensure!(
                t0.elapsed() < Duration::from_secs(1800),
                "round {round} timed out"
            );
            std::thread::sleep(Duration::from_millis(50));
        }
        let secs = t0.elapsed().as_secs_f64();
        drop(workers);
        let rate = jobs as f64 / secs * 60.0;
        let ratio = rate / *first_rate.get_or_insert(rate);
        println!(
            "{n} worker(s): {jobs} jobs in {secs:.1} s = {rate:.1} jobs/min (x{ratio:.2} vs first round)"
        );
    }
    let counts = rt.block_on(store.job_counts())?;
    println!("final job counts: {counts:?}");
    rt.block_on(store.close());
    Ok(())
}
