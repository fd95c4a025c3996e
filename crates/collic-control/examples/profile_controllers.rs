//! Profiling driver for the controller path: the `collic bench
//! --cases controllers` run (built-in `dil-braking`, 3 s, default
//! parameters, minimal channels) with constant excitation and with every
//! controller, once each (no warm-up: made for instruction counts), at
//! step `dt`. Made for
//!
//! ```text
//! cargo build --release -p collic-control --example profile_controllers
//! valgrind --tool=callgrind --callgrind-out-file=cg-ctrl.out \
//!     --toggle-collect='collic_sim::run::Simulator::run' \
//!     target/release/examples/profile_controllers 0.005
//! callgrind_annotate --inclusive=yes cg-ctrl.out | grep -E 'excite|state_rates|sensor_frame|History::push'
//! ```
//!
//! Arguments: `[dt = 0.005] [name]` (`name`: that controller only, after
//! the constant run). Prints the evaluations, the wall time and a
//! checksum of the output values' bits of each run (equal checksums
//! between two builds: bit-identical results). Run from the repository root (reads `models/hyoid-1.2.json`).

use collic_control::{ControllerKind, Scenario};
use collic_sim::statics::{settle, SettleOptions};
use collic_sim::{ChannelSet, ConstantExcitation, Controller, SimModel, Simulator};
use std::collections::BTreeMap;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let dt: f64 = args.first().and_then(|s| s.parse().ok()).unwrap_or(5e-3);
    let only = args.get(1);
    let model = collic_model::Model::load("models/hyoid-1.2.json".as_ref())?;
    let sm = SimModel::new(&model)?;
    let scenario = Scenario::builtin("dil-braking", &BTreeMap::new())?;
    let stim_init = settle(
        &sm,
        &SettleOptions {
            check_duration: 0.0,
            ..Default::default()
        },
    )?
    .stim_init;
    let mut o = scenario.sim_options();
    o.dt = dt;
    o.output_interval = o.output_interval.max(dt);
    o.channels = ChannelSet::minimal();
    let mut sim = Simulator::new(&sm, o)?;
    sim.set_motion(&scenario.motion)?;
    let mut time = |name: &str, c: &mut dyn Controller| -> Result<(), Box<dyn std::error::Error>> {
        let t0 = Instant::now();
        let r = sim.run(c)?;
        // equal checksums between two builds: bit-identical results
        let sum = r
            .values
            .iter()
            .fold(0u64, |h, v| h.rotate_left(5) ^ v.to_bits());
        println!(
            "{name:>10}: {:8.3} ms, {} evaluations, checksum {sum:016x}",
            t0.elapsed().as_secs_f64() * 1e3,
            sim.stats.evaluations
        );
        Ok(())
    };
    time(
        "constant",
        &mut ConstantExcitation {
            u: stim_init.clone(),
        },
    )?;
    for kind in ControllerKind::ALL {
        if only.is_some_and(|n| *n != kind.to_string()) {
            continue;
        }
        let mut c = collic_control::build(kind, &BTreeMap::new(), &sm, &stim_init)?;
        time(&kind.to_string(), c.as_mut())?;
    }
    Ok(())
}
