//! Inverse-dynamics control with an exact model: the tracking error follows the linear error
//! dynamics `ë + K_D ė + K_P e = 0` and converges to ~0.

mod control_common;
use control_common::*;
use modrob_model::control::{
    FrictionConfig, FrictionInit, FrictionVelocity, IdGains, InverseDynamics,
};

const BETA: [[f64; 2]; 2] = [[2.0, 1.0], [1.5, 0.8]];
const EPS: f64 = 1e-2;

fn exact_friction() -> FrictionConfig {
    FrictionConfig {
        velocity: FrictionVelocity::Measured,
        sign_scale: EPS,
        init: FrictionInit::Nominal,
    }
}

/// Analytic solution of `ë + kd ė + kp e = 0`, `e(0) = e0`, `ė(0) = de0` (under- or overdamped).
fn second_order(kp: f64, kd: f64, e0: f64, de0: f64, t: f64) -> f64 {
    let disc = kd * kd / 4.0 - kp;
    let sigma = -kd / 2.0;
    if disc < 0.0 {
        let wd = (-disc).sqrt();
        (sigma * t).exp() * (e0 * (wd * t).cos() + (de0 - sigma * e0) / wd * (wd * t).sin())
    } else {
        let (s1, s2) = (sigma + disc.sqrt(), sigma - disc.sqrt());
        // e = A e^{s1 t} + B e^{s2 t}, A + B = e0, s1 A + s2 B = de0.
        let a = (de0 - s2 * e0) / (s1 - s2);
        let b = e0 - a;
        a * (s1 * t).exp() + b * (s2 * t).exp()
    }
}

#[test]
fn error_follows_designed_second_order_dynamics() {
    // Joint 1 underdamped (paper ω_n = 55, ζ = 0.65), joint 2 overdamped (ω_n = 30, ζ = 1.5).
    let gains = IdGains {
        kp: vec![55.0 * 55.0, 30.0 * 30.0],
        kd: vec![2.0 * 0.65 * 55.0, 2.0 * 1.5 * 30.0],
    };
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 1e4);
    let mut ctrl = InverseDynamics::new(&j, gains.clone(), exact_friction()).unwrap();
    let e0 = [0.05, -0.03];
    // q_d(0) = 0, q̇_d(0) = 0 → q(0) = −e0, q̇(0) = 0 gives e(0) = e0, ė(0) = 0.
    let mut plant = Plant::new(arm.clone(), BETA.to_vec(), EPS, vec![-e0[0], -e0[1]]);
    let mut model = arm;
    let reference = paper(2);
    let mut worst = [0.0f64; 2];
    let mut peak_checked = false;
    run(
        &mut plant,
        &mut ctrl,
        &mut model,
        &reference,
        1e-4,
        1,
        0.6,
        &mut |t, p, _, _| {
            let (qd, _, _) = reference(t);
            for i in 0..2 {
                let e = qd[i] - p.q[i];
                let expected = second_order(gains.kp[i], gains.kd[i], e0[i], 0.0, t);
                worst[i] = worst[i].max((e - expected).abs());
            }
            // The underdamped joint overshoots: at the first undershoot peak t = π/ω_d the analytic
            // value is −e0·exp(−ζπ/√(1−ζ²)) ≈ −0.068 e0 — the simulated error must cross zero too.
            if (t - 0.075).abs() < 5e-5 {
                let e = qd[0] - p.q[0];
                assert!(e * e0[0] < 0.0, "no overshoot at t = {t}: e = {e}");
                peak_checked = true;
            }
        },
    );
    assert!(peak_checked);
    eprintln!("max |e − e_analytic| = {worst:?} rad (e0 = {e0:?})");
    for i in 0..2 {
        assert!(
            worst[i] < 2e-3 * e0[i].abs(),
            "joint {i}: max |e − e_analytic| = {:e}",
            worst[i]
        );
    }
}

#[test]
fn tracking_error_converges_to_zero_at_the_paper_rate() {
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 1e4);
    let mut ctrl = InverseDynamics::new(&j, IdGains::paper(2), exact_friction()).unwrap();
    let mut plant = Plant::new(arm.clone(), BETA.to_vec(), EPS, vec![0.1, -0.1]);
    let mut model = arm;
    let reference = paper(2);
    let (mut early, mut late) = (0.0f64, 0.0f64);
    // 500 Hz control as in the paper, plant integrated at 5 kHz.
    run(
        &mut plant,
        &mut ctrl,
        &mut model,
        &reference,
        2e-3,
        10,
        10.0,
        &mut |t, p, _, _| {
            let (qd, _, _) = reference(t);
            let e = (qd[0] - p.q[0]).abs().max((qd[1] - p.q[1]).abs());
            if t < 0.01 {
                early = early.max(e);
            }
            if t > 2.0 {
                late = late.max(e);
            }
        },
    );
    assert!(early > 0.09);
    eprintln!("ID at 500 Hz: max |e| after 2 s = {late:e} rad");
    // The only model error left is the zero-order hold of the 2 ms cycle.
    assert!(late < 1e-4, "max |e| after 2 s = {late:e} rad");
}

#[test]
fn missing_friction_compensation_leaves_an_error() {
    // The same loop without friction compensation must track visibly worse: the convergence test
    // above can fail.
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 1e4);
    let cfg = FrictionConfig {
        init: FrictionInit::Zero,
        ..exact_friction()
    };
    let mut ctrl = InverseDynamics::new(&j, IdGains::paper(2), cfg).unwrap();
    let mut plant = Plant::new(arm.clone(), BETA.to_vec(), EPS, vec![0.0, 0.0]);
    let mut model = arm;
    let reference = paper(2);
    let mut late = 0.0f64;
    run(
        &mut plant,
        &mut ctrl,
        &mut model,
        &reference,
        2e-3,
        10,
        10.0,
        &mut |t, p, _, _| {
            let (qd, _, _) = reference(t);
            if t > 2.0 {
                late = late.max((qd[0] - p.q[0]).abs());
            }
        },
    );
    eprintln!("ID without friction compensation: max |e| after 2 s = {late:e} rad");
    assert!(late > 5e-4, "max |e| after 2 s = {late:e} rad");
}
