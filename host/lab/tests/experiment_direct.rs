//! The direct plant mode of `modrob_lab::experiment` (issue 7, "Proof"): with an exact model ID's
//! error follows the designed linear error dynamics and converges to ~0; PBAFC beats PB with
//! zero initial friction and its β̂ moves towards the plant's true friction; runs are
//! deterministic for a seed; instability stops a run early; bad specs are refused.

use modrob_lab::experiment::{
    self, Column, ControllerChoice, ExperimentError, ExperimentSpec, PlantFriction, Sensing,
    VelocitySource,
};
use modrob_model::control::{FrictionInit, FrictionVelocity};

fn lwa4p() -> std::path::PathBuf {
    std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../data/modules/schunk-lwa4p.toml"
    ))
}

fn spec(assembly: &str, c: ControllerChoice, duration_s: f64) -> ExperimentSpec {
    let mut s = ExperimentSpec::from_file(&lwa4p(), assembly, c).unwrap();
    s.duration_s = duration_s;
    s
}

/// The plant is the model: nominal friction, true state, friction at the measured velocity with
/// the plant's own Coulomb smoothing (0.01 rad/s).
fn exact(mut s: ExperimentSpec) -> ExperimentSpec {
    s.plant_friction = PlantFriction::Nominal;
    s.sensing = Sensing::Exact;
    s.velocity = VelocitySource::Measured;
    s.friction_velocity = FrictionVelocity::Measured;
    s.sign_scale = sim::plant::DEFAULT_COULOMB_VELOCITY_SCALE;
    s
}

/// `ë + 2ζω ė + ω² e = 0`, `e(0) = e0`, `ė(0) = 0` (underdamped).
fn linear_error(e0: f64, omega: f64, zeta: f64, t: f64) -> f64 {
    let wd = omega * (1.0 - zeta * zeta).sqrt();
    e0 * (-zeta * omega * t).exp() * ((wd * t).cos() + zeta * omega / wd * (wd * t).sin())
}

#[test]
fn exact_model_id_follows_the_designed_error_dynamics_and_converges() {
    // Without friction on either side: the plant's smoothed Coulomb term has a slope of
    // β_c / 0.01 rad/s near rest (up to 800 N·m·s/rad), which a law sampled at 1 kHz can
    // only compensate with a one-period lag — a sampling effect, not a model error, that
    // `exact_model_id_with_friction_converges` covers.
    let mut s = exact(spec("I", ControllerChoice::Id, 1.0));
    s.plant_friction = PlantFriction::Zero;
    s.friction_init = FrictionInit::Zero;
    s.rate_hz = 1000.0;
    s.plant_steps_per_cycle = 5;
    // Small enough that no joint saturates (the law is linear only inside the limits).
    let e0 = [0.002, -0.0015, 0.001, -0.002, 0.0015, -0.001];
    // The trajectory starts at q_d = 0: starting the plant at −e0 gives e(0) = e0.
    s.initial_q = Some(e0.iter().map(|e| -e).collect());
    s.record_trace = true;
    let r = experiment::run(&s).unwrap();
    assert!(r.stable, "{:?}", r.stop_reason);
    assert!(
        r.saturation_s.iter().all(|s| *s == 0.0),
        "{:?}",
        r.saturation_s
    );
    let tr = r.trace.as_ref().unwrap();
    let (w, z) = (s.gains.omega_n, s.gains.zeta);
    let mut worst = 0.0_f64;
    for k in 0..tr.len() {
        let t = tr.time(k);
        for (j, &e0j) in e0.iter().enumerate() {
            let e = tr.value(k, Column::DesiredQ, j) - tr.value(k, Column::Q, j);
            worst = worst.max((e - linear_error(e0j, w, z, t)).abs() / e0j.abs());
        }
    }
    // Zero-order hold at 1 kHz with ω_n = 55 rad/s (ω_n T = 0.055) perturbs the continuous
    // response by a few per cent of e0.
    eprintln!("max deviation from the linear error dynamics: {worst} of e0");
    assert!(
        worst < 0.03,
        "max deviation from the linear error dynamics: {worst} of e0"
    );
    // After 1 s the designed response is e0·e^{−35.75} ≈ 0: what remains is the ZOH error.
    for (j, e) in r.rms_error_final.iter().enumerate() {
        assert!(*e < 1e-5, "joint {j}: final RMS error {e} rad");
    }
}

#[test]
fn exact_model_id_with_friction_converges() {
    let r = experiment::run(&exact(spec("I", ControllerChoice::Id, 2.0))).unwrap();
    assert!(r.stable, "{:?}", r.stop_reason);
    eprintln!("final RMS error per joint: {:?} rad", r.rms_error_final);
    for (j, e) in r.rms_error_final.iter().enumerate() {
        assert!(*e < 1e-5, "joint {j}: final RMS error {e} rad");
    }
}

#[test]
fn pbafc_beats_pb_with_zero_initial_friction_and_beta_moves_towards_truth() {
    let mut runs = Vec::new();
    for c in [ControllerChoice::Pb, ControllerChoice::Pbafc] {
        let mut s = spec("I", c, 5.0);
        s.friction_init = FrictionInit::Zero;
        runs.push(experiment::run(&s).unwrap());
    }
    let (pb, pbafc) = (&runs[0], &runs[1]);
    assert!(pb.stable && pbafc.stable);
    assert!(pb.friction_estimate.is_none());
    let norm = |v: &[f64]| v.iter().map(|x| x * x).sum::<f64>().sqrt();
    let (e_pb, e_af) = (norm(&pb.rms_error_final), norm(&pbafc.rms_error_final));
    assert!(e_af < 0.95 * e_pb, "final RMS: PBAFC {e_af} vs PB {e_pb}");
    let est = pbafc.friction_estimate.as_ref().unwrap();
    let (mut before, mut after) = (0.0, 0.0);
    for (j, (b, t)) in est.iter().zip(&pbafc.friction_true).enumerate() {
        for c in 0..2 {
            assert!(
                (b[c] - t[c]).abs() < t[c].abs(),
                "joint {j} β[{c}]: estimate {} did not move towards {} from 0",
                b[c],
                t[c]
            );
            before += t[c].abs();
            after += (b[c] - t[c]).abs();
        }
    }
    assert!(
        after < 0.9 * before,
        "total |β̂ − β|: {after} (from {before})"
    );
}

#[test]
fn a_run_is_deterministic_for_a_seed() {
    let mk = |seed| {
        let mut s = spec("II", ControllerChoice::Pbafc, 1.0);
        s.sensing = Sensing::Encoder { noise_std: 2e-5 };
        s.seed = seed;
        s.record_trace = true;
        experiment::run(&s).unwrap()
    };
    let (a, b, c) = (mk(7), mk(7), mk(8));
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
    assert_eq!(a.trace, b.trace);
    assert_ne!(a.friction_true, c.friction_true);
    assert_ne!(a.rms_error, c.rms_error);
}

#[test]
fn true_friction_is_assembly_dependent_and_differs_from_nominal() {
    let a = spec("I", ControllerChoice::Pid, 0.01);
    let b = spec("II", ControllerChoice::Pid, 0.01);
    let (ra, rb) = (experiment::run(&a).unwrap(), experiment::run(&b).unwrap());
    assert_ne!(ra.friction_true, rb.friction_true);
    for (t, n) in ra.friction_true.iter().zip(&ra.friction_nominal) {
        assert!(t != n);
        for c in 0..2 {
            let f = t[c] / n[c];
            assert!((0.7..1.4).contains(&f), "factor {f}");
        }
    }
}

#[test]
fn an_unstable_run_stops_early() {
    // ω_n = 2000 rad/s at 500 Hz: the sampled loop is unstable.
    let mut s = spec("III", ControllerChoice::Id, 2.0);
    s.gains.omega_n = 2000.0;
    let r = experiment::run(&s).unwrap();
    assert!(!r.stable);
    assert!(r.duration_s < 1.0, "ran {} s", r.duration_s);
    assert!(r.stop_reason.is_some());
    // A tight error bound trips at once.
    let mut s = spec("III", ControllerChoice::Pid, 1.0);
    s.initial_q = Some(vec![0.01, 0.0, 0.0, 0.0]);
    s.limits.max_error = 1e-3;
    let r = experiment::run(&s).unwrap();
    assert!(!r.stable);
    assert_eq!(r.cycles, 1);
    assert!(r.stop_reason.as_deref().unwrap().contains("joint 0 error"));
}

#[test]
fn bad_specs_are_refused_naming_the_field() {
    let mut s = spec("III", ControllerChoice::Id, 1.0);
    s.rate_hz = 0.0;
    match experiment::run(&s) {
        Err(ExperimentError::Spec { field, .. }) => assert_eq!(field, "rate_hz"),
        other => panic!("{other:?}"),
    }
    let mut s = spec("III", ControllerChoice::Id, 1.0);
    s.plant_steps_per_cycle = 4;
    match experiment::run(&s) {
        Err(ExperimentError::Spec { field, .. }) => assert_eq!(field, "plant_steps_per_cycle"),
        other => panic!("{other:?}"),
    }
    let mut s = spec("III", ControllerChoice::Id, 1.0);
    s.initial_q = Some(vec![0.0; 3]);
    assert!(matches!(
        experiment::run(&s),
        Err(ExperimentError::Plant(_))
    ));
}

#[test]
fn commissioning_over_the_simulated_bus_gives_the_same_run() {
    let direct = spec("III", ControllerChoice::Pbafc, 0.5);
    let mut bus = direct.clone();
    bus.commission_over_sim_bus = true;
    let (a, b) = (
        experiment::run(&direct).unwrap(),
        experiment::run(&bus).unwrap(),
    );
    assert!(a.commissioning.is_none());
    let c = b.commissioning.as_ref().unwrap();
    let serials: Vec<u32> = c.modules.iter().map(|m| m.1).collect();
    let want: Vec<u32> = direct.records.iter().map(|r| r.identity.serial).collect();
    assert_eq!(serials, want);
    assert!(c.frames > 0 && c.bus_ms > 0.0);
    // The uploaded records are the served ones, so the model and the run are identical.
    assert_eq!(
        serde_json::to_string(&a).unwrap(),
        serde_json::to_string(&b).unwrap()
    );
}

#[test]
fn actuation_delay_changes_the_run_but_not_the_reference() {
    let mut s = spec("III", ControllerChoice::Id, 1.0);
    s.record_trace = true;
    let a = experiment::run(&s).unwrap();
    s.actuation_delay_cycles = 1;
    let b = experiment::run(&s).unwrap();
    assert!(a.stable && b.stable);
    assert_ne!(a.rms_error, b.rms_error);
    let (ta, tb) = (a.trace.unwrap(), b.trace.unwrap());
    // With one period of delay the torque applied in cycle k+1 is the command of cycle k; the
    // first command is applied in the first two cycles.
    for j in 0..ta.dof() {
        assert_eq!(
            tb.value(0, Column::Torque, j),
            tb.value(1, Column::Torque, j)
        );
    }
    assert_eq!(
        ta.value(10, Column::DesiredQ, 2),
        tb.value(10, Column::DesiredQ, 2)
    );
}

#[test]
fn clamped_commands_are_counted_as_saturation_time() {
    // A 0.1 rad start error on the shoulder asks for far more than its torque limit.
    let mut s = spec("III", ControllerChoice::Id, 0.5);
    s.initial_q = Some(vec![0.0, 0.1, 0.0, 0.0]);
    let r = experiment::run(&s).unwrap();
    assert!(r.stable, "{:?}", r.stop_reason);
    assert!(r.saturation_s[1] > 0.0, "{:?}", r.saturation_s);
    assert!(r.saturation_s[1] < 0.5);
    // Sustained saturation beyond the limit stops the run.
    s.limits.max_saturation_s = 0.002;
    let r = experiment::run(&s).unwrap();
    assert!(!r.stable);
    assert!(
        r.stop_reason.as_deref().unwrap().contains("saturated"),
        "{:?}",
        r.stop_reason
    );
}

/// The records' joint-side torque limits in joint order, N·m.
fn torque_limits(s: &ExperimentSpec) -> Vec<f64> {
    s.records
        .iter()
        .filter_map(|r| r.joint())
        .map(|j| f64::from(j.joint.torque_limit))
        .collect()
}

#[test]
fn pbafc_k50_wrist_limit_cycle_needs_one_period_of_latency() {
    // Fig. 8's PBAFC (K = K_V = 50 I) on assembly I. Without latency joint 6 (the wrist, the
    // smallest inertia) stays far below its torque limit; with one period of actuation delay —
    // the latency of the SYNC/PDO loop — its velocity loop (K_V on the Kalman-filtered velocity)
    // turns into a limit cycle that hits the record's torque limit. The same delay at 1 kHz, or
    // with the true velocity instead of the Kalman estimate, or with K = 40, does not.
    let run = |delay: u32, rate: f64, velocity: VelocitySource, k: f64| {
        let mut s = spec("I", ControllerChoice::Pbafc, 3.0);
        s.gains = modrob_lab::experiment::Gains::fig8();
        s.gains.pb_k = k;
        s.gains.pb_kv = k;
        s.actuation_delay_cycles = delay;
        s.rate_hz = rate;
        s.velocity = velocity;
        let limit = torque_limits(&s)[5];
        let r = experiment::run(&s).unwrap();
        assert!(r.stable, "{:?}", r.stop_reason);
        (r.saturation_s[5], r.max_torque[5], limit)
    };
    let (sat, peak, limit) = run(0, 500.0, VelocitySource::Kalman, 50.0);
    assert_eq!(limit, 20.0, "PB3.2: k_τ k_r I_max = 0.1 · 100 · 2 N·m");
    assert_eq!(sat, 0.0);
    assert!(peak < 0.5 * limit, "no delay: peak {peak} N·m");

    let (sat, peak, limit) = run(1, 500.0, VelocitySource::Kalman, 50.0);
    assert!(sat > 0.2, "one period of delay: {sat} s saturated");
    // The clamp is the record's torque limit, reached exactly.
    assert!((peak - limit).abs() < 1e-9, "peak {peak} vs limit {limit}");

    for (what, (sat, peak, limit)) in [
        ("1 kHz", run(1, 1000.0, VelocitySource::Kalman, 50.0)),
        (
            "true velocity",
            run(1, 500.0, VelocitySource::Measured, 50.0),
        ),
        ("K = 40", run(1, 500.0, VelocitySource::Kalman, 40.0)),
    ] {
        assert_eq!(sat, 0.0, "{what}: {sat} s saturated");
        assert!(peak < 0.5 * limit, "{what}: peak {peak} N·m");
    }
}
