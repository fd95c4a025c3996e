//! End-to-end tests of the `collic` binary.

use std::path::PathBuf;
use std::process::Command;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn shared() -> Option<PathBuf> {
    let p = std::env::var("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|_| root().join("../shared"));
    if p.join("reference/opensim-hyoid").is_dir() {
        Some(p)
    } else {
        println!(
            "SKIP: shared folder {} not found (set COLLIC_SHARED)",
            p.display()
        );
        None
    }
}

fn collic(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_collic"))
        .args(args)
        .current_dir(root())
        .output()
        .expect("runs");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn verify_opensim_passes_and_prints_summary() {
    let Some(sh) = shared() else { return };
    let dir = sh.join("reference/opensim-hyoid");
    let (code, out, err) = collic(&["verify", "opensim", dir.to_str().unwrap()]);
    assert_eq!(code, 0, "{out}\n{err}");
    let last = out.lines().last().unwrap_or("");
    assert!(last.ends_with("passed, 0 failed"), "{last}");
    assert!(out.lines().filter(|l| l.ends_with("PASS")).count() >= 75);
}

#[test]
fn verify_opensim_fails_on_a_wrong_reference() {
    let Some(sh) = shared() else { return };
    let src = sh.join("reference/opensim-hyoid");
    let tmp = std::env::temp_dir().join(format!("collic-verify-{}", std::process::id()));
    std::fs::create_dir_all(tmp.join("model")).unwrap();
    for f in [
        "HYOID_1.2_ScaledStrenght_UpdatedInertia.osim",
        "HYOID_1.2_DeGroote_rigidtendon.osim",
    ] {
        std::fs::copy(src.join("model").join(f), tmp.join("model").join(f)).unwrap();
    }
    // perturb one moment arm of one posture by 1e-6 m
    let mut g: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("geometry.json")).unwrap()).unwrap();
    let v = g["postures"][3]["muscles"][10]["moment_arm"]["pitch2"]
        .as_f64()
        .unwrap();
    g["postures"][3]["muscles"][10]["moment_arm"]["pitch2"] = serde_json::json!(v + 1e-6);
    std::fs::write(tmp.join("geometry.json"), g.to_string()).unwrap();
    let (code, out, _) = collic(&["verify", "opensim", tmp.to_str().unwrap()]);
    std::fs::remove_dir_all(&tmp).ok();
    assert_eq!(code, 1, "{out}");
    assert!(
        out.lines()
            .last()
            .unwrap_or("")
            .ends_with("passed, 1 failed"),
        "{out}"
    );
    assert_eq!(out.lines().filter(|l| l.ends_with("FAIL")).count(), 1);
}

#[test]
fn model_import_rejects_unsupported_components_with_paths() {
    let tmp = std::env::temp_dir().join(format!("collic-import-{}.osim", std::process::id()));
    std::fs::write(
        &tmp,
        r#"<OpenSimDocument Version="40000"><Model name="m"><gravity>0 -9.81 0</gravity>
        <ForceSet><objects><ExpressionBasedBushingForce name="ebb"><appliesForce>true</appliesForce></ExpressionBasedBushingForce></objects></ForceSet>
        </Model></OpenSimDocument>"#,
    )
    .unwrap();
    let (code, _, err) = collic(&[
        "model",
        "import",
        tmp.to_str().unwrap(),
        "-o",
        "/tmp/collic-never.json",
    ]);
    std::fs::remove_file(&tmp).ok();
    assert_eq!(code, 2);
    assert!(
        err.contains("/forceset/ebb") && err.contains("unsupported"),
        "{err}"
    );
}

#[test]
fn model_info_and_effects_describe_the_bundled_model() {
    let (code, out, err) = collic(&["model", "info", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["muscles"], 72);
    assert_eq!(v["dofs"].as_array().unwrap().len(), 6);
    let groups = v["groups"].as_array().unwrap();
    assert!(groups.len() >= 20, "16 anatomical + 4 side groups");
    for g in [
        "flexors_left",
        "flexors_right",
        "extensors_left",
        "extensors_right",
    ] {
        let n = groups
            .iter()
            .find(|x| x["name"] == g)
            .map(|x| x["members"].as_u64().unwrap());
        assert_eq!(n, Some(18), "group {g}");
    }
    let (code, out, err) = collic(&["model", "effects", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let cap = v["capacity"].as_array().unwrap();
    let pitch2 = cap.iter().find(|c| c["coordinate"] == "pitch2").unwrap();
    // extensors are stronger than flexors in the HYOID model
    assert!(pitch2["positive"].as_f64().unwrap() > pitch2["negative"].as_f64().unwrap());
}

#[test]
fn simulate_writes_channels_and_rejects_bad_input() {
    let out = std::env::temp_dir().join(format!("collic-sim-{}.csv", std::process::id()));
    let (code, _, err) = collic(&[
        "simulate",
        "--duration",
        "0.2",
        "--pulse",
        "spine_tx:-8:0.05:0.1:acc",
        "-o",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let text = std::fs::read_to_string(&out).unwrap();
    std::fs::remove_file(&out).ok();
    let header = text.lines().next().unwrap();
    for ch in [
        "time_s",
        "head_rotz_rel_t1_deg",
        "head_x_rel_t1_m",
        "muscle_stern_mast_force_n",
        "q_pitch1_rad",
    ] {
        assert!(header.split(',').any(|h| h == ch), "missing {ch}");
    }
    assert_eq!(text.lines().count(), 202);
    let (code, _, err) = collic(&[
        "simulate",
        "--pulse",
        "spine_tx:x:0:1:acc",
        "-o",
        "/tmp/x.csv",
    ]);
    assert_eq!(code, 2);
    assert!(
        err.contains("amplitude") && err.contains("not a number"),
        "{err}"
    );
    let (code, _, err) = collic(&["simulate", "--dt", "0", "-o", "/tmp/x.csv"]);
    assert_eq!(code, 2);
    assert!(err.contains("dt"), "{err}");
}

#[test]
fn controllers_and_scenario_simulation_work_end_to_end() {
    let (code, out, err) = collic(&["controllers", "--json"]);
    assert_eq!(code, 0, "{err}");
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    let text = v.to_string();
    for c in [
        "reflex", "pd", "pid-ccr", "vcr-ccr", "mma", "cma", "oma", "passive", "table",
    ] {
        assert!(text.contains(&format!("\"{c}\"")), "controller {c} missing");
    }
    let dir = std::env::temp_dir().join(format!("collic-scn-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let csv = dir.join("pd.csv");
    let svg = dir.join("pd.svg");
    let (code, _, err) = collic(&[
        "simulate",
        "--scenario",
        "dil-braking",
        "--controller",
        "pd",
        "--param",
        "k_p=0.448,k_d=0.05,tau=0.1032",
        "--channels",
        "minimal",
        "-o",
        csv.to_str().unwrap(),
        "--plot",
        svg.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    assert!(std::fs::read_to_string(&csv).unwrap().lines().count() > 100);
    assert!(std::fs::read_to_string(&svg).unwrap().contains("<svg"));
    let (code, _, err) = collic(&[
        "simulate",
        "--scenario",
        "dil-braking",
        "--controller",
        "pd",
        "--param",
        "k_q=1",
        "-o",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("k_q"), "{err}");
    let (code, _, err) = collic(&[
        "simulate",
        "--scenario",
        "no-such-scenario",
        "--controller",
        "pd",
        "-o",
        csv.to_str().unwrap(),
    ]);
    assert_eq!(code, 2);
    assert!(err.contains("no-such-scenario"), "{err}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `collic calibrate` on an NBDL run starts, like `validate nbdl`, at the
/// run's estimated inclination unless the spec gives `tilt`, and says which.
#[test]
fn calibrate_an_nbdl_run_starts_at_its_estimated_inclination() {
    let Some(sh) = shared() else { return };
    let run = sh.join("data/nbdl-8g-frontal/nbdl_8g_frontal_run1596.csv");
    if !run.is_file() {
        println!("SKIP: {} not found", run.display());
        return;
    }
    let dir = std::env::temp_dir().join(format!("collic-calibrate-tilt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out_json = dir.join("fit.json");
    let fit = |spec: &str| {
        let mut args = vec!["calibrate", "--scenario", spec, "--controller", "pd"];
        args.extend(["--model", "hyoid-1.2-nbdl", "--objective", "iso18571"]);
        // The smallest search: the test checks the scenario line, not the fit.
        args.extend([
            "--swarm",
            "4",
            "--generations",
            "1",
            "--refine-iterations",
            "0",
        ]);
        args.extend(["-o", out_json.to_str().unwrap()]);
        let (code, out, err) = collic(&args);
        assert_eq!(code, 0, "{out}\n{err}");
        err.lines()
            .find(|l| l.contains("NBDL frontal volunteer run"))
            .unwrap_or_else(|| panic!("no scenario line: {err}"))
            .to_string()
    };
    let auto = fit(&format!("nbdl-frontal:file={}", run.display()));
    assert!(
        auto.ends_with("(inclination estimated from the run)")
            && !auto.contains("initial inclination 0.0 deg"),
        "{auto}"
    );
    let zero = fit(&format!("nbdl-frontal:file={},tilt=0", run.display()));
    assert!(
        zero.contains("initial inclination 0.0 deg") && !zero.contains("estimated"),
        "{zero}"
    );
    std::fs::remove_dir_all(&dir).ok();
}

/// A record shorter than the 250 ms window is rated on what it has and
/// says so; one that ends before the head moves is not fitted: without
/// `--tilt` its inclination cannot be estimated, with it no channel can be
/// rated. Either is reported as an unreadable file, naming it.
#[test]
fn validate_nbdl_rates_a_short_record_on_what_it_has_and_refuses_one_without_motion() {
    let Some(sh) = shared() else { return };
    let src = sh.join("data/nbdl-8g-frontal/nbdl_8g_frontal_run1593.csv");
    let Ok(text) = std::fs::read_to_string(&src) else {
        println!("SKIP: {} not found", src.display());
        return;
    };
    let dir = std::env::temp_dir().join(format!("collic-validate-short-{}", std::process::id()));
    let runs = dir.join("short-set");
    std::fs::create_dir_all(&runs).unwrap();
    let head = |rows: usize| text.lines().take(rows + 1).collect::<Vec<_>>().join("\n") + "\n";
    std::fs::write(runs.join("full_run1.csv"), &text).unwrap();
    // 0-200 ms (401 samples at 0.5 ms) and 0-9.5 ms (20 samples).
    std::fs::write(runs.join("cut_run2.csv"), head(401)).unwrap();
    std::fs::write(runs.join("tiny_run3.csv"), head(20)).unwrap();
    let report = dir.join("report.json");
    let (code, out, err) = validate_pd_tiny(&runs, &report, &[]);
    assert_eq!(code, 1, "{out}\n{err}");
    assert!(
        err.contains("tiny_run3.csv: time: the record ends at 0.0095 s")
            && err.contains("--tilt DEG"),
        "{err}"
    );
    let cut = line_starting(&out, "short-set 2 pd");
    assert!(
        cut.contains("window 0-200 ms: the record ends there"),
        "{cut}"
    );
    let full = line_starting(&out, "short-set 1 pd");
    assert!(!full.contains("window"), "{full}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["unreadable_files"], 1);
    let window = |run: &str| {
        let row = r["runs"]
            .as_array()
            .unwrap()
            .iter()
            .find(|x| x["run"] == run)
            .unwrap();
        (
            row["window_s"][0].as_f64().unwrap(),
            row["window_s"][1].as_f64().unwrap(),
        )
    };
    assert_eq!(window("1"), (0.0, 0.25));
    assert_eq!(window("2"), (0.0, 0.2));
    // With the inclination given, the 9.5 ms record is read but cannot be
    // rated: the head has not moved yet.
    std::fs::remove_file(runs.join("full_run1.csv")).unwrap();
    std::fs::remove_file(runs.join("cut_run2.csv")).unwrap();
    let (code, out, err) = validate_pd_tiny(&runs, &report, &["--tilt", "5"]);
    assert_ne!(code, 0, "{out}\n{err}");
    assert!(
        err.contains("tiny_run3.csv")
            && err.contains("channel `head_")
            && err.contains("`: iso18571 cannot rate it over the window 0.0000-0.0090 s")
            && err.contains("give a record or window that covers the motion"),
        "{err}"
    );
    assert!(!out.contains("tiny_run3 pd"), "{out}");
    std::fs::remove_dir_all(&dir).ok();
}

/// `collic validate nbdl` on a folder it has never seen (two public 8 g
/// runs copied under other names, plus a broken file): one line per run
/// with the mean-of-others baseline, the closing line of issue 13, the
/// JSON report and one SVG per run; the broken file is named with its
/// line and column and makes the exit code 1. Small search budget (the
/// test checks the command, not the fit quality).
#[test]
fn validate_nbdl_fits_any_folder_in_the_format() {
    let Some(sh) = shared() else { return };
    let src = sh.join("data/nbdl-8g-frontal");
    let dir = std::env::temp_dir().join(format!("collic-validate-nbdl-{}", std::process::id()));
    let runs = dir.join("my-set");
    std::fs::create_dir_all(&runs).unwrap();
    for (from, to) in [(1593, "subject_a_run7001.csv"), (1596, "subject_b.csv")] {
        let text = std::fs::read_to_string(src.join(format!("nbdl_8g_frontal_run{from}.csv")));
        let Ok(text) = text else {
            println!("SKIP: NBDL 8 g run {from} not found");
            return;
        };
        std::fs::write(runs.join(to), text).unwrap();
    }
    std::fs::write(
        runs.join("broken.csv"),
        "time_s,t1_ax_g,t1_x_mm,t1_z_mm,t1_roty_deg,head_x_rel_t1_mm,head_z_rel_t1_mm,head_roty_deg\n\
         0,0,0,0,0,0,0,0\n0.001,NaN,0,0,0,0,0,0\n",
    )
    .unwrap();
    let report = dir.join("report.json");
    let plots = dir.join("plots");
    let (code, out, err) = collic(&[
        "validate",
        "nbdl",
        runs.to_str().unwrap(),
        "--controller",
        "pd",
        "--swarm",
        "6",
        "--generations",
        "2",
        "--refine-iterations",
        "1",
        "-o",
        report.to_str().unwrap(),
        "--plot",
        plots.to_str().unwrap(),
    ]);
    assert_eq!(code, 1, "{out}\n{err}");
    assert!(
        err.contains("broken.csv, line 3, column `t1_ax_g`") && err.contains("NaN"),
        "{err}"
    );
    for run in ["my-set 7001 pd", "my-set subject_b pd"] {
        let line = line_starting(&out, run);
        for part in [
            "ISO ",
            "rot ",
            "x ",
            "z ",
            "CORA ",
            "mean-of-others ",
            "k_p ",
            "sims",
            "head-T1 distance change: measured ",
        ] {
            assert!(line.contains(part), "{part}: {line}");
        }
    }
    // Both runs pass their own accelerometer check on all three channels.
    for run in ["my-set 7001: ", "my-set subject_b: "] {
        let line = line_starting(&out, run);
        assert!(
            line.contains("accelerometer check")
                && ["x ", "z ", "rot "].iter().all(|p| line.contains(p))
                && !line.contains("INCONSISTENT"),
            "{line}"
        );
    }
    let set = line_starting(&out, "my-set pd: 2 runs: ");
    assert!(
        set.contains(" parameters at a bound; at a bound: "),
        "{set}"
    );
    let last = closing_line(&out);
    assert!(
        last.starts_with("2 runs: ISO mean ")
            && last.contains(", mean-of-others ")
            && last.contains(", beats baseline on ")
            && last.contains(" of 2, ")
            && last.ends_with(" of 6 parameters at a bound"),
        "{last}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["runs"].as_array().unwrap().len(), 2);
    assert_eq!(r["unreadable_files"], 1);
    for row in r["runs"].as_array().unwrap() {
        let iso = row["iso"].as_f64().unwrap();
        let base = row["baseline_iso"].as_f64().unwrap();
        assert!(
            (0.0..=1.0).contains(&iso) && (0.0..=1.0).contains(&base),
            "{row}"
        );
        assert_eq!(row["beats_baseline"].as_bool().unwrap(), iso > base);
        assert_bound_probes(row);
        let checks = row["accelerometer_check"].as_array().unwrap();
        assert_eq!(checks.len(), 3, "{row}");
        for c in checks {
            let (res, sig) = (c["residual_rms"].as_f64(), c["signal_rms"].as_f64());
            assert!(
                res.zip(sig).is_some_and(|(r, s)| r >= 0.0 && r < 0.25 * s)
                    && c["inconsistent"] == false,
                "{c}"
            );
        }
        for k in ["measured", "fitted"] {
            let v = row["stretch_mm"][k].as_f64();
            assert!(
                v.is_some_and(|v| v.is_finite() && v.abs() < 500.0),
                "{k}: {row}"
            );
        }
    }
    assert!(plots.join("my-set_7001.svg").is_file());
    assert!(plots.join("my-set_subject_b.svg").is_file());
    let _ = std::fs::remove_dir_all(&dir);
}

/// Every parameter of report `row` at a bound carries its probe (one
/// simulation 1 % of the bound width inside, read `held` / `flat` /
/// `lower-inside` by its cost change against 1 % of the fit's cost); one off
/// its bounds carries none. Returns how many are at a bound.
fn assert_bound_probes(row: &serde_json::Value) -> usize {
    let mut n = 0;
    for p in row["parameters"].as_array().unwrap() {
        let probe = &p["bound_probe"];
        if p["at_bound"] != true {
            assert!(probe.is_null(), "{p}");
            continue;
        }
        n += 1;
        let (lo, hi) = (p["lo"].as_f64().unwrap(), p["hi"].as_f64().unwrap());
        let (v, inside) = (
            p["value"].as_f64().unwrap(),
            probe["inside"].as_f64().unwrap(),
        );
        let (change, cost) = (
            probe["cost_change"].as_f64().unwrap(),
            probe["cost"].as_f64().unwrap(),
        );
        let expect = if change > 0.01 * cost {
            "held"
        } else if change < -0.01 * cost {
            "lower-inside"
        } else {
            "flat"
        };
        assert!(
            lo < inside
                && inside < hi
                && ((inside - v).abs() / (hi - lo) - 0.01).abs() < 1e-9
                && probe["reading"] == expect,
            "{p}"
        );
    }
    n
}

/// A parameter at a bound is printed with why it is there (the probe's
/// reading and cost change), the folder line counts the readings, and the
/// report's summary has the same counts. Run 1637 (15 g) with a tiny
/// search budget ends with `k_p` and `tau` on their bounds.
#[test]
fn validate_nbdl_says_why_a_parameter_sits_at_a_bound() {
    let Some(sh) = shared() else { return };
    let folder = sh.join("data/nbdl-15g-frontal");
    if !folder.join("nbdl_15g_frontal_run1637.csv").is_file() {
        println!("SKIP: NBDL 15 g run 1637 not found");
        return;
    }
    let dir = std::env::temp_dir().join(format!("collic-validate-bounds-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let report = dir.join("report.json");
    let (code, out, err) = validate_pd_tiny(&folder, &report, &["--runs", "1637"]);
    assert_eq!(code, 0, "{out}\n{err}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let row = &r["runs"][0];
    let n = assert_bound_probes(row);
    assert!(n >= 1, "no parameter at a bound: {row}");
    let line = line_starting(&out, "nbdl-15g-frontal 1637 pd");
    let marked = ["(held ", "(flat ", "(lower-inside "]
        .iter()
        .map(|m| line.matches(&format!("* {m}")).count())
        .sum::<usize>();
    assert_eq!(marked, n, "{line}");
    let counts = &r["summary"][0]["summary"]["at_bound_readings"];
    let total: u64 = counts
        .as_object()
        .unwrap()
        .values()
        .map(|v| v.as_u64().unwrap())
        .sum();
    assert_eq!(total as usize, n, "{counts}");
    let set = line_starting(&out, "nbdl-15g-frontal pd: 1 runs: ");
    assert!(
        set.contains(" parameters at a bound; at a bound: "),
        "{set}"
    );
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run file with its `head_z_rel_t1_mm` column tripled: no longer the
/// double integral of the run's own accelerometers.
fn tripled_z(run: &str) -> String {
    let z = run
        .lines()
        .next()
        .and_then(|h| h.split(',').position(|c| c == "head_z_rel_t1_mm"))
        .expect("head_z_rel_t1_mm column");
    let lines: Vec<String> = run
        .lines()
        .enumerate()
        .map(|(i, l)| {
            let mut f: Vec<String> = l.split(',').map(str::to_string).collect();
            if i > 0 {
                f[z] = format!("{}", 3.0 * f[z].parse::<f64>().unwrap());
            }
            f.join(",")
        })
        .collect();
    lines.join("\n") + "\n"
}

/// The first line of `out` that starts with `prefix` (the test fails,
/// showing `out`, if there is none).
fn line_starting<'a>(out: &'a str, prefix: &str) -> &'a str {
    out.lines()
        .find(|l| l.starts_with(prefix))
        .unwrap_or_else(|| panic!("no line starting with `{prefix}`:\n{out}"))
}

/// The closing `N runs: ...` line of `collic validate nbdl` (empty if none).
fn closing_line(out: &str) -> &str {
    out.lines()
        .rev()
        .find(|l| l.contains(" runs: "))
        .unwrap_or_default()
}

/// `collic validate nbdl FOLDER --controller pd` with a tiny search budget
/// (these tests check what the command reports, not the fit) and a JSON
/// report, plus `extra` arguments.
fn validate_pd_tiny(
    folder: &std::path::Path,
    report: &std::path::Path,
    extra: &[&str],
) -> (i32, String, String) {
    let mut args = vec![
        "validate",
        "nbdl",
        folder.to_str().unwrap(),
        "--controller",
        "pd",
        "--swarm",
        "4",
        "--generations",
        "1",
        "--refine-iterations",
        "1",
        "-o",
        report.to_str().unwrap(),
    ];
    args.extend_from_slice(extra);
    collic(&args)
}

/// NBDL 8 g run 1596, passed through `edit`, written as `file` alone in a
/// fresh folder `<tmp>/collic-validate-<tag>-<pid>/<tag>`: returns the
/// scratch directory, the run folder and a report path in it; `None` (and
/// a SKIP line) without the shared data.
fn run1596_alone(
    tag: &str,
    file: &str,
    edit: impl Fn(&str) -> String,
) -> Option<(PathBuf, PathBuf, PathBuf)> {
    let sh = shared()?;
    let Ok(b) =
        std::fs::read_to_string(sh.join("data/nbdl-8g-frontal/nbdl_8g_frontal_run1596.csv"))
    else {
        println!("SKIP: NBDL 8 g run 1596 not found");
        return None;
    };
    let dir = std::env::temp_dir().join(format!("collic-validate-{tag}-{}", std::process::id()));
    let runs = dir.join(tag);
    std::fs::create_dir_all(&runs).unwrap();
    std::fs::write(runs.join(file), edit(&b)).unwrap();
    let report = dir.join("report.json");
    Some((dir, runs, report))
}

/// A run alone in its folder has no mean-of-others baseline: the run line
/// says so, the JSON has `baseline_iso` and `beats_baseline` null, and the
/// closing line counts it apart instead of as beaten; with its z channel
/// flagged and no other run to take a median from, its inclination is its
/// own estimate, and the command says that too.
#[test]
fn validate_nbdl_on_a_run_alone_in_its_folder_has_no_baseline() {
    let Some((dir, runs, report)) = run1596_alone("alone", "run7003.csv", tripled_z) else {
        return;
    };
    let (code, out, err) = validate_pd_tiny(&runs, &report, &[]);
    assert_eq!(code, 0, "{out}\n{err}");
    assert!(
        out.lines()
            .any(|l| l.starts_with("alone 7003: initial inclination ")
                && l.contains("its own estimate although")),
        "{out}"
    );
    let line = line_starting(&out, "alone 7003 pd");
    assert!(
        line.contains("no mean-of-others baseline") && !line.contains("beaten"),
        "{line}"
    );
    let last = closing_line(&out);
    assert!(
        last.starts_with("1 runs: ISO mean ")
            && last
                .contains("mean-of-others n/a, beats baseline on 0 of 0 (1 alone in their folder)"),
        "{last}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let row = &r["runs"][0];
    assert!(
        row["baseline_iso"].is_null() && row["beats_baseline"].is_null(),
        "{row}"
    );
    assert_eq!(row["tilt_source"], "estimate", "{row}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// `--seeds N` fits every run N times (seeds `--seed` .. `--seed + N - 1`)
/// and keeps the lowest cost: the report lists every seed's fit, the row is
/// the best seed's, its simulations are the total, and a line per run
/// shows the spread and which parameters sit on a bound in every seed.
/// `--seeds 0` is refused by name. Tiny search budget, so the seeds differ.
#[test]
fn validate_nbdl_with_seeds_keeps_the_lowest_cost_of_every_seed() {
    let Some((dir, runs, report)) = run1596_alone("seeds", "run1596.csv", str::to_string) else {
        return;
    };
    let (code, out, err) = validate_pd_tiny(&runs, &report, &["--seed", "5", "--seeds", "3"]);
    assert_eq!(code, 0, "{out}\n{err}");
    let line = line_starting(&out, "seeds 1596 pd: seeds 5-7: ISO ");
    assert!(line.contains("; at a bound in every seed: "), "{line}");
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    assert_eq!(r["settings"]["seeds"], 3, "{}", r["settings"]);
    let row = &r["runs"][0];
    let fits = row["seed_fits"].as_array().unwrap();
    let seeds: Vec<u64> = fits.iter().map(|f| f["seed"].as_u64().unwrap()).collect();
    assert_eq!(seeds, [5, 6, 7], "{row}");
    let cost = |f: &serde_json::Value| f["cost"].as_f64().unwrap();
    let best = fits
        .iter()
        .min_by(|a, b| cost(a).total_cmp(&cost(b)))
        .unwrap();
    assert!(
        (row["iso"].as_f64().unwrap() - best["iso"].as_f64().unwrap()).abs() < 1e-12,
        "the row is the lowest-cost seed's: {row}"
    );
    assert!(
        fits.iter().any(|f| cost(f) != cost(best)),
        "three seeds of a 4-particle, 1-generation swarm land apart: {row}"
    );
    let total: u64 = fits
        .iter()
        .map(|f| f["simulations"].as_u64().unwrap())
        .sum();
    assert_eq!(row["simulations"].as_u64(), Some(total), "{row}");
    let (code, out, err) = validate_pd_tiny(&runs, &report, &["--seeds", "0"]);
    assert_eq!(code, 2, "{out}\n{err}");
    assert!(err.contains("--seeds"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// A run whose head z displacement is not the double integral of its own
/// accelerometers (here: 1596's z channel tripled) fails its accelerometer
/// check, so `--tilt auto` does not estimate its inclination from those
/// displacements: it takes the median estimate of the folder's other runs
/// (1593 -2.7 deg and 1596 13.6 deg, docs/validation.md), says so, and the
/// report names the source. Tiny search budget: the test checks the
/// inclination, not the fit.
#[test]
fn validate_nbdl_does_not_estimate_the_inclination_from_a_flagged_channel() {
    let Some(sh) = shared() else { return };
    let src = sh.join("data/nbdl-8g-frontal");
    let dir = std::env::temp_dir().join(format!("collic-validate-tilt-{}", std::process::id()));
    let runs = dir.join("set");
    std::fs::create_dir_all(&runs).unwrap();
    let read = |n: u32| std::fs::read_to_string(src.join(format!("nbdl_8g_frontal_run{n}.csv")));
    let (Ok(a), Ok(b)) = (read(1593), read(1596)) else {
        println!("SKIP: NBDL 8 g runs 1593/1596 not found");
        return;
    };
    std::fs::write(runs.join("run7003.csv"), tripled_z(&b)).unwrap();
    std::fs::write(runs.join("run7001.csv"), a).unwrap();
    std::fs::write(runs.join("run7002.csv"), b).unwrap();
    let report = dir.join("report.json");
    let (code, out, err) = validate_pd_tiny(&runs, &report, &["--runs", "7003"]);
    assert_eq!(code, 0, "{out}\n{err}");
    let check = line_starting(&out, "set 7003: accelerometer check");
    assert!(
        check.contains(" INCONSISTENT") && !check.contains("g INCONSISTENT, z"),
        "only z is flagged: {check}"
    );
    assert!(
        out.lines()
            .any(|l| l.starts_with("set 7003: initial inclination ")
                && l.contains("median estimate of the folder's other runs")),
        "{out}"
    );
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&report).unwrap()).unwrap();
    let row = &r["runs"][0];
    assert_eq!(row["tilt_source"], "folder-median", "{row}");
    let tilt = row["tilt_deg"].as_f64().unwrap();
    assert!((tilt - 0.5 * (-2.7 + 13.6)).abs() < 0.15, "{tilt}");
    let _ = std::fs::remove_dir_all(&dir);
}
