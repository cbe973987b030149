//! Passivity-based control (paper Eq. 4) and PBAFC with an exact rigid-body model.

mod control_common;
use control_common::*;
use modrob_model::control::{
    AdaptationGains, Controller, FrictionConfig, FrictionInit, FrictionVelocity, PassivityBased,
    PbGains,
};
use nalgebra::DVector;

const BETA: [[f64; 2]; 2] = [[2.0, 1.0], [1.5, 0.8]];
const EPS: f64 = 5e-2;
/// `K_Δβ` diagonal `[viscous, Coulomb]` of the adaptation tests: smaller than the paper's I so
/// that β̂ converges within the test's 30 s (the rate scales with K_Δβ⁻¹); the viscous entry is
/// smaller because its regressor `q̇` is small most of the time.
const KDB: [f64; 2] = [2e-4, 2e-3];

fn cfg(velocity: FrictionVelocity, init: FrictionInit) -> FrictionConfig {
    FrictionConfig {
        velocity,
        sign_scale: EPS,
        init,
    }
}

#[test]
fn pb_converges_with_exact_model() {
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 1e4);
    let c = cfg(FrictionVelocity::Measured, FrictionInit::Nominal);
    let mut ctrl = PassivityBased::new(&j, PbGains::paper(2), c).unwrap();
    assert_eq!(ctrl.name(), "pb");
    assert!(ctrl.friction_estimate().is_none());
    let mut plant = Plant::new(arm.clone(), BETA.to_vec(), EPS, vec![0.1, -0.1]);
    let mut model = arm;
    let reference = paper(2);
    let (mut at1, mut late) = (0.0f64, 0.0f64);
    run(
        &mut plant,
        &mut ctrl,
        &mut model,
        &reference,
        1e-3,
        5,
        8.0,
        &mut |t, p, _, _| {
            let (qd, _, _) = reference(t);
            let e = (qd[0] - p.q[0]).abs().max((qd[1] - p.q[1]).abs());
            if (0.5..1.0).contains(&t) {
                at1 = at1.max(e);
            }
            if t > 4.0 {
                late = late.max(e);
            }
        },
    );
    // Error decays roughly like e^{−K_V t}; with K_V = 30, 0.1 rad is gone well within 1 s.
    assert!(at1 < 1e-3, "max |e| in [0.5, 1) s = {at1:e}");
    // What is left is the 1 ms zero-order hold.
    eprintln!("PB at 1 kHz: max |e| in [0.5, 1) s = {at1:e}, after 4 s = {late:e} rad");
    assert!(late < 5e-5, "max |e| after 4 s = {late:e}");
}

/// `V = ½ rᵀ M r + eᵀ K_V K e + ½ β̃ᵀ K_Δβ β̃`.
#[allow(clippy::too_many_arguments)]
fn lyapunov(
    arm: &TwoLink,
    q: &[f64],
    e: &[f64],
    r: &[f64],
    kv: f64,
    k: f64,
    kdb: [f64; 2],
    beta_hat: &[[f64; 2]],
) -> f64 {
    let m = arm.mass(q);
    let rv = DVector::from_row_slice(r);
    let mut v = 0.5 * (rv.transpose() * m * &rv)[0];
    for i in 0..2 {
        v += kv * k * e[i] * e[i];
        for c in 0..2 {
            let d = beta_hat[i][c] - BETA[i][c];
            v += 0.5 * kdb[c] * d * d;
        }
    }
    v
}

/// PBAFC from β̂(0) = 0 (paper Fig. 7's spoiled initial guess). Returns the Lyapunov samples
/// (one per control cycle), the final β̂ and the max |e| over the first and the last 10 s.
fn pbafc_run(
    velocity: FrictionVelocity,
    kdb: [f64; 2],
    reference: &dyn Fn(f64) -> Sample,
    duration: f64,
) -> (Vec<f64>, Vec<[f64; 2]>, f64, f64) {
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 1e4);
    let (kv, k) = (30.0, 30.0);
    let mut ctrl = PassivityBased::adaptive(
        &j,
        PbGains::uniform(2, kv, k),
        AdaptationGains {
            k_delta_beta: vec![kdb; 2],
        },
        cfg(velocity, FrictionInit::Zero),
    )
    .unwrap();
    assert_eq!(ctrl.friction_estimate().unwrap(), &[[0.0, 0.0]; 2]);
    // Start on the reference (q, q̇); only the friction estimate is wrong.
    let (q0, dq0, _) = reference(0.0);
    let mut plant = Plant::new(arm.clone(), BETA.to_vec(), EPS, q0);
    plant.dq = dq0;
    let mut model = arm.clone();
    let mut v = Vec::new();
    let (mut first, mut last) = (0.0f64, 0.0f64);
    let dt = 1e-3;
    run(
        &mut plant,
        &mut ctrl,
        &mut model,
        reference,
        dt,
        5,
        duration,
        &mut |t, p, c, _| {
            let (qd, dqd, _) = reference(t);
            let e: Vec<f64> = (0..2).map(|i| qd[i] - p.q[i]).collect();
            let r: Vec<f64> = (0..2).map(|i| dqd[i] - p.dq[i] + kv * e[i]).collect();
            // β̂ as used by this cycle's command: the estimate before this cycle's integration step
            // is not visible, so use the one after — the difference is O(dt).
            let beta = c.friction_estimate().unwrap();
            v.push(lyapunov(&arm, &p.q, &e, &r, kv, k, kdb, beta));
            let emax = e[0].abs().max(e[1].abs());
            if t < 10.0 {
                first = first.max(emax);
            }
            if t >= duration - 10.0 {
                last = last.max(emax);
            }
        },
    );
    (v, ctrl.friction_estimate().unwrap().to_vec(), first, last)
}

#[test]
fn pbafc_lyapunov_decreases_on_the_paper_trajectory() {
    // Paper Fig. 7 conditions: the paper trajectory, β̂(0) = 0.
    let (v, _, first, last) = pbafc_run(FrictionVelocity::Measured, KDB, &paper(2), 30.0);
    // V is non-increasing in continuous time; sampled at 1 kHz it may wiggle, so compare the
    // maxima over consecutive 1 s windows: each must not exceed the previous one.
    let windows: Vec<f64> = v
        .chunks(1000)
        .map(|w| w.iter().cloned().fold(0.0, f64::max))
        .collect();
    for w in windows.windows(2) {
        assert!(
            w[1] <= w[0] * (1.0 + 1e-6),
            "V window max rose: {:e} → {:e}",
            w[0],
            w[1]
        );
    }
    let increases = v.windows(2).filter(|p| p[1] > p[0] * (1.0 + 1e-9)).count();
    assert!(
        increases * 20 < v.len(),
        "V rose in {increases} of {} cycles",
        v.len()
    );
    eprintln!(
        "V window maxima: first {:e}, last {:e}; increasing cycles {increases}/{}; max|e| {first:e} → {last:e}",
        windows[0],
        windows[windows.len() - 1],
        v.len()
    );
    assert!(
        windows.last().unwrap() < &(0.1 * windows[0]),
        "V: {windows:?}"
    );
    assert!(
        last < 0.2 * first,
        "tracking error did not shrink: {first:e} → {last:e}"
    );
}

/// A persistently exciting reference for friction identification: sinusoids whose velocity
/// (amplitude 2 and 1.5 rad/s) spends little time near zero, where `q̇` and `tanh(q̇/ε)` are
/// collinear and viscous and Coulomb friction cannot be told apart. (On the paper trajectory,
/// which rests near zero velocity for seconds, β̂ converges too, but much more slowly.)
fn exciting(t: f64) -> Sample {
    let (a, w) = ([1.0, 0.75], [2.0, 2.0]);
    let phase = [0.0, 0.7];
    let q = (0..2)
        .map(|i| a[i] * (w[i] * t + phase[i]).sin() - a[i] * phase[i].sin())
        .collect();
    let dq = (0..2)
        .map(|i| a[i] * w[i] * (w[i] * t + phase[i]).cos())
        .collect();
    let ddq = (0..2)
        .map(|i| -a[i] * w[i] * w[i] * (w[i] * t + phase[i]).sin())
        .collect();
    (q, dq, ddq)
}

#[test]
fn pbafc_estimate_converges_under_persistent_excitation() {
    let (v, beta, first, last) = pbafc_run(FrictionVelocity::Measured, KDB, &exciting, 20.0);
    eprintln!("β̂ = {beta:?}, V {:e} → {:e}", v[0], v[v.len() - 1]);
    for i in 0..2 {
        for c in 0..2 {
            let rel = (beta[i][c] - BETA[i][c]).abs() / BETA[i][c];
            // Measured: within 5.0 % (Coulomb, low) and 1.3 % (viscous, high) after 20 s at 1 kHz;
            // the residual bias shrinks with the cycle time (zero-order hold).
            assert!(
                rel < 0.1,
                "joint {i} β̂[{c}] = {} vs true {}",
                beta[i][c],
                BETA[i][c]
            );
        }
    }
    assert!(
        last < 0.2 * first,
        "tracking error did not shrink: {first:e} → {last:e}"
    );
}

#[test]
fn pbafc_with_desired_velocity_also_learns_friction() {
    // The paper's variant: regressor and compensation at q̇_d. No exact Lyapunov decrease, but
    // the estimate must still approach the truth.
    let (_, beta, first, last) = pbafc_run(FrictionVelocity::Desired, KDB, &exciting, 20.0);
    eprintln!("β̂ = {beta:?}");
    for i in 0..2 {
        for c in 0..2 {
            let rel = (beta[i][c] - BETA[i][c]).abs() / BETA[i][c];
            assert!(
                rel < 0.1,
                "joint {i} β̂[{c}] = {} vs true {}",
                beta[i][c],
                BETA[i][c]
            );
        }
    }
    assert!(
        last < 0.3 * first,
        "tracking error did not shrink: {first:e} → {last:e}"
    );
}

#[test]
fn pbafc_reset_restores_initial_estimate() {
    let arm = TwoLink::default();
    let j = joints(&arm.rotor, &BETA, 1e4);
    let mut ctrl = PassivityBased::adaptive(
        &j,
        PbGains::paper(2),
        AdaptationGains::paper(2),
        cfg(FrictionVelocity::Desired, FrictionInit::Nominal),
    )
    .unwrap();
    assert_eq!(ctrl.name(), "pbafc");
    let mut model = arm;
    let mut tau = [0.0; 2];
    let state = modrob_model::control::Measured {
        q: &[0.0, 0.0],
        dq: &[0.0, 0.0],
    };
    let r = modrob_model::control::Reference {
        q: &[0.1, 0.1],
        dq: &[1.0, 1.0],
        ddq: &[0.0, 0.0],
    };
    ctrl.update(&mut model, &state, &r, 1e-3, &mut tau).unwrap();
    assert_ne!(ctrl.friction_estimate().unwrap(), &BETA);
    ctrl.reset();
    assert_eq!(ctrl.friction_estimate().unwrap(), &BETA);
}
