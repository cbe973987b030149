//! Dynamics identities on random assemblies and states: RNEA = M q̈ + C q̇ + g; M symmetric positive
//! definite; Ṁ − 2C skew-symmetric for the modified algorithm's C (finite differences);
//! q̇ᵀ(M q̈ + C q̇) = d/dt(½ q̇ᵀ M q̇); ModelDynamics = modified RNEA + rotor.

mod model_common;

use std::sync::Arc;

use model_common::*;
use modrob_model::control::ArmDynamics;
use modrob_model::{self as model, Model, ModelDynamics, SynthesisOptions, Workspace};
use nalgebra::{DMatrix, DVector};
use proptest::prelude::*;

/// Rigid-body M (rotor removed) at q.
fn rigid_m(model: &Model, ws: &mut Workspace, q: &[f64]) -> DMatrix<f64> {
    let n = model.dof();
    let mut m = DMatrix::zeros(n, n);
    model::mass_matrix(model, ws, q, &mut m);
    for (k, j) in model.joints().iter().enumerate() {
        m[(k, k)] -= j.rotor;
    }
    m
}

fn check(seed: u64) -> Result<(), TestCaseError> {
    let recs = random_assembly(seed, 8);
    let model = synthesize_or_discard(&recs, seed)?;
    let n = model.dof();
    let mut ws = Workspace::new(&model);
    let mut g = Gen::new(seed.rotate_left(17));
    let q = random_q(&recs, &mut g, 1.0);
    let dq = random_q(&recs, &mut g, 0.8);
    let ddq = random_q(&recs, &mut g, 1.2);
    let scale = 1.0 + model.bodies().iter().map(|b| b.mass).sum::<f64>();

    // RNEA = M q̈ + C q̇ + g.
    let mut tau = vec![0.0; n];
    model::rnea(&model, &mut ws, &q, &dq, &ddq, &mut tau);
    let m = rigid_m(&model, &mut ws, &q);
    let mut c = vec![0.0; n];
    model::coriolis(&model, &mut ws, &q, &dq, &mut c);
    let mut gq = vec![0.0; n];
    model::gravity(&model, &mut ws, &q, &mut gq);
    let sum = &m * DVector::from_column_slice(&ddq)
        + DVector::from_vec(c.clone())
        + DVector::from_vec(gq.clone());
    prop_assert!((sum - DVector::from_vec(tau.clone())).abs().max() < 1e-9 * scale);

    // M symmetric; positive definite with the rotor inertia (all rotors > 0 here); the rigid part
    // alone is only semi-definite when an outer body is massless.
    prop_assert!((&m - m.transpose()).abs().max() < 1e-12 * scale);
    let mut m_full = DMatrix::zeros(n, n);
    model::mass_matrix(&model, &mut ws, &q, &mut m_full);
    prop_assert!(model.joints().iter().all(|j| j.rotor > 0.0));
    prop_assert!(m_full.clone().cholesky().is_some(), "M not SPD: {m_full}");
    let min_eig = m.clone().symmetric_eigenvalues().min();
    prop_assert!(min_eig > -1e-9 * scale, "rigid M not PSD: {min_eig}");

    // C of the modified algorithm, column by column: C e_j = rnea_modified(q, q̇, e_j, 0) − g.
    let mut cm = DMatrix::zeros(n, n);
    let zero = vec![0.0; n];
    let mut col = vec![0.0; n];
    for j in 0..n {
        let mut e = vec![0.0; n];
        e[j] = 1.0;
        model::rnea_modified(&model, &mut ws, &q, &dq, &e, &zero, &mut col);
        for i in 0..n {
            cm[(i, j)] = col[i] - gq[i];
        }
    }
    // The same C times q̇ is the Coriolis vector.
    prop_assert!(
        (&cm * DVector::from_column_slice(&dq) - DVector::from_vec(c.clone()))
            .abs()
            .max()
            < 1e-9 * scale
    );
    // Ṁ by central differences along q̇.
    let h = 1e-6;
    let qp: Vec<f64> = q.iter().zip(&dq).map(|(a, b)| a + h * b).collect();
    let qm: Vec<f64> = q.iter().zip(&dq).map(|(a, b)| a - h * b).collect();
    let mdot = (rigid_m(&model, &mut ws, &qp) - rigid_m(&model, &mut ws, &qm)) / (2.0 * h);
    let k = &mdot - &cm * 2.0;
    let skew_err = (&k + k.transpose()).abs().max();
    prop_assert!(
        skew_err < 1e-6 * scale,
        "Ṁ − 2C not skew: {skew_err:e}\n{k}"
    );

    // Power: q̇ᵀ(M q̈ + C q̇) = d/dt (½ q̇ᵀ M q̇) along q(t) = q + t q̇ + ½ t² q̈.
    let ke = |t: f64, ws: &mut Workspace| {
        let qt: Vec<f64> = (0..n)
            .map(|i| q[i] + t * dq[i] + 0.5 * t * t * ddq[i])
            .collect();
        let vt = DVector::from_iterator(n, (0..n).map(|i| dq[i] + t * ddq[i]));
        0.5 * (vt.transpose() * rigid_m(&model, ws, &qt) * &vt)[(0, 0)]
    };
    let dke = (ke(h, &mut ws) - ke(-h, &mut ws)) / (2.0 * h);
    let power: f64 = (0..n).map(|i| dq[i] * (tau[i] - gq[i])).sum();
    prop_assert!(
        (dke - power).abs() < 1e-6 * scale,
        "power {power} vs dKE {dke}"
    );

    // ModelDynamics: modified RNEA + k_r² I_m q̈; dq_ref = dq gives M q̈ + C q̇ + g with rotor.
    let mut md = ModelDynamics::new(Arc::new(model.clone()));
    let mut t2 = vec![0.0; n];
    md.inverse_dynamics(&q, &dq, &dq, &ddq, &mut t2);
    for i in 0..n {
        let want = tau[i] + model.joints()[i].rotor * ddq[i];
        prop_assert!((t2[i] - want).abs() < 1e-9 * scale);
    }
    let mut g2 = vec![0.0; n];
    md.gravity(&q, &mut g2);
    prop_assert_eq!(g2, gq);
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, .. ProptestConfig::default() })]
    #[test]
    fn dynamics_identities(seed in any::<u64>()) {
        check(seed)?;
    }
}

#[test]
fn lwa4p_identities() {
    for seed in 0..20 {
        let recs = lwa4p("I");
        let model = Model::from_records(&recs, &SynthesisOptions::default()).unwrap();
        let mut ws = Workspace::new(&model);
        let mut g = Gen::new(seed);
        let q = random_q(&recs, &mut g, 1.0);
        let m = rigid_m(&model, &mut ws, &q);
        assert!(m.cholesky().is_some());
    }
}
