//! Population robustness benchmark (issue 12): calibrate a whole population
//! of random subjects with the default settings and count how many reach
//! the basin of their truth (`collic bench calibrate` runs the same).
//!
//! ```text
//! cargo run --release -p collic-fit --example robustness -- [pd|reflex] [--n 30] [--only 0,5,7]
//!     [--noise 0.3] [--seed 1] [--json out.json] [--traces DIR [--traces-only]]
//! ```
//!
//! Uses the bundled model (runs from any folder). The population, the
//! traces and the success test are those of
//! [`collic_fit::calibrate::population`]. Prints one line per subject and
//! a summary (success fraction, parameter errors, simulations, CPU time,
//! verdicts); `--json` writes every result, `--traces` the trace CSVs (for
//! the same population through the service; with `--traces-only` it writes
//! them and fits nothing).

use collic_control::ControllerKind;
use collic_fit::calibrate::population::{summarise, Population, PopulationOptions};
use serde_json::json;
use std::path::PathBuf;

type Result<T> = std::result::Result<T, Box<dyn std::error::Error>>;

fn main() -> Result<()> {
    let a: Vec<String> = std::env::args().skip(1).collect();
    let flag = |name: &str| {
        a.iter()
            .position(|s| s == name)
            .and_then(|i| a.get(i + 1))
            .cloned()
    };
    let controller = a
        .first()
        .filter(|s| !s.starts_with("--"))
        .cloned()
        .unwrap_or_else(|| "pd".into());
    let kind: ControllerKind = controller.parse()?;
    let mut opts = PopulationOptions::new(kind);
    if let Some(n) = flag("--n") {
        opts.n = n.parse()?;
    }
    if let Some(v) = flag("--noise") {
        opts.noise_mm = v.parse()?;
    }
    if let Some(v) = flag("--seed") {
        opts.seed = v.parse()?;
    }
    opts.only = flag("--only")
        .map(|s| s.split(',').map(|x| x.trim().parse()).collect())
        .transpose()?;
    opts.traces = flag("--traces").map(PathBuf::from);
    let json_out = flag("--json").map(PathBuf::from);
    let (noise, seed) = (opts.noise_mm, opts.seed);

    let pop = Population::new(opts)?;
    if a.iter().any(|s| s == "--traces-only") {
        // Write the selected subjects' traces (to --traces) without fitting
        // them, e.g. for `collic`'s `service_population` example.
        if flag("--traces").is_none() {
            return Err("--traces-only needs --traces DIR".into());
        }
        for i in pop.selected() {
            pop.problem(i)?;
        }
        return Ok(());
    }
    println!("{}", pop.header());
    let rows = pop.run(|r| println!("{}", r.line()))?;
    if rows.is_empty() {
        return Err("no subject selected".into());
    }
    for l in summarise(kind, &rows).lines() {
        println!("{l}");
    }
    if let Some(p) = json_out {
        std::fs::write(
            &p,
            serde_json::to_string_pretty(&json!({
                "controller": controller, "noise_mm": noise, "seed": seed, "subjects": rows,
            }))?,
        )?;
    }
    Ok(())
}
