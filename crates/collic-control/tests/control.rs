//! Integration tests: the papers' findings and bad input.

use collic_control::*;
use collic_sim::statics::{settle, SettleOptions};
use collic_sim::{simulate, ChannelSet, Response, SimModel};
use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::OnceLock;

fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

/// `$COLLIC_SHARED/data`, else the repository's `../shared/data` (so the
/// tests also run from a worktree elsewhere).
fn shared_data() -> PathBuf {
    std::env::var_os("COLLIC_SHARED")
        .map(PathBuf::from)
        .unwrap_or_else(|| root().join("../shared"))
        .join("data")
}

struct Fixture {
    model: SimModel,
    stim_init: Vec<f64>,
}

fn load_fixture(file: &str) -> Fixture {
    {
        let path = root().join("models").join(file);
        let m = collic_model::Model::load(&path).expect("models/hyoid-1.2.json");
        let model = SimModel::new(&m).expect("compile");
        let s = settle(
            &model,
            &SettleOptions {
                check_duration: 0.0,
                ..SettleOptions::default()
            },
        )
        .expect("settle");
        Fixture {
            model,
            stim_init: s.stim_init,
        }
    }
}

/// The published model (`models/hyoid-1.2.json`).
fn fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| load_fixture("hyoid-1.2.json"))
}

/// The impact variant (end-of-range stiffening), for the 15 g NBDL runs.
fn impact_fixture() -> &'static Fixture {
    static F: OnceLock<Fixture> = OnceLock::new();
    F.get_or_init(|| load_fixture("hyoid-1.2-impact.json"))
}

fn params(kv: &[(&str, f64)]) -> BTreeMap<String, f64> {
    kv.iter().map(|(k, v)| (k.to_string(), *v)).collect()
}

fn run(kind: ControllerKind, kv: &[(&str, f64)], sc: &Scenario) -> Response {
    let f = fixture();
    let mut c = build(kind, &params(kv), &f.model, &f.stim_init).expect("build");
    let mut o = sc.sim_options();
    o.channels = ChannelSet::minimal();
    o.channels.muscles = true;
    simulate(&f.model, &sc.motion, c.as_mut(), &o).expect("simulate")
}

fn peak_abs(v: &[f64]) -> f64 {
    v.iter().fold(0.0, |a, x| a.max(x.abs()))
}

fn err_of<T>(r: Result<T, ControlError>) -> String {
    match r {
        Ok(_) => panic!("expected an error"),
        Err(e) => e.to_string(),
    }
}

fn no_pids(ccr: f64) -> Vec<(&'static str, f64)> {
    let mut v = vec![("ccr", ccr)];
    for k in [
        "k_p_pitch",
        "k_d_pitch",
        "k_p_roll",
        "k_d_roll",
        "k_p_yaw",
        "k_d_yaw",
    ] {
        v.push((k, 0.0));
    }
    v
}

// ---------------------------------------------------------------- schema

#[test]
fn registry_schemas_are_complete_and_build_with_defaults() {
    let f = fixture();
    for (kind, specs) in registry() {
        assert_eq!(kind.name().parse::<ControllerKind>().unwrap(), kind);
        let mut names = std::collections::BTreeSet::new();
        for s in &specs {
            assert!(
                names.insert(s.name.clone()),
                "{kind}: duplicate `{}`",
                s.name
            );
            assert!(
                s.name
                    .chars()
                    .all(|c| c.is_ascii_lowercase() || c.is_ascii_digit() || c == '_'),
                "{kind}: `{}` is not snake_case",
                s.name
            );
            assert!(
                s.admits(s.default),
                "{kind}: default of `{}` outside its bounds",
                s.name
            );
            assert!(!s.unit.is_empty() && !s.description.is_empty());
        }
        build(kind, &BTreeMap::new(), &f.model, &f.stim_init)
            .unwrap_or_else(|e| panic!("{kind}: {e}"));
    }
    // Paper values as defaults.
    let d =
        |k: ControllerKind, n: &str| schema(k).into_iter().find(|s| s.name == n).unwrap().default;
    assert_eq!(d(ControllerKind::Pd, "k_p"), 0.448);
    assert_eq!(d(ControllerKind::Reflex, "tau"), 0.1084);
    assert_eq!(d(ControllerKind::VcrCcr, "k_p_vcr"), 0.29);
    assert_eq!(d(ControllerKind::VcrCcr, "flexor_gain"), 5.0);
}

#[test]
fn bad_controller_input_names_the_field() {
    let f = fixture();
    let e = err_of("pid".parse::<ControllerKind>());
    assert!(e.contains("`pid`") && e.contains("pid-ccr"), "{e}");
    let e = err_of(build(
        ControllerKind::Pd,
        &params(&[("kp", 1.0)]),
        &f.model,
        &f.stim_init,
    ));
    assert!(e.contains("`kp`") && e.contains("k_p"), "{e}");
    let e = err_of(build(
        ControllerKind::Pd,
        &params(&[("k_p", 9.0)]),
        &f.model,
        &f.stim_init,
    ));
    assert!(e.contains("`k_p`") && e.contains("outside"), "{e}");
    let e = err_of(build(
        ControllerKind::Reflex,
        &params(&[("tau", f64::NAN)]),
        &f.model,
        &f.stim_init,
    ));
    assert!(e.contains("`tau`"), "{e}");
    let e = err_of(build(
        ControllerKind::Passive,
        &params(&[("level", 0.1)]),
        &f.model,
        &f.stim_init,
    ));
    assert!(e.contains("`level`") && e.contains("no parameters"), "{e}");
    let e = err_of(build(
        ControllerKind::Pd,
        &BTreeMap::new(),
        &f.model,
        &[0.0; 3],
    ));
    assert!(e.contains("stim_init"), "{e}");
    let mut bad = f.stim_init.clone();
    bad[5] = 1.5;
    let e = err_of(build(ControllerKind::Pd, &BTreeMap::new(), &f.model, &bad));
    assert!(e.contains("stim_init[5]"), "{e}");
    // Per-group overrides inherit, and can be set.
    let p = Params::resolve(
        "pd",
        &schema(ControllerKind::Pd),
        &params(&[("k_p", 0.3), ("k_p_hyoid", 0.0)]),
    )
    .unwrap();
    assert_eq!(p.get("k_p_flexors"), 0.3);
    assert_eq!(p.get("k_p_hyoid"), 0.0);
}

// ---------------------------------------------------------------- recruitment

#[test]
fn recruitment_vectors_are_decoupled_and_reported() {
    let f = fixture();
    let c = build_pid_ccr(&BTreeMap::new(), &f.model, &f.stim_init).unwrap();
    let r = &c.recruitment;
    println!(
        "flexor factor {:.3}, extensor factor {:.3}",
        r.flexor_factor, r.extensor_factor
    );
    for v in r.vectors() {
        println!(
            "{:10} {:2} muscles, moment [pitch {:8.3}, roll {:8.3}, yaw {:8.3}] N m, off-axis ratio {:.3}",
            v.name, v.muscles, v.moment[0], v.moment[1], v.moment[2], v.residual_ratio
        );
        assert!(v.coefficients.iter().all(|c| (0.0..=1.0).contains(c)));
    }
    let [ext, flex] = &r.axes[0];
    assert!(ext.moment[0] > 0.0 && flex.moment[0] < 0.0);
    assert!(
        ext.residual_ratio < 0.01 && flex.residual_ratio < 0.01,
        "pitch vectors must be pure"
    );
    // Roll: the flexor/extensor compensation nulls the pitch moment.
    for v in &r.axes[1] {
        assert!(
            v.moment[0].abs() < 0.01 * v.moment[1].abs(),
            "{}: pitch residual",
            v.name
        );
    }
    assert!(r.axes[1][0].moment[1] > 0.0 && r.axes[1][1].moment[1] < 0.0);
    assert!(r.axes[2][0].moment[2] > 0.0 && r.axes[2][1].moment[2] < 0.0);
    // CCR: zero net moment (relative to what its muscles produce one by one).
    assert!(
        r.ccr.residual_ratio < 1e-3,
        "ccr residual {}",
        r.ccr.residual_ratio
    );
    assert!(r.ccr.muscles > 50);
}

// ---------------------------------------------------------------- papers

/// Postural-control paper, JARI 3.6 g: with the PIDs off, peak head
/// rotation relative to T1 falls monotonically as CCR rises 0..80%.
#[test]
fn jari_ccr_sweep_reduces_peak_rotation_monotonically() {
    let sc = Scenario::builtin("jari-rear-3.6g", &BTreeMap::new()).unwrap();
    let mut peaks = vec![];
    for ccr in [0.0, 0.2, 0.4, 0.6, 0.8] {
        let r = run(ControllerKind::PidCcr, &no_pids(ccr), &sc);
        let fl = sc.measure("head_flexion_rel_t1_deg", &r).unwrap();
        peaks.push(peak_abs(&fl));
    }
    println!("JARI peak |head rotation rel T1| (deg) for CCR 0/20/40/60/80%: {peaks:.2?}");
    assert!(peaks.windows(2).all(|w| w[1] < w[0]), "{peaks:?}");
    assert!(peaks[0] > 2.0 * peaks[4]);
}

/// DiL paper, Table 1 PD values: stable over 10 s of braking.
///
/// "Stable" here means bounded and not growing, not decaying to rest: on
/// HYOID the 103 ms sensor delay of the muscle-length loop leaves a
/// ~3.5 Hz nodding limit cycle (pitch1 and pitch2 in antiphase, the two
/// neck levels S-bending), about 9.5 deg peak-to-peak head rotation
/// relative to T1 from 9 s on. It is the controller's delay, not the
/// implausible file vertebral inertias (diag(0.02, 0.08, 0.02) kg m^2 per
/// vertebra): with the same gains and tau = 0 the oscillation is gone,
/// while the realistic inertias of `hyoid-1.2-impact.json` only shrink it
/// (to ~3.5 deg peak-to-peak at ~3.9 Hz). The DiL paper tuned these gains
/// on a Madymo head-neck model, not HYOID.
#[test]
fn pd_table1_is_stable_for_10_s_of_dil_braking() {
    let sc = Scenario::builtin("dil-braking", &params(&[("duration", 10.0)])).unwrap();
    let r = run(
        ControllerKind::Pd,
        &[("k_p", 0.448), ("k_d", 0.05), ("tau", 0.1032)],
        &sc,
    );
    let dx = sc.measure("head_dx_platform_m", &r).unwrap();
    let fl = r.channel("head_flexion_rel_t1_deg").unwrap();
    assert_eq!(dx.len(), 10_001);
    assert!(dx.iter().chain(&fl).all(|x| x.is_finite()));
    let peak = peak_abs(&dx);
    let range = |v: &[f64]| {
        v.iter().cloned().fold(f64::MIN, f64::max) - v.iter().cloned().fold(f64::MAX, f64::min)
    };
    let tail = peak_abs(&dx[7000..]);
    let (r_mid, r_end) = (range(&fl[4000..7000]), range(&fl[7000..]));
    println!(
        "PD Table 1, dil-braking 10 s: peak |dx| {peak:.4} m, last 3 s |dx| <= {tail:.4} m; \
         flexion range 4-7 s {r_mid:.2} deg, 7-10 s {r_end:.2} deg (final {:.2} deg)",
        fl[10_000]
    );
    assert!(peak < 0.1, "head x excursion {peak} m");
    // Stable: bounded, the head back over the platform, and the remaining
    // ~3.5 Hz nodding (see above) not growing.
    assert!(tail < 0.01, "head x does not return: {tail} m");
    assert!(
        peak_abs(&fl[4000..]) < 20.0 && r_end <= 1.1 * r_mid,
        "growing: {r_mid} -> {r_end} deg"
    );
    // The nodding is the delay's: without it the same gains settle.
    let r0 = run(
        ControllerKind::Pd,
        &[("k_p", 0.448), ("k_d", 0.05), ("tau", 0.0)],
        &sc,
    );
    let fl0 = r0.channel("head_flexion_rel_t1_deg").unwrap();
    println!(
        "PD Table 1 gains with tau = 0: flexion range 7-10 s {:.3} deg",
        range(&fl0[7000..])
    );
    assert!(range(&fl0[7000..]) < 0.1 * r_end.max(1.0));
    // Also for the second subject.
    let r = run(
        ControllerKind::Pd,
        &[("k_p", 0.360), ("k_d", 0.103), ("tau", 0.158)],
        &sc,
    );
    let dx = sc.measure("head_dx_platform_m", &r).unwrap();
    let fl = r.channel("head_flexion_rel_t1_deg").unwrap();
    println!(
        "PD subject 2: last 3 s |dx| <= {:.4} m, flexion range 4-7 s {:.2}, 7-10 s {:.2} deg",
        peak_abs(&dx[7000..]),
        range(&fl[4000..7000]),
        range(&fl[7000..])
    );
    assert!(
        peak_abs(&dx[7000..]) < 0.02 && range(&fl[7000..]) <= 1.1 * range(&fl[4000..7000]).max(0.1)
    );
}

/// DiL paper, Table 1 reflex values: on/off excitation and a higher mean
/// activation than the PD's (Fig. 6).
#[test]
fn reflex_is_on_off_with_higher_mean_activation_than_pd() {
    let f = fixture();
    let sc = Scenario::builtin("dil-braking", &BTreeMap::new()).unwrap();
    let rr = run(
        ControllerKind::Reflex,
        &[
            ("stim_max", 0.0896),
            ("delta_eps_lim", 0.0154),
            ("tau", 0.1084),
        ],
        &sc,
    );
    let rp = run(ControllerKind::Pd, &[], &sc);
    let mut switching = 0;
    for (i, m) in f.model.muscles.iter().enumerate() {
        let u = rr
            .channel(&format!("muscle_{}_excitation", m.name))
            .unwrap();
        for x in &u {
            assert!(
                (x - f.stim_init[i]).abs() < 1e-12 || (x - 0.0896).abs() < 1e-12,
                "{}: excitation {x} is neither Stim_init nor Stim_max",
                m.name
            );
        }
        let changes = u.windows(2).filter(|w| w[0] != w[1]).count();
        if changes >= 2 {
            switching += 1;
        }
    }
    let (w0, w1) = (1200, 2200);
    let mean = |r: &Response| {
        let a = r.channel("activation_mean").unwrap();
        a[w0..=w1].iter().sum::<f64>() / (w1 - w0 + 1) as f64
    };
    let (mr, mp) = (mean(&rr), mean(&rp));
    println!("dil-braking 1.2-2.2 s mean activation: reflex {mr:.4}, PD {mp:.4}; {switching} muscles switch on and off");
    assert!(switching >= 4, "{switching}");
    assert!(mr > mp, "reflex {mr} vs PD {mp}");
}

struct Recorder {
    inner: VcrCcr,
    log: Vec<(f64, [[f64; 2]; 4], f64)>,
}

impl collic_sim::Controller for Recorder {
    fn excite(&mut self, t: f64, s: &collic_sim::Sensors<'_>, u: &mut [f64]) {
        self.inner.excite(t, s, u);
        // The VCR's input: head rotation in space since the start.
        let a = self.inner.head_rotation(s);
        let mx = a.iter().fold(0.0f64, |m, x| m.max(x.abs()));
        self.log.push((t, self.inner.contributions(), mx));
    }
    fn init(
        &mut self,
        m: &SimModel,
        s: &collic_sim::Sensors<'_>,
    ) -> Result<(), collic_sim::SimError> {
        self.inner.init(m, s)
    }
    fn max_delay(&self) -> f64 {
        self.inner.max_delay()
    }
    fn states(&self) -> usize {
        self.inner.states()
    }
    fn state_rates(&mut self, t: f64, s: &collic_sim::Sensors<'_>, dz: &mut [f64]) {
        self.inner.state_rates(t, s, dz)
    }
}

/// Multidirectional paper on NBDL 15 g frontal (impact variant of the
/// model: the published one has no end-of-range stiffening), VCR on the
/// head rotation in space: flexors activate before extensors, VCR only
/// past 5 deg in space, onsets (activation 5% above Stim_init) within the
/// 55-99 ms the paper cites.
///
/// What holds on HYOID with the paper's gains: flexors first (CCR-driven,
/// 59-63 ms, inside 55-99 ms) and VCR zero below 5 deg. What does not:
/// the extensors are VCR-driven and start 98-109 ms, i.e. 4 of the 5 runs
/// are up to 10 ms past 99 ms (with the VCR on head-relative-to-T1
/// angles they were 104-121 ms); asserted here as "within 99 ms + 15 ms",
/// not as the paper's range. Measured on the excitation instead
/// (controller output 5% above Stim_init) it is the other way round:
/// extensors 88-99 ms, flexors 52-55 ms. Peak flexion overshoots the
/// measured one by 6-27 deg (bounded below).
#[test]
fn vcr_ccr_on_nbdl_frontal_flexors_first_vcr_after_5_deg() {
    let f = impact_fixture();
    let dir = shared_data().join("nbdl-15g-frontal");
    let anat = Anatomy::new(&f.model).unwrap();
    for run_no in 1635..=1639 {
        let sc =
            scenario::nbdl_frontal_from_csv(&dir.join(format!("nbdl_15g_frontal_run{run_no}.csv")))
                .unwrap();
        let mut rec = Recorder {
            inner: build_vcr_ccr(&BTreeMap::new(), &f.model, &f.stim_init).unwrap(),
            log: vec![],
        };
        let mut o = sc.sim_options();
        o.channels = ChannelSet::minimal();
        o.channels.muscles = true;
        let r = simulate(&f.model, &sc.motion, &mut rec, &o).unwrap();
        let thr = 5f64.to_radians();
        // VCR contributes nothing while every head angle is below 5 deg.
        for (t, c, mx) in &rec.log {
            if *mx <= thr {
                assert!(
                    c.iter().all(|g| g[1] == 0.0),
                    "run {run_no}: VCR active at t = {t} below 5 deg"
                );
            }
        }
        let t_thr = rec.log.iter().find(|x| x.2 > thr).map(|x| x.0).unwrap();
        let t_vcr = rec
            .log
            .iter()
            .find(|x| x.1.iter().any(|g| g[1] > 0.0))
            .map(|x| x.0)
            .unwrap();
        assert!(t_vcr >= t_thr);
        // Activation onsets of the monitored muscles.
        let time = r.channel("time_s").unwrap();
        let onset = |g: usize| {
            let m = &f.model.muscles[anat.monitored[g]].name;
            let a = r.channel(&format!("muscle_{m}_activation")).unwrap();
            a.iter()
                .position(|x| *x > a[0] + 0.05)
                .map(|i| time[i])
                .unwrap_or(f64::INFINITY)
        };
        let on: Vec<f64> = (0..4).map(onset).collect();
        let flex = on[0].min(on[1]);
        let ext = on[2].min(on[3]);
        let fl = sc.measure("head_roty_deg", &r).unwrap();
        let reference = sc.output.channels[0].reference.as_ref().unwrap();
        let peak = fl.iter().cloned().fold(f64::MIN, f64::max);
        let peak_meas = reference.v.iter().cloned().fold(f64::MIN, f64::max);
        // The measured head rotation in space passes 5 deg at:
        let t_meas = reference
            .t
            .iter()
            .zip(&reference.v)
            .find(|(_, v)| (**v - reference.v[0]).abs() > 5.0)
            .map(|(t, _)| *t)
            .unwrap_or(f64::NAN);
        // What drives the extensors at their onset: [ccr, vcr] of the
        // extensor groups (2, 3) at the last controller call before it.
        let at_ext = rec
            .log
            .iter()
            .rev()
            .find(|x| x.0 <= ext)
            .map(|x| [x.1[2], x.1[3]])
            .unwrap();
        // The same onset on the excitation (controller output) instead.
        let exc_onset = |g: usize| {
            rec.log
                .iter()
                .find(|x| x.1[g][0] + x.1[g][1] > 0.05)
                .map(|x| x.0)
                .unwrap_or(f64::INFINITY)
        };
        println!(
            "NBDL run {run_no}: 5 deg in space at {:.1} ms (measured {:.1} ms), VCR from {:.1} ms; \
             onsets (ms) LF {:.1} RF {:.1} LE {:.1} RE {:.1}; extensor [ccr, vcr] then {:.3?}; \
             excitation onsets (ms) LF {:.1} LE {:.1}; peak flexion {peak:.1} deg (measured {peak_meas:.1})",
            t_thr * 1e3,
            t_meas * 1e3,
            t_vcr * 1e3,
            on[0] * 1e3,
            on[1] * 1e3,
            on[2] * 1e3,
            on[3] * 1e3,
            at_ext,
            exc_onset(0) * 1e3,
            exc_onset(2) * 1e3
        );
        assert!(
            flex < ext,
            "run {run_no}: flexors {flex} after extensors {ext}"
        );
        // Flexors: the paper's range.
        for g in [0, 1] {
            assert!(
                (0.055..=0.099).contains(&on[g]),
                "run {run_no}: flexor group {g} onset {} s outside 55-99 ms",
                on[g]
            );
        }
        // Extensors: only after the VCR switches on (5 deg in space), and
        // late by at most 15 ms against the paper's 99 ms (see above).
        for g in [2, 3] {
            assert!(
                on[g] >= t_vcr && on[g] <= 0.099 + 0.015,
                "run {run_no}: extensor group {g} onset {} s (VCR from {t_vcr} s)",
                on[g]
            );
        }
        assert!(
            peak > 0.0 && (peak - peak_meas).abs() < 30.0,
            "run {run_no}: peak flexion {peak} deg vs measured {peak_meas}"
        );
    }
}

#[test]
fn open_loop_patterns_follow_the_paper() {
    let f = fixture();
    let a = Anatomy::new(&f.model).unwrap();
    let sc = Scenario::builtin("lateral-pulse", &params(&[("peak_g", 4.0)])).unwrap();
    let mma = run(ControllerKind::Mma, &[], &sc);
    let cma = run(ControllerKind::Cma, &[], &sc);
    let time = mma.channel("time_s").unwrap();
    let flexor = a.with_role(Role::Flexor)[0];
    let extensor = a.with_role(Role::Extensor)[0];
    let u = |r: &Response, i: usize| {
        r.channel(&format!("muscle_{}_excitation", f.model.muscles[i].name))
            .unwrap()
    };
    let (um, ucf, uce) = (u(&mma, extensor), u(&cma, flexor), u(&cma, extensor));
    for (k, t) in time.iter().enumerate() {
        let on = *t >= 0.074 - 1e-12;
        let in_mma = on && *t < 0.174 - 1e-12;
        assert_eq!(um[k] == 1.0, in_mma, "MMA at {t}");
        if on {
            assert_eq!(ucf[k], 1.0);
            assert!((uce[k] - 0.2f64.max(f.stim_init[extensor])).abs() < 1e-12);
        }
    }
}

// ---------------------------------------------------------------- scenarios

#[test]
fn builtin_scenarios_validate_and_round_trip_as_json() {
    for name in scenario::BUILTINS {
        // The NBDL points need the markers of the impact variant.
        let (s, f) = if name == "nbdl-frontal" {
            (
                scenario::nbdl_frontal_from_csv(
                    &shared_data().join("nbdl-15g-frontal/nbdl_15g_frontal_run1635.csv"),
                )
                .unwrap(),
                impact_fixture(),
            )
        } else {
            (
                Scenario::builtin(name, &BTreeMap::new()).unwrap(),
                fixture(),
            )
        };
        s.validate_for(&f.model)
            .unwrap_or_else(|e| panic!("{name}: {e}"));
        let text = serde_json::to_string(&s).unwrap();
        let back = Scenario::from_json(&text).unwrap_or_else(|e| panic!("{name}: {e}"));
        assert_eq!(back.duration, s.duration);
        assert_eq!(back.output, s.output);
        assert_eq!(back.motion.coordinates.len(), s.motion.coordinates.len());
    }
    let e = err_of(Scenario::builtin(
        "lateral-pulse",
        &params(&[("peak_g", 8.0)]),
    ));
    assert!(e.contains("`peak_g`"), "{e}");
    let e = err_of(Scenario::builtin("rear-4g", &BTreeMap::new()));
    assert!(e.contains("rear-4g") && e.contains("jari-rear-3.6g"), "{e}");
}

const NBDL_HEADER: &str =
    "time_s,t1_ax_g,t1_x_mm,t1_z_mm,t1_roty_deg,head_x_rel_t1_mm,head_z_rel_t1_mm,head_roty_deg";

/// An NBDL run file: `rows` of eight values after the header.
fn nbdl_csv(rows: &[&str]) -> String {
    format!("{NBDL_HEADER}\n{}\n", rows.join("\n"))
}

#[test]
fn bad_scenario_input_names_the_field() {
    let ok = [
        "0,0,0,0,0,0,0,0",
        "0.001,1,0,0,0,0,0,0",
        "0.002,1,1,0,0,1,0,1",
    ];
    let parse = |csv: &str| scenario::nbdl_frontal_from_str(csv, "run.csv");
    // Missing column: file, line 1 and the column.
    let csv = nbdl_csv(&ok).replace(",head_roty_deg", "");
    let csv = csv.replace(",1\n", "\n").replace(",0\n", "\n");
    let e = err_of(parse(&csv));
    assert!(
        e.contains("run.csv, line 1, column `head_roty`")
            && e.contains("missing")
            && e.contains("head_roty_deg"),
        "{e}"
    );
    // A unit that is not in the header, and a unit of the wrong kind.
    let e = err_of(parse(&nbdl_csv(&ok).replace("t1_x_mm", "t1_x")));
    assert!(
        e.contains("line 1, column `t1_x`") && e.contains("no unit") && e.contains("t1_x_mm"),
        "{e}"
    );
    let e = err_of(parse(&nbdl_csv(&ok).replace("t1_x_mm", "t1_x_deg")));
    assert!(
        e.contains("column `t1_x_deg`") && e.contains("not a unit of `t1_x`"),
        "{e}"
    );
    // Non-monotonic time: line 4 (header = line 1).
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.002,1,0,0,0,0,0,0",
        "0.001,1,0,0,0,0,0,0",
    ])));
    assert!(
        e.contains("line 4, column `time_s`") && e.contains("increase"),
        "{e}"
    );
    // NaN, not a number, empty value.
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,NaN,0,0,0,0,0,0",
        "0.002,1,1,0,0,1,0,1",
    ])));
    assert!(
        e.contains("line 3, column `t1_ax_g`") && e.contains("NaN"),
        "{e}"
    );
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,x,0,0,0,0,0,0",
        "0.002,1,1,0,0,1,0,1",
    ])));
    assert!(
        e.contains("line 3, column `t1_ax_g`") && e.contains("not a number"),
        "{e}"
    );
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,1,,0,0,0,0,0",
        "0.002,1,1,0,0,1,0,1",
    ])));
    assert!(
        e.contains("line 3, column `t1_x_mm`") && e.contains("empty"),
        "{e}"
    );
    // Too few and too many values (trailing separators).
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,1,0,0,0,0",
        "0.002,1,1,0,0,1,0,1",
    ])));
    assert!(
        e.contains("line 3, column `head_z_rel_t1_mm`") && e.contains("missing value"),
        "{e}"
    );
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,1,0,0,0,0,0,0,,",
        "0.002,1,1,0,0,1,0,1",
    ])));
    assert!(e.contains("line 3") && e.contains("trailing values"), "{e}");
    // Trailing padding: rows of zeros after the motion.
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,1,1,0,0,1,0,1",
        "0.002,0,0,0,0,0,0,0",
        "0.003,0,0,0,0,0,0,0",
    ])));
    assert!(
        e.contains("run.csv, line 4") && e.contains("trailing padding") && e.contains("lines 4-5"),
        "{e}"
    );
    // A record that does not start at 0 s, late or with pre-trigger samples.
    for (first, rest) in [("0.001", ["0.002", "0.003"]), ("-0.001", ["0", "0.001"])] {
        let e = err_of(parse(&nbdl_csv(&[
            &format!("{first},0,0,0,0,0,0,0"),
            &format!("{},1,0,0,0,0,0,0", rest[0]),
            &format!("{},1,1,0,0,1,0,1", rest[1]),
        ])));
        assert!(
            e.contains("run.csv: time") && e.contains("must start at 0 s"),
            "{e}"
        );
    }
    // Non-uniform steps.
    let e = err_of(parse(&nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,1,0,0,0,0,0,0",
        "0.003,1,1,0,0,1,0,1",
    ])));
    assert!(
        e.contains("line 4, column `time_s`") && e.contains("uniform"),
        "{e}"
    );
    // Units are converted: the same run in m, rad, m/s^2 and ms.
    let si = "time_ms,t1_ax_m_s2,t1_x_m,t1_z_m,t1_roty_rad,head_x_rel_t1_m,head_z_rel_t1_m,head_roty_rad\n\
              0,0,0,0,0,0,0,0\n1,9.80665,0,0,0,0,0,0\n2,9.80665,0.001,0,0,0.001,0,0.017453292519943295\n";
    let a = collic_control::nbdl::RunFile::parse(&nbdl_csv(&ok), "a").unwrap();
    let b = collic_control::nbdl::RunFile::parse(si, "b").unwrap();
    for (name, va) in &a.columns {
        let vb = b.column(name).unwrap();
        for (x, y) in va.iter().zip(vb) {
            assert!((x - y).abs() < 1e-12, "{name}: {x} vs {y}");
        }
    }
    assert!((a.dt() - b.dt()).abs() < 1e-15);
    // Spreadsheet exports: a byte-order mark, CRLF line ends and quoted
    // fields read as the plain file.
    let plain = nbdl_csv(&ok);
    let quoted: Vec<String> = plain
        .lines()
        .map(|l| {
            l.split(',')
                .map(|f| format!("\"{f}\""))
                .collect::<Vec<_>>()
                .join(",")
        })
        .collect();
    let export = format!("\u{feff}{}\r\n", quoted.join("\r\n"));
    let c = collic_control::nbdl::RunFile::parse(&export, "c").unwrap();
    assert_eq!(a.columns, c.columns);
    assert_eq!(a.t, c.t);
    // Head relative to the sled instead of head minus T1: derived as
    // head - T1 (sled axes); a file with neither still names the column.
    let sled = "time_s,t1_ax_g,t1_x_mm,t1_z_mm,t1_roty_deg,head_x_mm,head_z_mm,head_roty_deg\n\
                0,0,0,0,0,0,0,0\n0.001,1,2,-1,0,5,3,0\n0.002,1,3,-2,1,7,1,1\n";
    let d = collic_control::nbdl::RunFile::parse(sled, "d").unwrap();
    for (name, want) in [
        ("head_x_rel_t1", [0.0, 0.003, 0.004]),
        ("head_z_rel_t1", [0.0, 0.004, 0.003]),
    ] {
        let got = d.column(name).unwrap();
        assert!(
            got.iter().zip(want).all(|(g, w)| (g - w).abs() < 1e-15),
            "{name}: {got:?}"
        );
    }
    let e = err_of(
        collic_control::nbdl::RunFile::parse(&sled.replace("head_z_mm", "head_y_mm"), "e")
            .map_err(ControlError::from),
    );
    assert!(
        e.contains("column `head_z_rel_t1`") && e.contains("missing"),
        "{e}"
    );
    // JSON: missing field, bad samples, NaN-like values, bad window.
    let good = serde_json::to_value(Scenario::builtin("jari-rear-3.6g", &BTreeMap::new()).unwrap())
        .unwrap();
    let mut v = good.clone();
    v.as_object_mut().unwrap().remove("duration");
    let e = err_of(Scenario::from_json(&v.to_string()));
    assert!(e.contains("duration"), "{e}");
    let mut v = good.clone();
    v["motion"]["coordinates"][0][1] = serde_json::json!({"type": "samples", "t": [0.0, 0.2, 0.1], "v": [0.0, 1.0, 2.0], "quantity": "acceleration"});
    let e = err_of(Scenario::from_json(&v.to_string()));
    assert!(
        e.contains("motion.spine_tx.t[2]") && e.contains("increase"),
        "{e}"
    );
    // NaN cannot be written in JSON; through the API it is caught by validate.
    let mut s = Scenario::builtin("jari-rear-3.6g", &BTreeMap::new()).unwrap();
    s.motion = s.motion.with(
        "spine_tx",
        collic_sim::Signal::Sin2Pulse {
            amplitude: f64::NAN,
            start: 0.0,
            duration: 0.1,
            quantity: collic_sim::Quantity::Acceleration,
        },
    );
    let e = err_of(s.validate());
    assert!(e.contains("motion.spine_tx.amplitude"), "{e}");
    let mut v = good.clone();
    v["window"]["end"] = serde_json::json!(5.0);
    let e = err_of(Scenario::from_json(&v.to_string()));
    assert!(e.contains("window"), "{e}");
    let mut v = good.clone();
    v["output"]["channels"] = serde_json::json!([]);
    assert!(err_of(Scenario::from_json(&v.to_string())).contains("output.channels"));
    let mut v = good;
    v["output"]["channels"][0]["terms"][0]["channel"] = serde_json::json!("head_pitch");
    let s = Scenario::from_json(&v.to_string()).unwrap();
    let e = err_of(s.validate_for(&fixture().model));
    assert!(
        e.contains("head_pitch") && e.contains("terms[0].channel"),
        "{e}"
    );
    let e = err_of(Scenario::from_json("{ not json"));
    assert!(e.contains("JSON"), "{e}");
}

#[test]
fn excitation_tables_from_csv() {
    let f = fixture();
    let t = build_table(
        "time_s,all,flexors\n0,0.1,0.2\n0.1,0.3,0.5\n",
        &f.model,
        &f.stim_init,
    )
    .unwrap();
    let a = Anatomy::new(&f.model).unwrap();
    let flex = a.with_role(Role::Flexor)[0];
    let ext = a.with_role(Role::Extensor)[0];
    assert_eq!(t.rows[1][flex], 0.5);
    assert_eq!(t.rows[1][ext], 0.3);
    let e = err_of(build_table(
        "time_s,flexorz\n0,0.1\n",
        &f.model,
        &f.stim_init,
    ));
    assert!(e.contains("flexorz"), "{e}");
    let e = err_of(build_table(
        "time_s,all\n0,0.1\n0,0.2\n",
        &f.model,
        &f.stim_init,
    ));
    assert!(e.contains("time_s") && e.contains("increase"), "{e}");
    let e = err_of(build_table("time_s,all\n0,NaN\n", &f.model, &f.stim_init));
    assert!(e.contains("`all`"), "{e}");
    let e = err_of(build_table("t,all\n0,0.1\n", &f.model, &f.stim_init));
    assert!(e.contains("time_s"), "{e}");
}

// ---------------------------------------------------------------- speed

/// Every controller (default parameters) runs the 3 s DiL braking scenario
/// (RK4 0.5 ms, minimal channels) to the end with finite states, the same
/// output rows as constant excitation and at least its steps. Its cost relative to constant excitation is a benchmark figure,
/// not a test: `collic bench --cases controllers`.
#[test]
fn every_controller_runs_dil_braking() {
    let f = fixture();
    let sc = Scenario::builtin("dil-braking", &BTreeMap::new()).unwrap();
    let mut o = sc.sim_options();
    o.channels = ChannelSet::minimal();
    let mut sim = collic_sim::Simulator::new(&f.model, o).unwrap();
    sim.set_motion(&sc.motion).unwrap();
    let mut base = collic_sim::ConstantExcitation {
        u: f.stim_init.clone(),
    };
    sim.run(&mut base).unwrap();
    let (steps, rows) = (sim.stats.steps, sim.take_response().rows());
    assert!(steps >= 6000, "{steps} steps for 3 s at 0.5 ms");
    for kind in ControllerKind::ALL {
        let mut c = build(kind, &BTreeMap::new(), &f.model, &f.stim_init).unwrap();
        let r = sim
            .run(c.as_mut())
            .unwrap_or_else(|e| panic!("{kind}: {e}"));
        assert_eq!(r.rows(), rows, "{kind}: output rows");
        for name in &f.model.q_names {
            let q = r.channel(&format!("q_{name}_rad")).unwrap();
            assert!(q.iter().all(|v| v.is_finite()), "{kind}: {name} not finite");
        }
        // A controller may add steps (its own breakpoints), never remove any.
        assert!(
            sim.stats.steps >= steps,
            "{kind}: {} steps",
            sim.stats.steps
        );
    }
}

// ---------------------------------------------------------------- TOML scenarios

fn scenario_file(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("scenarios")
        .join(name)
}

#[test]
fn toml_scenarios_load_like_json() {
    let f = fixture();
    let t = Scenario::load(&scenario_file("rear-sled-example.toml")).unwrap();
    let j = Scenario::load(&scenario_file("rear-sled-example.json")).unwrap();
    assert_eq!(t, j);
    t.validate_for(&f.model).unwrap();
    assert_eq!(t.output.channels.len(), 2);
    assert!(t.output.channels[1].reference.is_some());
    // Built-ins round-trip through TOML (sampled NBDL motion included).
    let mut all: Vec<Scenario> = scenario::BUILTINS
        .iter()
        .filter(|n| **n != "nbdl-frontal")
        .map(|n| Scenario::builtin(n, &BTreeMap::new()).unwrap())
        .collect();
    all.push(
        scenario::nbdl_frontal_from_csv(
            &shared_data().join("nbdl-15g-frontal/nbdl_15g_frontal_run1635.csv"),
        )
        .unwrap(),
    );
    for s in &all {
        let text = s.to_toml().unwrap_or_else(|e| panic!("{}: {e}", s.name));
        let back = Scenario::from_toml(&text).unwrap_or_else(|e| panic!("{}: {e}\n{text}", s.name));
        assert_eq!(back.output, s.output, "{}", s.name);
        assert_eq!(back.duration, s.duration);
        assert_eq!(back.window, s.window);
        assert_eq!(back.motion.coordinates.len(), s.motion.coordinates.len());
    }
    // The same simulation from either file.
    let r1 = run(ControllerKind::Passive, &[], &t);
    let r2 = run(ControllerKind::Passive, &[], &j);
    assert_eq!(
        t.measure("head_extension_deg", &r1).unwrap(),
        j.measure("head_extension_deg", &r2).unwrap()
    );
}

#[test]
fn bad_toml_scenarios_name_the_field() {
    let good = std::fs::read_to_string(scenario_file("rear-sled-example.toml")).unwrap();
    let e = err_of(Scenario::from_toml(&good.replace("duration = 0.3\n", "")));
    assert!(e.contains("TOML") && e.contains("duration"), "{e}");
    let e = err_of(Scenario::from_toml(&good.replace("end = 0.3", "end = 3.0")));
    assert!(e.contains("window"), "{e}");
    let e = err_of(Scenario::from_toml(
        &good.replace("t = [0.0, 0.1, 0.2, 0.3]", "t = [0.0, 0.2, 0.1, 0.3]"),
    ));
    assert!(
        e.contains("reference.t[2]") && e.contains("increase"),
        "{e}"
    );
    let e = err_of(Scenario::from_toml(
        &good.replace("amplitude = 35.3", "amplitude = nan"),
    ));
    assert!(e.contains("motion.spine_tx.amplitude"), "{e}");
    let e = err_of(Scenario::from_toml(
        &good.replace("type = \"constant\"", "type = \"ramp\""),
    ));
    assert!(e.contains("TOML") && e.contains("ramp"), "{e}");
    let e = err_of(Scenario::from_toml(
        &good.replace("[[output.channels]]", "[[output.chanels]]"),
    ));
    assert!(e.contains("channels"), "{e}");
    let e = err_of(Scenario::from_toml("name = "));
    assert!(e.contains("TOML"), "{e}");
    // By extension; missing files and other extensions are named.
    let e = err_of(Scenario::load(&scenario_file("rear-sled-example.yaml")));
    assert!(
        e.contains("rear-sled-example.yaml") && e.contains(".toml"),
        "{e}"
    );
    let e = err_of(Scenario::load(&scenario_file("missing.toml")));
    assert!(
        e.contains("missing.toml") && e.contains("cannot read"),
        "{e}"
    );
}
// ---------------------------------------------------------------- NBDL runs

fn nbdl_run(set: &str, run: u32) -> Option<PathBuf> {
    let p = shared_data().join(format!(
        "nbdl-{set}-frontal/nbdl_{set}_frontal_run{run}.csv"
    ));
    if p.is_file() {
        Some(p)
    } else {
        println!("SKIP: {} not found", p.display());
        None
    }
}

/// HYOID's `gndpitch` axis (the thorax origin) sits 0.36 m below C7-T1, so
/// rotating the thorax there by 20 deg moves T1 by over 10 cm: the NBDL
/// motion rotates about the T1 point instead.
#[test]
fn the_thorax_rotation_axis_sits_far_below_c7_t1() {
    let f = impact_fixture();
    let p = f.model.t1_point;
    let j = collic_model::variants::C7_T1_JOINT_IN_THORAX;
    assert!(
        (p.x - j[0]).abs() < 1e-9 && (p.y - j[1]).abs() < 1e-9,
        "{p:?}"
    );
    let r = (p.x * p.x + p.y * p.y).sqrt();
    assert!(r > 0.35, "{r}");
    let moved = 2.0 * r * 10f64.to_radians().sin();
    assert!(moved > 0.10, "20 deg about gndpitch moves T1 by {moved} m");
}

/// The model's T1 point follows the measured T1 in the inertial frame:
/// sled displacement + T1 x, T1 z, T1 rotation about the T1 point, on the
/// noisy run 1635 (T1 accelerometer spikes) too.
#[test]
fn nbdl_t1_follows_the_measured_t1_about_the_t1_point() {
    let Some(path) = nbdl_run("15g", 1635) else {
        return;
    };
    let f = impact_fixture();
    let run = collic_control::nbdl::RunFile::load(&path).unwrap();
    // The raw T1 x accelerometer spikes far beyond the sled pulse; the
    // derived sled acceleration is a clean 15-18 g pulse.
    let raw = run.column("t1_ax").unwrap();
    let raw_peak = raw.iter().cloned().fold(0.0f64, |m, a| m.max(a.abs())) / 9.80665;
    let t1 = collic_control::nbdl::t1_motion(&run, collic_model::variants::T1_AO_IN_THORAX, 0.0)
        .unwrap();
    let sled_peak = t1
        .sled_ax
        .iter()
        .cloned()
        .fold(0.0f64, |m, a| m.max(a.abs()))
        / 9.80665;
    assert!(
        raw_peak > 30.0 && (15.0..18.5).contains(&sled_peak),
        "raw {raw_peak} g, sled {sled_peak} g"
    );
    let sc = scenario::nbdl_frontal_from_csv(&path).unwrap();
    sc.validate_for(&f.model).unwrap();
    let mut o = sc.sim_options();
    o.channels = ChannelSet::all();
    let mut ctrl = collic_control::Passive;
    let r = simulate(&f.model, &sc.motion, &mut ctrl, &o).unwrap();
    let time = r.channel("time_s").unwrap();
    let (mx, my) = (
        r.channel("marker_t1_ao_x_m").unwrap(),
        r.channel("marker_t1_ao_y_m").unwrap(),
    );
    let rot = r.channel("t1_rotz_deg").unwrap();
    let dt = run.dt();
    let (x, z, q) = (
        run.column("t1_x").unwrap(),
        run.column("t1_z").unwrap(),
        run.column("t1_roty").unwrap(),
    );
    let mut worst = [0.0f64; 3];
    for (k, &t) in time.iter().enumerate() {
        let i = (t / dt).round() as usize;
        let ex = (mx[k] - mx[0] - t1.sled_x[i] - x[i]).abs();
        let ez = (my[k] - my[0] - z[i]).abs();
        let er = (-rot[k] - q[i].to_degrees()).abs();
        worst = [worst[0].max(ex), worst[1].max(ez), worst[2].max(er)];
    }
    // Differences are the CFC 60 filtering of the measured channels.
    assert!(
        worst[0] < 2e-3 && worst[1] < 2e-3 && worst[2] < 0.5,
        "{worst:?}"
    );
    // The C7-T1 joint centre, 6 mm away, moves with the T1 point (rigid
    // thorax rotating about it), not 10 cm away.
    let jx = r.channel("t1_x_m").unwrap();
    let drift = jx
        .iter()
        .zip(&mx)
        .map(|(a, b)| ((a - jx[0]) - (b - mx[0])).abs())
        .fold(0.0f64, f64::max);
    assert!(drift < 5e-3, "{drift}");
}

/// Head points: the ear-canal point is the head CG minus (8, 31) mm in the
/// skull frame; the channels of `head=ao` differ from `head=cg` by that
/// offset rotated with the head, and both references are the file's.
#[test]
fn nbdl_named_points_differ_by_the_rotated_offset() {
    let Some(path) = nbdl_run("8g", 1590) else {
        return;
    };
    let f = impact_fixture();
    let run = collic_control::nbdl::RunFile::load(&path).unwrap();
    let cg = collic_control::nbdl::scenario(&run, &Default::default()).unwrap();
    let ao = collic_control::nbdl::scenario(
        &run,
        &collic_control::nbdl::NbdlOptions {
            head: collic_control::nbdl::HeadPoint::Ao,
            ..Default::default()
        },
    )
    .unwrap();
    assert_eq!(
        cg.output.channels[1].reference,
        ao.output.channels[1].reference
    );
    let mut o = cg.sim_options();
    o.channels = ChannelSet::all();
    let mut ctrl = collic_control::Passive;
    let r = simulate(&f.model, &cg.motion, &mut ctrl, &o).unwrap();
    let (xc, zc) = (
        cg.measure("head_x_rel_t1_mm", &r).unwrap(),
        cg.measure("head_z_rel_t1_mm", &r).unwrap(),
    );
    let (xa, za) = (
        ao.measure("head_x_rel_t1_mm", &r).unwrap(),
        ao.measure("head_z_rel_t1_mm", &r).unwrap(),
    );
    let rotz = r.channel("head_rotz_deg").unwrap();
    let h = collic_model::variants::HEAD_AO_IN_SKULL;
    let (dx, dy) = (h[0] - 0.0173, h[1] - 0.063);
    for k in 0..r.rows() {
        let (s, c) = rotz[k].to_radians().sin_cos();
        // Offset AO - CG in ground, relative to its initial value (mm).
        let ox = 1000.0 * (c * dx - s * dy - dx);
        let oy = 1000.0 * (s * dx + c * dy - dy);
        assert!(
            (xa[k] - xc[k] - ox).abs() < 1e-3,
            "row {k}: {} vs {ox}",
            xa[k] - xc[k]
        );
        assert!((za[k] - zc[k] - oy).abs() < 1e-3, "row {k}");
    }
}

/// Every run of the three public folders parses, and `set=..,run=..`,
/// `run=..` and `file=..` find the same run.
#[test]
fn nbdl_specs_find_every_run_present() {
    // The specs resolve folders through $COLLIC_SHARED (default ../shared
    // of the working directory, not of the repository).
    let dir = collic_control::nbdl::set_dir("12g");
    if std::env::var_os("COLLIC_SHARED").is_none() || !dir.is_dir() {
        println!("SKIP: {} not found (set COLLIC_SHARED)", dir.display());
        return;
    }
    let mut n = 0;
    for set in collic_control::nbdl::SETS {
        let files = collic_control::nbdl::run_files(&collic_control::nbdl::set_dir(set)).unwrap();
        for p in files {
            let run = collic_control::nbdl::run_number(&p).unwrap();
            let a = collic_control::nbdl::from_spec(&format!("set={set},run={run}"), None).unwrap();
            let b =
                collic_control::nbdl::from_spec(&format!("file={}", p.display()), None).unwrap();
            assert_eq!(a.output, b.output);
            n += 1;
        }
    }
    assert!(n >= 19, "{n} runs");
    let a = collic_control::nbdl::from_spec("run=1613", None).unwrap();
    assert!(a.description.contains("1613"));
    let e = err_of(collic_control::nbdl::from_spec("set=12g,run=1635", None));
    assert!(
        e.contains("run 1635 is not in") && e.contains("1607"),
        "{e}"
    );
    let e = err_of(collic_control::nbdl::from_spec(
        "set=12g,run=1607,head=ear",
        None,
    ));
    assert!(e.contains("head") && e.contains("cg"), "{e}");
    let e = err_of(collic_control::nbdl::from_spec(
        "set=12g,run=1607,colour=red",
        None,
    ));
    assert!(e.contains("colour"), "{e}");
}

/// Fitted on a model, a spec without `tilt` starts at the run's estimated
/// inclination, as `collic validate nbdl` does: its own estimate, or for a
/// run whose head displacement fails its accelerometer check (1613's z) the
/// median estimate of its folder's other runs. `tilt=DEG` wins, `tilt=auto`
/// is the same as no `tilt`, and `tilt=auto` without a model is an error.
#[test]
fn nbdl_specs_on_a_model_start_at_the_estimated_inclination() {
    use collic_control::nbdl::{self, from_spec, from_upload, NbdlOptions, RunFile};
    let (Some(p1596), Some(p1613)) = (nbdl_run("8g", 1596), nbdl_run("12g", 1613)) else {
        return;
    };
    let model = collic_model::Model::load(&root().join("models/hyoid-1.2-nbdl.json")).unwrap();
    let sim = SimModel::new(&model).unwrap();
    let v0 = nbdl::initial_vector(&sim, &NbdlOptions::default()).unwrap();
    let estimate = |p: &std::path::Path| {
        nbdl::estimate_tilt(&RunFile::load(p).unwrap(), v0)
            .unwrap()
            .to_degrees()
    };
    let est = estimate(&p1596);
    assert!((5.0..25.0).contains(&est), "{est}");
    let auto = from_spec("set=8g,run=1596", Some(&sim)).unwrap();
    let fixed = from_spec(&format!("set=8g,run=1596,tilt={est}"), None).unwrap();
    assert_eq!(
        auto.description,
        format!("{} (inclination estimated from the run)", fixed.description)
    );
    assert!(
        auto.description
            .contains(&format!("initial inclination {est:.1} deg")),
        "{}",
        auto.description
    );
    assert_eq!(
        from_spec("set=8g,run=1596,tilt=auto", Some(&sim))
            .unwrap()
            .description,
        auto.description
    );
    let zero = from_spec("set=8g,run=1596,tilt=0", Some(&sim)).unwrap();
    assert!(
        zero.description.contains("initial inclination 0.0 deg")
            && !zero.description.contains("estimated"),
        "{}",
        zero.description
    );
    let e = err_of(from_spec("set=8g,run=1596,tilt=auto", None));
    assert!(e.contains("tilt") && e.contains("needs the model"), "{e}");
    let e = err_of(from_spec("set=8g,run=1596,tilt=steep", None));
    assert!(e.contains("`steep` is neither"), "{e}");
    // 1613: the median estimate of the other 12 g runs that pass their check.
    let others: Vec<f64> = nbdl::run_files(p1613.parent().unwrap())
        .unwrap()
        .iter()
        .filter(|p| **p != p1613)
        .filter(|p| {
            nbdl::displacements_trusted(&nbdl::accelerometer_check(&RunFile::load(p).unwrap()))
        })
        .map(|p| estimate(p))
        .collect();
    assert!(others.len() >= 4, "{others:?}");
    let m = nbdl::median(others).unwrap();
    let sc = from_spec("set=12g,run=1613", Some(&sim)).unwrap();
    assert!(
        sc.description
            .contains(&format!("initial inclination {m:.1} deg"))
            && sc
                .description
                .contains("the median estimate of the folder's other runs"),
        "{}",
        sc.description
    );
    // An upload has no folder: its own estimate, said so.
    let bytes = std::fs::read(&p1596).unwrap();
    let up = from_upload(&bytes, "u.csv", "", "trace", "scenario", Some(&sim)).unwrap();
    assert!(
        up.description
            .ends_with("(inclination estimated from the run)")
            && up
                .description
                .contains(&format!("initial inclination {est:.1} deg")),
        "{}",
        up.description
    );
    let bytes = std::fs::read(&p1613).unwrap();
    let up = from_upload(&bytes, "u.csv", "", "trace", "scenario", Some(&sim)).unwrap();
    assert!(
        up.description
            .contains("its own estimate although a head displacement channel fails"),
        "{}",
        up.description
    );
}

/// A forward-inclined start (the subject's seated posture): the
/// stimulation settled with gravity in the inclined thorax frame holds the
/// head still until the pulse arrives; the upright `Stim_init` lets it drift.
#[test]
fn nbdl_inclined_start_is_held_by_the_inclined_stim_init() {
    let Some(path) = nbdl_run("8g", 1596) else {
        return;
    };
    let f = impact_fixture();
    let run = collic_control::nbdl::RunFile::load(&path).unwrap();
    let opts = collic_control::nbdl::NbdlOptions {
        tilt: 15f64.to_radians(),
        ..Default::default()
    };
    let sc = collic_control::nbdl::scenario(&run, &opts).unwrap();
    let g = collic_control::nbdl::initial_gravity(&f.model, &sc).unwrap();
    // Gravity seen by the neutral thorax tilted 15 deg forward: it points
    // forward by sin 15 deg.
    assert!(
        (g.x / 9.80665 - 15f64.to_radians().sin()).abs() < 1e-9,
        "{g:?}"
    );
    let mut tilted = f.model.clone();
    tilted.gravity = g;
    let held = settle(
        &tilted,
        &SettleOptions {
            check_duration: 0.0,
            ..Default::default()
        },
    )
    .unwrap()
    .stim_init;
    let mut o = sc.sim_options();
    o.duration = 0.03; // before the sled pulse (onset about 40 ms)
    let drift = |u: &[f64]| {
        let mut c = collic_sim::ConstantExcitation { u: u.to_vec() };
        let r = simulate(&f.model, &sc.motion, &mut c, &o).unwrap();
        let rel = r.channel("head_rotz_rel_t1_deg").unwrap();
        rel.iter().fold(0.0f64, |m, x| m.max((x - rel[0]).abs()))
    };
    let (d_held, d_upright) = (drift(&held), drift(&f.stim_init));
    assert!(
        d_held < 0.05 && d_upright > 4.0 * d_held,
        "held {d_held} deg, upright {d_upright} deg"
    );
}

/// An uploaded run file is its own scenario (the HTTP trace of
/// `nbdl-frontal`): the references are the file's head channels, and a
/// bad file or option names the request field `trace/<column>` or
/// `scenario/<option>` with the line.
#[test]
fn nbdl_uploads_build_the_scenario_and_name_request_fields() {
    use collic_control::nbdl::from_upload;
    let Some(path) = nbdl_run("12g", 1609) else {
        return;
    };
    let bytes = std::fs::read(&path).unwrap();
    let sc = from_upload(&bytes, "upload.csv", "head=ao", "trace", "scenario", None).unwrap();
    let from_file =
        collic_control::nbdl::from_spec(&format!("file={},head=ao", path.display()), None).unwrap();
    assert_eq!(sc.output, from_file.output);
    assert_eq!(sc.duration, from_file.duration);
    assert!(sc.description.contains("upload.csv"), "{}", sc.description);
    // A BOM is skipped.
    let mut bom = "\u{feff}".as_bytes().to_vec();
    bom.extend_from_slice(&bytes);
    assert!(from_upload(&bom, "u.csv", "", "trace", "scenario", None).is_ok());
    // Bad file: NaN on line 3 of column t1_ax_g.
    let csv = nbdl_csv(&[
        "0,0,0,0,0,0,0,0",
        "0.001,NaN,0,0,0,0,0,0",
        "0.002,1,1,0,0,1,0,1",
    ]);
    let e = from_upload(csv.as_bytes(), "u.csv", "", "traces/0", "scenario", None).unwrap_err();
    assert_eq!(e.field, "traces/0/t1_ax_g", "{e}");
    assert!(
        e.message.contains("line 3") && e.message.contains("NaN"),
        "{e}"
    );
    // Not UTF-8.
    let e = from_upload(&[0xff, 0xfe, 0x00], "u.csv", "", "trace", "scenario", None).unwrap_err();
    assert_eq!(e.field, "trace", "{e}");
    // Options: a server path is refused, unknown and bad values are named.
    for (params, field) in [
        ("file=/etc/passwd", "scenario/file"),
        ("run=1609", "scenario/run"),
        ("colour=red", "scenario/colour"),
        ("head=nose", "scenario/head"),
        ("tilt=x", "scenario/tilt"),
        ("duration=-1", "scenario/duration"),
    ] {
        let e = from_upload(&bytes, "u.csv", params, "trace", "scenario", None).unwrap_err();
        assert_eq!(e.field, field, "{params}: {e}");
    }
}

/// `models/hyoid-1.2-nbdl.json` is the `nbdl` variant of HYOID 1.2 with the
/// passive values its provenance records (so the shipped file and
/// `collic_model::variants::nbdl_with` cannot drift apart), and the
/// provenance names the runs, the objective, the seed and the command.
#[test]
fn the_shipped_nbdl_variant_is_nbdl_with_its_recorded_values() {
    use collic_model::variants::{nbdl_with, NbdlPassive};
    let shipped = collic_model::Model::load(&root().join("models/hyoid-1.2-nbdl.json")).unwrap();
    let base = collic_model::Model::load(&root().join("models/hyoid-1.2.json")).unwrap();
    let notes = &shipped.provenance.notes;
    let values = notes
        .iter()
        .find_map(|n| n.strip_prefix("NBDL passive properties: "))
        .expect("the passive values are recorded");
    let mut v = vec![];
    for name in NbdlPassive::NAMES {
        let x: f64 = values
            .split(", ")
            .find_map(|kv| kv.strip_prefix(&format!("{name} = ")))
            .unwrap_or_else(|| panic!("{name} recorded"))
            .trim_end_matches('.')
            .parse()
            .unwrap();
        v.push(x);
    }
    let regenerated = nbdl_with(&base, &NbdlPassive::from_slice(&v).unwrap(), &[]).unwrap();
    assert_eq!(shipped.bushings.len(), regenerated.bushings.len());
    // Values are recorded to 5 decimals: compare to that precision.
    let close = |a: f64, b: f64| (a - b).abs() <= 1e-4 * (1.0 + a.abs().max(b.abs()));
    for (a, b) in shipped.bushings.iter().zip(&regenerated.bushings) {
        for k in 0..3 {
            assert!(
                close(a.rotational_damping[k], b.rotational_damping[k]),
                "{}",
                a.name
            );
            let (ea, eb) = (
                a.end_of_range.as_ref().unwrap(),
                b.end_of_range.as_ref().unwrap(),
            );
            for (x, y) in [
                (ea.lower[k], eb.lower[k]),
                (ea.upper[k], eb.upper[k]),
                (ea.stiffness[k], eb.stiffness[k]),
                (ea.scale[k], eb.scale[k]),
            ] {
                assert!(close(x, y), "{}: {x} vs {y}", a.name);
            }
        }
    }
    assert_eq!(shipped.bodies, regenerated.bodies);
    // The version names the values: regenerated from the recorded values it
    // is the shipped one, and another value set gets another version.
    assert_eq!(shipped.version, regenerated.version);
    assert!(
        shipped.version.starts_with("1.2-nbdl.") && shipped.version.len() == "1.2-nbdl.".len() + 8,
        "{}",
        shipped.version
    );
    let mut other = v.clone();
    other[6] = if other[6] < 0.25 {
        other[6] * 1.5
    } else {
        other[6] / 1.5
    };
    let other = nbdl_with(&base, &NbdlPassive::from_slice(&other).unwrap(), &[]).unwrap();
    assert_ne!(other.version, shipped.version);
    let all = notes.join("\n");
    for must in [
        "NBDL passive fit: runs nbdl-8g-frontal/",
        "nbdl-12g-frontal/",
        "nbdl-15g-frontal/",
        "Objective: mean over the runs of 1 - ISO/TS 18571",
        "Seed 1; command: ",
        "validate nbdl-passive",
    ] {
        assert!(all.contains(must), "provenance lacks `{must}`");
    }
}

// ---------------------------------------------------------------- delayed read path

/// The excitations and state rates of a controller's law at one stage.
type Law<C> = fn(&C, f64, &collic_sim::Sensors<'_>, &mut [f64], &mut [f64]);

/// Runs `inner` and checks, at every stage, its excitations and state
/// rates bit for bit against `law`: the same control law with every
/// delayed signal read on its own (`Delayed::get`, the read path before
/// the one-pass reads).
struct PerSignal<C> {
    inner: C,
    law: Law<C>,
    u: Vec<f64>,
    dz: Vec<f64>,
    checked: usize,
    /// Stages with a non-zero state rate, and with one past the fourth
    /// (VCR-CCR: the VCR integrals, non-zero only while the VCR is on).
    nonzero: usize,
    nonzero_past_4: usize,
}

impl<C: collic_sim::Controller> collic_sim::Controller for PerSignal<C> {
    fn excite(&mut self, t: f64, s: &collic_sim::Sensors<'_>, u: &mut [f64]) {
        self.inner.excite(t, s, u);
        self.u.resize(u.len(), 0.0);
        self.dz.resize(self.inner.states(), 0.0);
        (self.law)(&self.inner, t, s, &mut self.u, &mut self.dz);
        for (i, (a, b)) in u.iter().zip(&self.u).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "t {t}: muscle {i}: {a} vs {b}");
        }
        self.checked += 1;
    }
    fn init(
        &mut self,
        m: &SimModel,
        s: &collic_sim::Sensors<'_>,
    ) -> Result<(), collic_sim::SimError> {
        self.inner.init(m, s)
    }
    fn max_delay(&self) -> f64 {
        self.inner.max_delay()
    }
    fn states(&self) -> usize {
        self.inner.states()
    }
    fn state_rates(&mut self, t: f64, s: &collic_sim::Sensors<'_>, dz: &mut [f64]) {
        self.inner.state_rates(t, s, dz);
        self.u.resize(s.layout.nm, 0.0);
        self.dz.resize(dz.len(), 0.0);
        (self.law)(&self.inner, t, s, &mut self.u, &mut self.dz);
        for (k, (a, b)) in dz.iter().zip(&self.dz).enumerate() {
            assert_eq!(a.to_bits(), b.to_bits(), "t {t}: state {k}: {a} vs {b}");
        }
        self.nonzero += usize::from(dz.iter().any(|v| *v != 0.0));
        self.nonzero_past_4 += usize::from(dz.iter().skip(4).any(|v| *v != 0.0));
    }
}

/// [`PidCcr`]'s law, each delayed signal read on its own.
fn pid_ccr_per_signal(
    c: &PidCcr,
    t: f64,
    s: &collic_sim::Sensors<'_>,
    u: &mut [f64],
    dz: &mut [f64],
) {
    let (l, d) = (s.layout, s.at_delay(c.tau));
    let r = c.reference();
    let e: [f64; 3] = std::array::from_fn(|k| r[k] - d.get(l.head_angle(k)));
    let w: [f64; 3] = std::array::from_fn(|k| d.get(l.head_rate(k)));
    let rate = [w[2], w[0], w[1]];
    u.copy_from_slice(&c.stim_init);
    for k in 0..3 {
        let g = c.gains[k];
        let lim = if g.k_i > 0.0 {
            1.0 / g.k_i
        } else {
            f64::INFINITY
        };
        let z = s.states[k];
        let saturated = (z >= lim && e[k] > 0.0) || (z <= -lim && e[k] < 0.0);
        dz[k] = if g.k_i > 0.0 && !saturated { e[k] } else { 0.0 };
        let integral = if g.k_i > 0.0 { z.clamp(-lim, lim) } else { 0.0 };
        let o = g.k_p * e[k] + g.k_i * integral - g.k_d * rate[k];
        if o == 0.0 || !o.is_finite() {
            continue;
        }
        let v = &c.recruitment.axes[k][if o > 0.0 { 0 } else { 1 }].coefficients;
        for (ui, ci) in u.iter_mut().zip(v) {
            *ui += o.abs() * ci;
        }
    }
    let cc = c.setpoint.at(t);
    if cc > 0.0 {
        for (ui, ci) in u.iter_mut().zip(&c.recruitment.ccr.coefficients) {
            *ui += cc * ci;
        }
    }
    for ui in u.iter_mut() {
        *ui = ui.clamp(0.0, 1.0);
    }
}

/// [`VcrCcr`]'s law, each delayed signal read on its own.
fn vcr_ccr_per_signal(
    c: &VcrCcr,
    _t: f64,
    s: &collic_sim::Sensors<'_>,
    u: &mut [f64],
    dz: &mut [f64],
) {
    let (g, l, d) = (c.gains, s.layout, s.at_delay(c.gains.tau));
    let r = c.reference();
    let ang: [f64; 3] = std::array::from_fn(|k| d.get(l.head_angle_ground(k)) - r[k]);
    let w: [f64; 3] = std::array::from_fn(|k| d.get(l.head_rate_ground(k)));
    let rate = [w[2], w[0], w[1]];
    let active = ang.iter().any(|a| a.abs() > g.vcr_threshold);
    u.copy_from_slice(&c.stim_init);
    for grp in 0..4 {
        let m = c.anatomy.monitored[grp];
        let l0 = s.initial[l.length(m)];
        let dl = d.get(l.length(m)) - l0;
        let [sp, sr] = c.vcr_sign[grp];
        let (stretch, stretch_rate) = (dl.abs(), dl.signum() * d.get(l.velocity(m)));
        let (e, de) = (sp * ang[0] + sr * ang[1], sp * rate[0] + sr * rate[1]);
        dz[grp] = stretch;
        dz[4 + grp] = if active { e } else { 0.0 };
        let ccr = g.ccr.k_p * stretch + g.ccr.k_i * s.states[grp] + g.ccr.k_d * stretch_rate;
        let vcr = if active {
            g.vcr.k_p * e + g.vcr.k_i * s.states[4 + grp] + g.vcr.k_d * de
        } else {
            0.0
        };
        let mult = if c.anatomy.role[m] == Role::Flexor {
            g.flexor_gain
        } else {
            1.0
        };
        let (cc, v) = (
            (mult * ccr).clamp(0.0, g.ccr_cap),
            (mult * vcr).clamp(0.0, g.vcr_cap),
        );
        for &i in &c.anatomy.groups[grp] {
            u[i] = (c.stim_init[i] + cc + v).clamp(0.0, 1.0);
        }
    }
}

/// PID-CCR and VCR-CCR read their delayed head (and monitored-muscle)
/// signals in one pass per delay; their excitations and state rates at
/// every stage of a dil-braking run are those of the per-signal reads, bit
/// for bit (with the integral terms and the VCR on, at a delay inside the
/// history and at none).
#[test]
fn head_angle_controllers_read_like_per_signal_reads() {
    let f = fixture();
    let sc = Scenario::builtin("dil-braking", &BTreeMap::new()).unwrap();
    let mut o = sc.sim_options();
    o.dt = 2e-3;
    o.output_interval = 2e-3;
    o.channels = ChannelSet::minimal();
    for tau in [0.0, 0.0213] {
        let p = params(&[
            ("tau", tau),
            ("k_i_pitch", 2.0),
            ("k_i_roll", 2.0),
            ("k_i_yaw", 2.0),
        ]);
        let mut c = PerSignal {
            inner: build_pid_ccr(&p, &f.model, &f.stim_init).unwrap(),
            law: pid_ccr_per_signal,
            u: vec![],
            dz: vec![],
            checked: 0,
            nonzero: 0,
            nonzero_past_4: 0,
        };
        simulate(&f.model, &sc.motion, &mut c, &o).unwrap();
        assert!(c.checked > 1000 && c.nonzero > 100, "pid-ccr tau {tau}");
        let p = params(&[
            ("tau", tau),
            ("vcr_threshold", 1e-4),
            ("k_i_vcr", 1.0),
            ("k_i_ccr", 10.0),
        ]);
        let mut c = PerSignal {
            inner: build_vcr_ccr(&p, &f.model, &f.stim_init).unwrap(),
            law: vcr_ccr_per_signal,
            u: vec![],
            dz: vec![],
            checked: 0,
            nonzero: 0,
            nonzero_past_4: 0,
        };
        simulate(&f.model, &sc.motion, &mut c, &o).unwrap();
        assert!(c.checked > 1000 && c.nonzero > 100, "vcr-ccr tau {tau}");
        assert!(
            c.nonzero_past_4 > 100,
            "vcr-ccr tau {tau}: VCR on in {} stages",
            c.nonzero_past_4
        );
    }
}
