//! The model against the ground truth of `synthesis.md` §1–2, composed module by module in
//! `model_common` (no D-H table): frames, tool pose, inertia matrix, gravity and torques on random
//! assemblies (1–8 joints, all axis cases, prismatic joints, 0–3 links between joints, leading and
//! trailing modules) at random states.

mod model_common;

use model_common::*;
use modrob_model::{self as model, Model, SynthesisOptions, Workspace};
use nalgebra::{DMatrix, DVector, Matrix4};
use proptest::prelude::*;

fn col(m: &Matrix4<f64>, c: usize) -> nalgebra::Vector3<f64> {
    m.fixed_view::<3, 1>(0, c).into_owned()
}

fn check_assembly(seed: u64) -> Result<(), TestCaseError> {
    let recs = random_assembly(seed, 8);
    let model = synthesize_or_discard(&recs, seed)?;
    let n = model.dof();
    let mut ws = Workspace::new(&model);
    let mut g = Gen::new(seed ^ 0xABCD);
    for _ in 0..3 {
        let q = random_q(&recs, &mut g, 1.0);
        let t = truth(&recs, &q);
        prop_assert_eq!(t.jminus.len(), n);
        model::forward_kinematics(&model, &mut ws, &q);
        // Tolerance: the bound of synthesis.md §4, 1e-6·L (L = largest joint-point or tool distance
        // from W, ≥ 0.1 m): f32 records tilt axes that are parallel by design by ~1e-7 rad, which a
        // row with n = 0 cannot represent exactly. Axes are compared at lever arm L.
        let len = t
            .jminus
            .iter()
            .chain(std::iter::once(&t.tool))
            .map(|m| col(m, 3).norm())
            .fold(0.1_f64, f64::max);
        let tol = 1e-6 * len;
        // D-H frame i (0 ≤ i < N) lies on joint axis i+1 at J⁻_{i+1}.
        for i in 0..n {
            let f = ws.frame(i);
            let j = &t.jminus[i];
            prop_assert!(
                (col(&f, 3) - col(j, 3)).norm() < tol,
                "origin {i}: {f} vs {j}"
            );
            prop_assert!(
                (col(&f, 2) - col(j, 2)).norm() * len < tol,
                "axis {i}: {f} vs {j}"
            );
        }
        let tool = ws.tool_frame();
        prop_assert!(
            (col(&tool, 3) - col(&t.tool, 3)).norm() < tol,
            "tool {tool} vs {}",
            t.tool
        );
        prop_assert!(
            (tool.fixed_view::<3, 3>(0, 0) - t.tool.fixed_view::<3, 3>(0, 0))
                .abs()
                .max()
                * len
                < tol
        );

        // Inertia matrix (rigid + rotor) and gravity.
        let mut m = DMatrix::zeros(n, n);
        model::mass_matrix(&model, &mut ws, &q, &mut m);
        let mut m_true = t.mass_matrix();
        for (k, j) in model.joints().iter().enumerate() {
            m_true[(k, k)] += j.rotor;
        }
        // Same f32 tilt: relative 1e-6.
        prop_assert!(
            (&m - &m_true).abs().max() < 1e-6 * (1.0 + m_true.abs().max()),
            "M {m} vs {m_true}"
        );
        let mut m2 = DMatrix::zeros(n, n);
        model::mass_matrix_rnea(&model, &mut ws, &q, &mut m2);
        prop_assert!(
            (&m2 - &m).abs().max() < 1e-12 * (1.0 + m.abs().max()),
            "CRBA vs column-wise RNEA"
        );

        let mut gq = vec![0.0; n];
        model::gravity(&model, &mut ws, &q, &mut gq);
        let g_true = t.gravity();
        // Same f32 tilt, seen by gravity: joint axes may sit up to 1e-6·L off (the §4 bound), so a
        // gravity torque may differ by that lever times the arm's weight W = 9.81 Σm — scale the
        // relative 1e-6 by W·L, not only by |g| (which can be small where the arm is balanced).
        let weight_moment = 9.81 * model.bodies().iter().map(|b| b.mass).sum::<f64>() * len;
        prop_assert!(
            (DVector::from_vec(gq.clone()) - &g_true).abs().max()
                < 1e-6 * (1.0 + g_true.abs().max().max(weight_moment)),
            "g {gq:?} vs {g_true}"
        );

        // Full torque with velocities: Lagrange (Christoffel from finite differences of M).
        let dq = random_q(&recs, &mut g, 0.7);
        let ddq = random_q(&recs, &mut g, 1.5);
        let mut tau = vec![0.0; n];
        model::rnea(&model, &mut ws, &q, &dq, &ddq, &mut tau);
        let tau_true = truth_torque(&recs, &q, &dq, &ddq);
        let err = (DVector::from_vec(tau.clone()) - &tau_true).abs().max();
        prop_assert!(
            err < 1e-6 * (1.0 + tau_true.abs().max().max(weight_moment)),
            "tau {tau:?} vs {tau_true} (err {err:e})"
        );

        // Tool Jacobian against finite differences of the ground-truth tool pose.
        let mut jac = DMatrix::zeros(6, n);
        model::tool_jacobian(&model, &mut ws, &q, &mut jac);
        let h = 1e-6;
        for k in 0..n {
            let mut qp = q.clone();
            let mut qm = q.clone();
            qp[k] += h;
            qm[k] -= h;
            let (tp, tm) = (truth(&recs, &qp).tool, truth(&recs, &qm).tool);
            let v = (col(&tp, 3) - col(&tm, 3)) / (2.0 * h);
            let dr = (tp.fixed_view::<3, 3>(0, 0) - tm.fixed_view::<3, 3>(0, 0)) / (2.0 * h);
            let wsk = dr * t.tool.fixed_view::<3, 3>(0, 0).transpose();
            let wv = nalgebra::Vector3::new(wsk[(2, 1)], wsk[(0, 2)], wsk[(1, 0)]);
            for r in 0..3 {
                prop_assert!((jac[(r, k)] - v[r]).abs() < 1e-5, "J lin col {k}");
                prop_assert!((jac[(3 + r, k)] - wv[r]).abs() < 1e-5, "J ang col {k}");
            }
        }
    }
    Ok(())
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 128, .. ProptestConfig::default() })]
    #[test]
    fn random_assemblies_match_ground_truth(seed in any::<u64>()) {
        check_assembly(seed)?;
    }
}

#[test]
fn lwa4p_assemblies_match_ground_truth() {
    for asm in ["I", "II", "III"] {
        let recs = lwa4p(asm);
        let model = Model::from_records(&recs, &SynthesisOptions::default()).unwrap();
        let mut ws = Workspace::new(&model);
        let mut g = Gen::new(7);
        let q = random_q(&recs, &mut g, 1.0);
        let dq = random_q(&recs, &mut g, 0.5);
        let ddq = random_q(&recs, &mut g, 1.0);
        let n = model.dof();
        let mut tau = vec![0.0; n];
        model::rnea(&model, &mut ws, &q, &dq, &ddq, &mut tau);
        let tau_true = truth_torque(&recs, &q, &dq, &ddq);
        let err = (DVector::from_vec(tau.clone()) - &tau_true).abs().max();
        assert!(
            err < 1e-6 * (1.0 + tau_true.abs().max()),
            "{asm}: {tau:?} vs {tau_true}"
        );
        let tool = model::tool_pose(&model, &mut ws, &q);
        assert!((tool - truth(&recs, &q).tool).abs().max() < 1e-9, "{asm}");
    }
}
