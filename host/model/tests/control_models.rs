//! Checks of the hand-written test models themselves: the 2-link arm's C is the Christoffel
//! factorization (Ṁ − 2C skew-symmetric), and its inverse dynamics conserve energy.

mod control_common;
use control_common::*;
use modrob_model::control::ArmDynamics;

#[test]
fn two_link_mdot_minus_2c_is_skew() {
    let arm = TwoLink::default();
    for &(q, dq) in &[
        ([0.3, -0.7], [1.2, -0.4]),
        ([-1.0, 2.0], [-0.3, 2.5]),
        ([0.0, 0.5], [0.0, 1.0]),
    ] {
        // Ṁ along q̇ by central differences.
        let h = 1e-6;
        let qp = [q[0] + h * dq[0], q[1] + h * dq[1]];
        let qm = [q[0] - h * dq[0], q[1] - h * dq[1]];
        let mdot = (arm.mass(&qp) - arm.mass(&qm)) / (2.0 * h);
        let n = mdot - 2.0 * arm.coriolis(&q, &dq);
        let sym = &n + n.transpose();
        assert!(sym.abs().max() < 1e-7, "Ṁ − 2C not skew: {n}");
        // And it is not trivially zero.
        assert!(n.abs().max() > 1e-3);
    }
}

#[test]
fn two_link_unforced_energy_is_conserved() {
    // Unforced, frictionless: T + U must stay constant — checks M, C, g consistency.
    let mut arm = TwoLink::default();
    let mut plant = Plant::new(arm.clone(), vec![[0.0, 0.0]; 2], 0.0, vec![0.4, -0.2]);
    plant.dq = vec![1.0, -2.0];
    let energy = |p: &Plant<TwoLink>| {
        let m = p.model.mass(&p.q);
        let v = nalgebra::DVector::from_row_slice(&p.dq);
        let kinetic = 0.5 * (v.transpose() * m * &v)[0];
        let [m1, m2] = p.model.m;
        let [lc1, lc2] = p.model.lc;
        let y1 = lc1 * p.q[0].sin();
        let y2 = p.model.l1 * p.q[0].sin() + lc2 * (p.q[0] + p.q[1]).sin();
        kinetic + G * (m1 * y1 + m2 * y2)
    };
    let e0 = energy(&plant);
    for _ in 0..20_000 {
        // Torque zero; g and C act through the plant's own closed form.
        plant.step(&[0.0, 0.0], 1e-4);
    }
    let e1 = energy(&plant);
    assert!(
        (e1 - e0).abs() < 1e-6 * e0.abs().max(1.0),
        "energy drift {e0} → {e1}"
    );
    // inverse_dynamics with ddq = accel reproduces the applied (zero) torque.
    let a = plant.accel(&plant.q, &plant.dq, &[0.0, 0.0]);
    let mut tau = [0.0; 2];
    arm.inverse_dynamics(&plant.q, &plant.dq, &plant.dq, &a, &mut tau);
    assert!(tau[0].abs() < 1e-9 && tau[1].abs() < 1e-9, "{tau:?}");
}
