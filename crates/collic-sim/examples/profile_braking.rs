//! Profiling driver: the `collic bench` braking case (2.5 s, spine_tx
//! acceleration `-8 sin^2(pi (t - 0.5) / 1.0)` m/s^2 on 0.5-1.5 s, gravity,
//! every muscle at `Stim_init + 0.05`, activation dynamics, RK4 at `dt`),
//! run `N` times after one warm-up run. Made for
//!
//! ```text
//! cargo build --release -p collic-sim --example profile_braking
//! valgrind --tool=callgrind --callgrind-out-file=cg.out \
//!     --toggle-collect='collic_sim::run::Simulator::run' \
//!     target/release/examples/profile_braking 1 0.005
//! callgrind_annotate --inclusive=no cg.out | head -40
//! ```
//!
//! Arguments: `[N = 20] [dt = 0.005] [--info]`. Prints the best wall time of
//! the N runs, the evaluations per run and a checksum of the output values'
//! bits (equal checksums: bit-identical results); `--info` prints the model's sizes.
//! Run from the repository root (reads `models/hyoid-1.2.json`).

use collic_sim::statics::{settle, SettleOptions};
use collic_sim::*;
use std::time::Instant;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let n: usize = args.first().and_then(|s| s.parse().ok()).unwrap_or(20);
    let dt: f64 = args.get(1).and_then(|s| s.parse().ok()).unwrap_or(5e-3);
    let model = collic_model::Model::load("models/hyoid-1.2.json".as_ref())?;
    let sm = SimModel::new(&model)?;
    if args.iter().any(|a| a == "--info") {
        let segs: usize = sm.muscles.iter().map(|m| m.count - 1).sum();
        let cross: usize = sm
            .muscles
            .iter()
            .map(|m| {
                (m.first..m.first + m.count - 1)
                    .filter(|&k| sm.points[k].body != sm.points[k + 1].body)
                    .count()
            })
            .sum();
        let on_thorax = sm.points.iter().filter(|p| p.body == sm.thorax).count();
        println!(
            "bodies {} (thorax {}), muscles {}, points {} ({} on the thorax), segments {} ({} between bodies), bushings {}",
            sm.bodies.len(),
            sm.thorax,
            sm.nm(),
            sm.points.len(),
            on_thorax,
            segs,
            cross,
            sm.bushings.len()
        );
        println!(
            "path plan: {} groups, {} lanes ({} real), widths {:?}",
            sm.paths.groups.len(),
            sm.paths.width(),
            sm.paths.len(),
            sm.paths
                .groups
                .iter()
                .map(|g| g.2.len())
                .collect::<Vec<_>>()
        );
        for b in &sm.bodies {
            println!(
                "  {:<10} parent {:?} rot {:?} trans {}",
                b.name,
                b.parent,
                b.rot
                    .iter()
                    .map(|a| a.axis)
                    .map(|a| [a.x, a.y, a.z])
                    .collect::<Vec<_>>(),
                b.trans.len()
            );
        }
    }
    let s = settle(
        &sm,
        &SettleOptions {
            check_duration: 0.0,
            ..Default::default()
        },
    )?;
    let u: Vec<f64> = s.stim_init.iter().map(|x| (x + 0.05).min(1.0)).collect();
    let opts = SimOptions {
        dense_output: true,
        duration: 2.5,
        dt,
        output_interval: 1e-2,
        channels: ChannelSet::minimal(),
        initial_activation: u.clone(),
        ..SimOptions::default()
    };
    let mut sim = Simulator::new(&sm, opts)?;
    sim.set_motion(&ThoraxMotion::braking_pulse(8.0, 0.5, 1.0))?;
    let mut ctrl = ConstantExcitation { u };
    sim.run(&mut ctrl)?;
    let mut best = f64::INFINITY;
    for _ in 0..n {
        let t0 = Instant::now();
        sim.run(&mut ctrl)?;
        best = best.min(t0.elapsed().as_secs_f64());
    }
    let q = sim.response().channel("q_pitch2_rad").unwrap_or_default();
    // A checksum of every output value's bits: equal between two builds
    // means bit-identical results.
    let sum = sim
        .response()
        .values
        .iter()
        .fold(0u64, |h, v| h.rotate_left(5) ^ v.to_bits());
    println!(
        "dt {dt} s: best of {n}: {:.3} ms, {} evaluations ({:.3} us each), final pitch2 {:.9}, checksum {sum:016x}",
        best * 1e3,
        sim.stats.evaluations,
        best * 1e6 / sim.stats.evaluations as f64,
        q.last().copied().unwrap_or(f64::NAN)
    );
    Ok(())
}
