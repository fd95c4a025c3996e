//! An NBDL run file uploaded as the trace of scenario `nbdl-frontal`
//! (issue 13): the request builds the scenario from the file itself, and a
//! broken file is an error naming `trace/<column>`. Reads a run of
//! `$COLLIC_SHARED/data/nbdl-8g-frontal` (default `../shared`); SKIP when absent.

use collic_fit::request::{CalibrationRequest, Models, RequestLimits};
use collic_model::library::ModelLibrary;
use serde_json::json;
use std::path::PathBuf;

fn first_path() -> PathBuf {
    let shared = std::env::var("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    collic_control::nbdl::run_files(&shared.join("data/nbdl-8g-frontal"))
        .ok()
        .and_then(|r| r.into_iter().next())
        .unwrap_or_default()
}

fn first_run() -> Option<(String, Vec<u8>)> {
    let shared = std::env::var("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared"));
    let dir = shared.join("data/nbdl-8g-frontal");
    let runs = collic_control::nbdl::run_files(&dir).ok()?;
    let p = runs.first()?;
    Some((
        p.file_name()?.to_string_lossy().into_owned(),
        std::fs::read(p).ok()?,
    ))
}

fn request(scenario: &str, name: &str) -> CalibrationRequest {
    CalibrationRequest::from_json(&json!({
        "controller": "pd",
        "scenario": scenario,
        "objective": "iso18571",
        "trace": {"name": name},
    }))
    .expect("request")
}

#[test]
fn an_uploaded_nbdl_run_is_its_own_scenario() {
    let Some((name, bytes)) = first_run() else {
        println!("SKIP: no NBDL run under $COLLIC_SHARED/data/nbdl-8g-frontal");
        return;
    };
    let models = Models::new(ModelLibrary::bundled());
    let limits = RequestLimits::default();
    let p = request("nbdl-frontal", &name)
        .problem(&[Some(&bytes)], &models, &limits)
        .expect("an NBDL run file is a valid trace of nbdl-frontal");
    let case = &p.problem.objective.cases[0];
    assert_eq!(case.scenario.name, "nbdl-frontal");
    assert_eq!(
        case.targets.len(),
        3,
        "head rotation and head x/z relative to T1"
    );
    // Without `tilt` it starts at the run's estimated inclination on the
    // request's model (here the default NBDL variant), as `validate nbdl`.
    assert!(
        case.scenario
            .description
            .ends_with("(inclination estimated from the run)"),
        "{}",
        case.scenario.description
    );
    let p0 = request("nbdl-frontal:tilt=0", &name)
        .problem(&[Some(&bytes)], &models, &limits)
        .expect("tilt=0");
    let d0 = &p0.problem.objective.cases[0].scenario.description;
    assert!(
        d0.contains("initial inclination 0.0 deg") && !d0.contains("estimated"),
        "{d0}"
    );
    // The service's built-in form `nbdl-frontal:run=N` (a run of the
    // server's data folders) starts at the estimate as well.
    if std::env::var_os("COLLIC_SHARED").is_some() {
        let run =
            collic_control::nbdl::run_number(std::path::Path::new(&name)).expect("run number");
        let builtin = CalibrationRequest::from_json(&json!({
            "controller": "pd", "scenario": format!("nbdl-frontal:run={run}"),
            "objective": "iso18571", "model": "hyoid-1.2-nbdl",
        }))
        .expect("request")
        .problem(&[], &models, &limits)
        .expect("a built-in NBDL run");
        assert_eq!(
            builtin.problem.objective.cases[0].scenario.description,
            case.scenario
                .description
                .replace(&name, &format!("{}", first_path().display())),
        );
    } else {
        println!("SKIP: the built-in nbdl-frontal:run=N form needs $COLLIC_SHARED");
    }
    // Options after the colon apply; set/run/file are refused for uploads.
    request("nbdl-frontal:head=ao", &name)
        .problem(&[Some(&bytes)], &models, &limits)
        .expect("head=ao");
    let Err(e) = request("nbdl-frontal:run=1", &name).problem(&[Some(&bytes)], &models, &limits)
    else {
        panic!("run= with an upload must be refused");
    };
    assert!(e.0.iter().any(|f| f.field.starts_with("scenario")), "{e:?}");

    // A NaN in a data row: an error naming the trace's column.
    let text = String::from_utf8(bytes).expect("utf-8");
    let mut lines: Vec<String> = text.lines().map(str::to_string).collect();
    let mut cells: Vec<String> = lines[5].split(',').map(str::to_string).collect();
    cells[11] = "NaN".into();
    lines[5] = cells.join(",");
    let broken = lines.join("\n");
    let Err(e) =
        request("nbdl-frontal", &name).problem(&[Some(broken.as_bytes())], &models, &limits)
    else {
        panic!("a NaN in the run file must be refused");
    };
    assert!(
        e.0.iter().any(|f| f.field.starts_with("trace")),
        "the error names the trace: {e:?}"
    );

    // A record that ends before the head moves (the first 20 samples):
    // too short to estimate the inclination from, so without `tilt` the
    // request is refused naming it; with `tilt`, ISO/TS 18571 cannot rate
    // its channels, so it is refused naming the trace's column, instead of
    // fitting a constant cost.
    let tiny = text.lines().take(21).collect::<Vec<_>>().join("\n");
    let Err(e) = request("nbdl-frontal", &name).problem(&[Some(tiny.as_bytes())], &models, &limits)
    else {
        panic!("a record too short for the inclination estimate must be refused");
    };
    assert!(
        e.0.iter().any(|f| f.field == "scenario/tilt"
            && f.reason.contains("the record ends at 0.0095 s")),
        "{e:?}"
    );
    let Err(e) =
        request("nbdl-frontal:tilt=5", &name).problem(&[Some(tiny.as_bytes())], &models, &limits)
    else {
        panic!("a record without motion must be refused");
    };
    assert!(
        e.0.iter()
            .any(|f| f.field.starts_with("trace/head_")
                && f.reason.contains("iso18571 cannot rate it")),
        "{e:?}"
    );
    // The same record under the mse objective is a valid (if short) fit.
    let mut mse = request("nbdl-frontal:tilt=5", &name);
    mse.objective = serde_json::from_value(json!("mse")).expect("objective");
    mse.problem(&[Some(tiny.as_bytes())], &models, &limits)
        .expect("mse rates any record");
}
