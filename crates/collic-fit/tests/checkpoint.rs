//! Checkpoint / resume (issue 16 item 2) in the library: a fit resumed
//! from a mid-swarm checkpoint, from the end of the swarm, or from inside
//! the Levenberg–Marquardt stages (delay slices, multi-start, fine) gives
//! exactly the uninterrupted fit (same seed); the evaluation counts carry
//! on; every stage says whether it came from the checkpoint; a checkpoint
//! of another calibration is refused.

use std::collections::BTreeMap;
use std::sync::{Arc, Mutex};

use collic_fit::calibrate::{calibrate_checkpointed, synthesise, SynthOptions};
use collic_fit::checkpoint::{Checkpoint, CheckpointSink, Checkpointing};
use collic_fit::optim::StopReason;
use collic_fit::request::{CalibrationRequest, Models, RequestLimits};
use collic_model::library::ModelLibrary;

#[derive(Default)]
struct Mem(Mutex<Vec<(String, usize, Vec<u8>)>>);

impl CheckpointSink for Mem {
    fn save(&self, stage: &str, evaluations: usize, bytes: &[u8]) {
        if let Ok(mut v) = self.0.lock() {
            v.push((stage.to_string(), evaluations, bytes.to_vec()));
        }
    }
}

fn make_problem(
    seed: u64,
) -> (
    collic_fit::calibrate::Problem,
    collic_fit::calibrate::CalibrationOptions,
) {
    make_problem_with(
        seed,
        serde_json::json!({
            "controller": "pd",
            "scenario": "dil-braking",
            "free": ["k_p", "k_d"],
            "seed": seed,
            "optimiser": {"swarm_size": 6, "generations": 8, "stall": 0, "refine": false},
            "trace": {"name": "t.csv"},
        }),
    )
}

fn make_problem_with(
    seed: u64,
    request: serde_json::Value,
) -> (
    collic_fit::calibrate::Problem,
    collic_fit::calibrate::CalibrationOptions,
) {
    let models = Models::new(ModelLibrary::bundled());
    let pm = models.prepare(None, 0.0).expect("model");
    let sc = collic_control::Scenario::builtin("dil-braking", &BTreeMap::new()).expect("scenario");
    let truth: BTreeMap<String, f64> = [("k_p", 0.4), ("k_d", 0.08), ("tau", 0.11)]
        .iter()
        .map(|(k, v)| (k.to_string(), *v))
        .collect();
    let trace = synthesise(
        &pm.model,
        &pm.stim_init,
        "pd".parse().expect("pd"),
        &truth,
        &sc,
        &SynthOptions {
            dt: 1e-3,
            length_unit: "mm".into(),
            angle_unit: "deg".into(),
            noise_std: 0.3,
            seed: 3,
            sim: None,
        },
    )
    .expect("synth");
    let dir = tempfile::tempdir().expect("tempdir");
    let path = dir.path().join("t.csv");
    trace.save(&path).expect("save");
    let bytes = std::fs::read(&path).expect("read");
    let _ = seed;
    let req = CalibrationRequest::from_json(&request).expect("request");
    let p = req
        .problem(&[Some(&bytes)], &models, &RequestLimits::default())
        .expect("problem");
    (p.problem, p.options)
}

#[test]
fn resumed_fits_equal_the_uninterrupted_one() {
    let (problem, opts) = make_problem(11);
    let sink = Arc::new(Mem::default());
    let cp = Checkpointing {
        resume: None,
        sink: Some(sink.clone()),
    };
    let full = calibrate_checkpointed(&problem, &opts, None, None, Some(&cp)).expect("fit");
    let saved = sink.0.lock().expect("lock").clone();
    let swarm: Vec<&(String, usize, Vec<u8>)> =
        saved.iter().filter(|(s, _, _)| s == "swarm").collect();
    assert!(
        swarm.len() >= 5,
        "a checkpoint per generation: {}",
        swarm.len()
    );
    assert!(
        saved.iter().any(|s| s.0 == "swarm_done"),
        "a checkpoint at the swarm's end"
    );
    // evaluation counts grow by one generation per checkpoint
    for w in swarm.windows(2) {
        assert_eq!(w[1].1 - w[0].1, 6, "one generation of 6 particles apart");
    }

    // "Killed" at about 60 % of the swarm: resume from that checkpoint.
    let k = (swarm.len() * 3) / 5;
    let mid = Checkpoint::from_bytes(&swarm[k].2).expect("decode");
    assert_eq!(mid.stage.name(), "swarm");
    let sink2 = Arc::new(Mem::default());
    let resumed = calibrate_checkpointed(
        &problem,
        &opts,
        None,
        None,
        Some(&Checkpointing {
            resume: Some(mid.clone()),
            sink: Some(sink2.clone()),
        }),
    )
    .expect("resumed fit");
    assert_eq!(resumed.parameters, full.parameters, "same parameters");
    assert_eq!(resumed.cost.to_bits(), full.cost.to_bits(), "same cost");
    assert_eq!(resumed.pso_cost.to_bits(), full.pso_cost.to_bits());
    assert_eq!(resumed.evaluations.total, full.evaluations.total);
    assert_eq!(resumed.evaluations.pso, full.evaluations.pso);
    assert_eq!(
        resumed.history.generations.len(),
        full.history.generations.len()
    );
    // Simulations of a worker killed just before its next checkpoint plus
    // those of the resumed run: at most one generation more than uninterrupted.
    let killed_at = swarm.get(k + 1).map(|s| s.1).unwrap_or(swarm[k].1);
    let total = killed_at + (resumed.evaluations.total - mid.evaluations);
    assert!(
        total <= full.evaluations.total + 6,
        "{total} simulations vs {} uninterrupted",
        full.evaluations.total
    );
    // the resumed run's checkpoints continue the same sequence
    let again = sink2.0.lock().expect("lock").clone();
    assert_eq!(again.first().map(|s| s.1), swarm.get(k + 1).map(|s| s.1));

    // From the end of the swarm: the local stages are run again.
    let done = saved
        .iter()
        .find(|s| s.0 == "swarm_done")
        .expect("swarm_done");
    let done = Checkpoint::from_bytes(&done.2).expect("decode");
    let from_done = calibrate_checkpointed(
        &problem,
        &opts,
        None,
        None,
        Some(&Checkpointing {
            resume: Some(done),
            sink: None,
        }),
    )
    .expect("fit from swarm_done");
    assert_eq!(from_done.parameters, full.parameters);
    assert_eq!(from_done.cost.to_bits(), full.cost.to_bits());
    assert_eq!(from_done.evaluations.total, full.evaluations.total);

    // A checkpoint of another seed is refused.
    let (other, other_opts) = make_problem(12);
    let err = calibrate_checkpointed(
        &other,
        &other_opts,
        None,
        None,
        Some(&Checkpointing {
            resume: Some(mid),
            sink: None,
        }),
    )
    .expect_err("another seed");
    assert!(err.to_string().contains("checkpoint"), "{err}");
    assert!(Checkpoint::from_bytes(b"not cbor").is_err());
}

/// A fit with every Levenberg–Marquardt stage (delay slices, multi-start,
/// fine) killed inside each of them: the resumed fit equals the
/// uninterrupted one bit for bit, with the same simulation count; the
/// killed attempt lost at most the iteration that was running.
#[test]
fn resumed_inside_the_local_stages_equals_the_uninterrupted_fit() {
    let seed = 5;
    let (problem, opts) = make_problem_with(
        seed,
        serde_json::json!({
            "controller": "pd",
            "scenario": "dil-braking",
            "seed": seed,
            "window": {"start_s": 1.0, "end_s": 1.4},
            "bounds": {"tau": [0.1, 0.13]},
            "optimiser": {"swarm_size": 6, "generations": 4, "stall": 0, "refine_iterations": 3},
            "trace": {"name": "t.csv"},
        }),
    );
    let d = problem.dim();
    let sink = Arc::new(Mem::default());
    let full = calibrate_checkpointed(
        &problem,
        &opts,
        None,
        None,
        Some(&Checkpointing {
            resume: None,
            sink: Some(sink.clone()),
        }),
    )
    .expect("fit");
    let saved = sink.0.lock().expect("lock").clone();
    let names: Vec<&str> = saved.iter().map(|s| s.0.as_str()).collect();
    for stage in ["delay_slices", "multi_start", "fine"] {
        assert!(
            names.contains(&stage),
            "checkpoints inside {stage}: {names:?}"
        );
    }
    // checkpoints are written in order: their simulation counts never fall
    for w in saved.windows(2) {
        assert!(w[1].1 >= w[0].1, "{} then {}", w[0].1, w[1].1);
    }
    let stage_names: Vec<&str> = full.stages.iter().map(|s| s.stage.as_str()).collect();
    assert!(full.stages.iter().all(|s| s.resumed_from.is_none()));
    // Kills inside each local stage: just after its first checkpoint (one
    // search one iteration in) and after its middle one.
    let mut picks = vec![];
    for stage in ["delay_slices", "multi_start", "fine"] {
        let idx: Vec<usize> = (0..saved.len()).filter(|&i| saved[i].0 == stage).collect();
        picks.push(idx[0]);
        if idx.len() > 2 {
            picks.push(idx[idx.len() / 2]);
        }
    }
    assert!(
        picks.iter().any(|&k| saved[k].0 == "fine"),
        "a checkpoint of the fine stage"
    );
    for k in picks {
        let ck = Checkpoint::from_bytes(&saved[k].2).expect("decode");
        assert_eq!(ck.stage.name(), "local");
        assert_eq!(ck.total_evaluations(), saved[k].1);
        let resumed = calibrate_checkpointed(
            &problem,
            &opts,
            None,
            None,
            Some(&Checkpointing {
                resume: Some(ck.clone()),
                sink: None,
            }),
        )
        .expect("resumed fit");
        assert_eq!(resumed.parameters, full.parameters, "from {}", saved[k].0);
        assert_eq!(resumed.cost.to_bits(), full.cost.to_bits(), "same cost");
        assert_eq!(resumed.evaluations, full.evaluations, "same counts");
        let resumed_names: Vec<&str> = resumed.stages.iter().map(|s| s.stage.as_str()).collect();
        assert_eq!(resumed_names, stage_names);
        // the swarm came whole from the checkpoint, the stage that was
        // running was continued, every stage names the checkpoint
        assert_eq!(resumed.stages[0].reason, StopReason::ResumedFrom);
        assert_eq!(resumed.stages[0].stop, full.stages[0].stop);
        let at = ck.total_evaluations();
        let from: Vec<&collic_fit::calibrate::StageReport> = resumed
            .stages
            .iter()
            .filter(|s| s.resumed_from == Some(at))
            .collect();
        assert!(from.len() >= 2, "{:?}", resumed.stages);
        // Killed just before its next checkpoint: what the killed attempt
        // did after this one is lost; with the resumed run's simulations,
        // at most one Levenberg–Marquardt iteration (from a search's start:
        // its start and first iteration) more than uninterrupted.
        let killed_at = saved.get(k + 1).map(|s| s.1).unwrap_or(saved[k].1);
        let total = killed_at + (resumed.evaluations.total - at);
        println!(
            "{}: checkpoint at {at}, killed at {killed_at}, {} after the restart; \
             {total} in all vs {} uninterrupted",
            saved[k].0,
            resumed.evaluations.total - at,
            full.evaluations.total
        );
        assert!(
            total <= full.evaluations.total + 2 * (d + 1),
            "{total} simulations vs {} uninterrupted",
            full.evaluations.total
        );
    }
}

/// Kills inside the journalled local stages (the reflex's simplex and
/// Gauss-Newton polish, the rating objective's BFGS and space mapping, the
/// finite-difference Hessian): every resumed fit equals the uninterrupted
/// one bit for bit with the same counts, the restarted attempt simulates
/// exactly what the uninterrupted run simulated after the checkpoint, and
/// at most `JOURNAL_EVERY` simulations (plus the parallel batch that was
/// running) are lost.
fn journal_resumes(request: serde_json::Value, expect: &[&str]) {
    journal_resumes_with(request, expect, |_| {});
}

/// [`journal_resumes`] with the request's options changed by `tweak`.
fn journal_resumes_with(
    request: serde_json::Value,
    expect: &[&str],
    tweak: impl Fn(&mut collic_fit::calibrate::CalibrationOptions),
) {
    let (problem, mut opts) = make_problem_with(7, request);
    tweak(&mut opts);
    let sink = Arc::new(Mem::default());
    let full = calibrate_checkpointed(
        &problem,
        &opts,
        None,
        None,
        Some(&Checkpointing {
            resume: None,
            sink: Some(sink.clone()),
        }),
    )
    .expect("fit");
    let saved = sink.0.lock().expect("lock").clone();
    let names: Vec<&str> = saved.iter().map(|s| s.0.as_str()).collect();
    for stage in expect {
        assert!(
            names.contains(stage),
            "journal checkpoints inside {stage}: {names:?}"
        );
    }
    for w in saved.windows(2) {
        assert!(w[1].1 >= w[0].1, "{} then {}", w[0].1, w[1].1);
    }
    let journal: Vec<usize> = (0..saved.len())
        .filter(|&i| {
            Checkpoint::from_bytes(&saved[i].2)
                .map(|c| c.stage.name() == "journal")
                .unwrap_or(false)
        })
        .collect();
    assert!(journal.len() >= 3, "{names:?}");
    // consecutive journal checkpoints of one stage are JOURNAL_EVERY apart
    for w in journal.windows(2) {
        let (a, b) = (&saved[w[0]], &saved[w[1]]);
        if a.0 == b.0 {
            assert!(
                b.1 - a.1 <= collic_fit::checkpoint::JOURNAL_EVERY + 8,
                "{a:?} -> {b:?}"
            );
        }
    }
    let mut picks: Vec<usize> = vec![];
    for stage in expect {
        let idx: Vec<usize> = journal
            .iter()
            .copied()
            .filter(|&i| saved[i].0 == *stage)
            .collect();
        if let Some(&i) = idx.get(idx.len() / 2) {
            picks.push(i);
        }
    }
    picks.push(*journal.last().expect("a journal checkpoint"));
    for k in picks {
        let ck = Checkpoint::from_bytes(&saved[k].2).expect("decode");
        assert_eq!(ck.total_evaluations(), saved[k].1);
        let resumed = calibrate_checkpointed(
            &problem,
            &opts,
            None,
            None,
            Some(&Checkpointing {
                resume: Some(ck.clone()),
                sink: None,
            }),
        )
        .expect("resumed fit");
        assert_eq!(resumed.parameters, full.parameters, "from {}", saved[k].0);
        assert_eq!(resumed.cost.to_bits(), full.cost.to_bits(), "same cost");
        assert_eq!(resumed.evaluations, full.evaluations, "same counts");
        assert_eq!(resumed.quality, full.quality, "same verdict");
        assert_eq!(resumed.stages[0].reason, StopReason::ResumedFrom);
        let at = ck.total_evaluations();
        assert!(
            resumed.stages[1..]
                .iter()
                .any(|s| s.resumed_from == Some(at)),
            "{:?}",
            resumed.stages
        );
        let killed_at = saved.get(k + 1).map(|s| s.1).unwrap_or(saved[k].1);
        let after = resumed.evaluations.total - at;
        let total = killed_at + after;
        println!(
            "{}: checkpoint at {at}, killed at {killed_at}, {after} after the restart; \
             {total} in all vs {} uninterrupted",
            saved[k].0, full.evaluations.total
        );
        assert!(
            total <= full.evaluations.total + collic_fit::checkpoint::JOURNAL_EVERY + 8,
            "{total} simulations vs {} uninterrupted",
            full.evaluations.total
        );
    }
}

/// The small reflex fit of the journal resume tests, at a 2.5 ms fine step
/// (half the 5 ms search step, instead of the default 0.5 ms): the same
/// stages and journal at a quarter of the fine stages' RK4 steps; these
/// tests check the resume, not the fit.
fn reflex_request() -> serde_json::Value {
    serde_json::json!({
        "controller": "reflex",
        "scenario": "dil-braking",
        "seed": 7,
        "window": {"start_s": 1.0, "end_s": 1.4},
        "optimiser": {"swarm_size": 6, "generations": 3, "stall": 0, "refine_iterations": 12, "dt": 0.0025},
        "trace": {"name": "t.csv"},
    })
}

#[test]
fn reflex_fit_resumes_inside_its_simplex_and_polish() {
    journal_resumes(
        reflex_request(),
        &[
            "multi_start",
            "smoothing_continuation",
            "fine",
            "uncertainty",
        ],
    );
}

#[test]
fn reflex_fit_resumes_inside_its_restart_round() {
    // restart_ratio 0: the restart round runs whatever the fit's cost
    journal_resumes_with(
        reflex_request(),
        // (a kill inside "fine" is reflex_fit_resumes_inside_its_simplex_and_polish's)
        &["restart", "uncertainty"],
        |o| {
            assert!(o.restarts > 0 && !o.restart_smoothing.is_empty());
            o.restart_ratio = 0.0;
            // the delay slices and the width continuation are covered by
            // reflex_fit_resumes_inside_its_simplex_and_polish; without
            // them the fit reaches its restart round in a third of the runs
            o.delay_slice_width = 0.0;
            o.smoothing_continuation.clear();
        },
    );
}

#[test]
fn rating_objective_fit_resumes_inside_its_bfgs_and_space_mapping() {
    journal_resumes(
        serde_json::json!({
            "controller": "pd",
            "scenario": "dil-braking",
            "objective": "iso18571",
            "free": ["k_p", "k_d"],
            "seed": 7,
            "window": {"start_s": 1.0, "end_s": 1.4},
            "optimiser": {"swarm_size": 6, "generations": 3, "stall": 0, "refine_iterations": 4},
            "trace": {"name": "t.csv"},
        }),
        &["multi_start", "space_mapping", "fine", "uncertainty"],
    );
}
