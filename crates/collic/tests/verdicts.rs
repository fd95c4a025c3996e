//! Issue 12: a population subject calibrated through `POST /calibrations`
//! of a real `collic serve` gets the same parameters, cost and quality
//! verdict as the same request run by the library (`collic_fit::request`
//! plus `calibrate`): the seed-1 PD subject with the default
//! settings (a `good` fit at the noise floor), and a small-budget fit of it
//! (one generation of 4 particles, no fine refinement).

use collic_fit::calibrate::{calibrate, synthesise, SynthOptions};
use collic_fit::request::{CalibrationRequest, Models, RequestLimits};
use collic_model::library::ModelLibrary;
use serde_json::{json, Value};
use std::collections::BTreeMap;
use std::time::{Duration, Instant};
use support::{addr_of, http, spawn};

mod support;

/// Issue 12's subject: PD `k_p 0.4, k_d 0.06, tau 0.09`, 0.3 mm noise.
fn trace_csv(models: &Models) -> String {
    let pm = models.prepare(None, 0.0).expect("model");
    let sc = collic_control::Scenario::builtin("dil-braking", &BTreeMap::new()).expect("scenario");
    let params: BTreeMap<String, f64> = [("k_p", 0.4), ("k_d", 0.06), ("tau", 0.09)]
        .iter()
        .map(|(k, v)| (k.to_string(), *v))
        .collect();
    let trace = synthesise(
        &pm.model,
        &pm.stim_init,
        "pd".parse().expect("pd"),
        &params,
        &sc,
        &SynthOptions {
            noise_std: 0.3,
            seed: 1,
            ..SynthOptions::default()
        },
    )
    .expect("synthesise");
    let path = std::env::temp_dir().join(format!("collic-verdicts-{}.csv", std::process::id()));
    trace.save(&path).expect("write trace");
    let text = std::fs::read_to_string(&path).expect("read trace");
    std::fs::remove_file(&path).ok();
    text
}

/// The library's fit of `body`: parameters by name, cost, verdict.
fn library_fit(models: &Models, body: &Value) -> (BTreeMap<String, f64>, f64, String) {
    let req = CalibrationRequest::from_json(body).expect("request");
    let p = req
        .problem(&[None], models, &RequestLimits::default())
        .expect("problem");
    let fit = calibrate(&p.problem, &p.options, None, None).expect("fit");
    println!("library: {}", fit.summary());
    let params = fit
        .fitted
        .iter()
        .map(|f| (f.name.clone(), f.value))
        .collect();
    let verdict = fit.quality.as_ref().expect("quality").verdict.name();
    (params, fit.cost, verdict.to_string())
}

#[test]
fn posted_subjects_get_the_library_verdict_and_parameters() {
    let models = Models::new(ModelLibrary::bundled());
    let csv = trace_csv(&models);
    let default_body = json!({
        "subject": "issue-12", "controller": "pd", "scenario": "dil-braking",
        "objective": "mse", "seed": 1,
        "trace": {"format": "csv", "content": csv},
    });
    let mut starved_body = default_body.clone();
    starved_body["subject"] = json!("issue-12-starved");
    starved_body["optimiser"] = json!({"swarm_size": 4, "generations": 1, "refine": false});

    let dir = tempfile::tempdir().expect("tempdir");
    let db = dir.path().join("collic.db").to_string_lossy().to_string();
    // from the repository root, where the service finds its model files
    let (_server, line) = spawn(
        &["serve", "--bind", "127.0.0.1:0", "--workers", "1"],
        &db,
        "30",
    );
    let addr = addr_of(&line);
    let mut ids = vec![];
    for body in [&default_body, &starved_body] {
        let (code, resp) = http(&addr, "POST", "/calibrations", &body.to_string());
        assert_eq!(code, 202, "{resp}");
        ids.push(resp["id"].as_str().expect("job id").to_string());
    }
    // The library runs while the service's worker fits.
    let expected = [
        library_fit(&models, &default_body),
        library_fit(&models, &starved_body),
    ];
    let t0 = Instant::now();
    for (id, (params, cost, verdict)) in ids.iter().zip(&expected) {
        let job = loop {
            let (_, j) = http(&addr, "GET", &format!("/calibrations/{id}"), "");
            let s = j["status"].as_str().unwrap_or("").to_string();
            if s != "queued" && s != "running" {
                break j;
            }
            assert!(
                t0.elapsed() < Duration::from_secs(600),
                "job did not finish: {j}"
            );
            std::thread::sleep(Duration::from_millis(300));
        };
        assert_eq!(job["status"], "succeeded", "{job}");
        println!(
            "service: verdict {} cost {}",
            job["verdict"], job["result"]["cost"]
        );
        assert_eq!(job["verdict"].as_str(), Some(verdict.as_str()), "{job}");
        assert_eq!(job["result"]["verdict"], job["verdict"]);
        let c = job["result"]["cost"].as_f64().expect("cost");
        assert!((c / cost - 1.0).abs() < 1e-9, "cost {c} vs {cost}");
        for (name, v) in params {
            let got = job["result"]["parameters"][name].as_f64().expect(name);
            assert!((got / v - 1.0).abs() < 1e-9, "{name}: {got} vs {v}");
        }
        let stages = job["stop_reasons"].as_array().expect("stop reasons");
        assert!(stages.iter().any(|s| s["stage"] == "swarm"), "{stages:?}");
    }
    // the default fit reaches the noise floor and says so
    assert_eq!(expected[0].2, "good", "{:?}", expected[0]);
}
