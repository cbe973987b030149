//! The host's synthesized model (extended D-H table, Newton-Euler in D-H frames) against the
//! sim's independent plant (bodies composed from module transforms, world-frame Jacobian M and
//! recursion): same torques, inertia matrix, gravity and tool pose for the same records.

#[path = "../../sim/tests/plant_support/mod.rs"]
mod plant_support;

use modrob_model::{self as model, Model, SynthesisOptions, Workspace};
use nalgebra::{DMatrix, DVector};
use protocol::record::ModuleRecord;
use sim::plant::Chain;
use sim::rng::SimRng;

fn close(what: &str, tag: &str, a: &DVector<f64>, b: &DVector<f64>, scale: f64, rel: f64) {
    let err = (a - b).amax();
    assert!(
        err <= rel * scale,
        "{tag}: {what} differs by {err:e} (scale {scale}): host {a} plant {b}"
    );
}

/// Compares host and plant at 8 random states; `rel` is the relative bound.
fn compare(tag: &str, records: &[ModuleRecord], seed: u64, rel: f64) {
    let model = Model::from_records(records, &SynthesisOptions::default())
        .unwrap_or_else(|e| panic!("{tag}: host refused the assembly: {e}"));
    let chain = Chain::from_records(records).unwrap();
    let n = chain.dof();
    assert_eq!(model.dof(), n, "{tag}");
    let mut ws = Workspace::new(&model);
    let mut rng = SimRng::new(seed);
    let reach = chain.reach();
    for _ in 0..8 {
        let mut v = |s: f64| -> Vec<f64> { (0..n).map(|_| rng.uniform(-s, s)).collect() };
        let (q, dq, ddq) = (v(3.0), v(2.0), v(5.0));
        // Tool pose.
        let host_tool = model::tool_pose(&model, &mut ws, &q);
        let plant_tool = chain.tool_pose(&q).to_homogeneous();
        let err = (host_tool - plant_tool).amax();
        assert!(err <= rel * reach, "{tag}: tool pose differs by {err:e} m");
        // Inertia matrix (both with k_r² I_m on the diagonal).
        let mut m_host = DMatrix::zeros(n, n);
        model::mass_matrix(&model, &mut ws, &q, &mut m_host);
        let m_plant = chain.mass_matrix(&q);
        let err = (&m_host - &m_plant).amax();
        assert!(
            err <= rel * m_plant.amax(),
            "{tag}: M differs by {err:e}:\n{m_host}\n{m_plant}"
        );
        // Gravity.
        let mut g_host = vec![0.0; n];
        model::gravity(&model, &mut ws, &q, &mut g_host);
        let g_plant = chain.gravity(&q);
        close(
            "g(q)",
            tag,
            &DVector::from_vec(g_host),
            &g_plant,
            1.0 + g_plant.amax(),
            rel,
        );
        // Inverse dynamics: the host's RNEA is rigid-body only, so add k_r² I_m q̈ to it.
        let mut tau = vec![0.0; n];
        model::rnea(&model, &mut ws, &q, &dq, &ddq, &mut tau);
        for (j, t) in tau.iter_mut().enumerate() {
            *t += chain.joints()[j].reflected_inertia * ddq[j];
        }
        let t_plant = chain.inverse_dynamics(&q, &dq, &ddq);
        close(
            "τ = M q̈ + C q̇ + g",
            tag,
            &DVector::from_vec(tau),
            &t_plant,
            1.0 + t_plant.amax(),
            rel,
        );
    }
}

#[test]
fn lwa4p_assemblies_agree() {
    for a in ["I", "II", "III"] {
        compare(&format!("LWA-4P {a}"), &plant_support::lwa4p(a), 1, 1e-9);
    }
}

/// Generic geometry (no axes parallel by design): agreement to 1e-9 relative.
#[test]
fn random_generic_assemblies_agree() {
    for seed in 0..40u64 {
        let records = plant_support::random_assembly_with(
            1000 + seed,
            1 + (seed as usize % 7),
            seed % 3 == 0,
            false,
        );
        compare(
            &format!("random seed {}", 1000 + seed),
            &records,
            seed,
            1e-9,
        );
    }
}

/// Right angles stored as f32 tilt axes that are parallel by design by ~1e-7 rad; the D-H table
/// represents them as exactly parallel (synthesis.md §4 accepts 1e-6·L), so here the bound is
/// 1e-6 relative. Measured: seed 1004, the first over 1e-9, differs by 6.8e-8 m on the tool pose.
#[test]
fn random_designed_assemblies_agree_within_f32_tilt() {
    for seed in 0..40u64 {
        let records =
            plant_support::random_assembly(1000 + seed, 1 + (seed as usize % 7), seed % 3 == 0);
        compare(
            &format!("random seed {}", 1000 + seed),
            &records,
            seed,
            1e-6,
        );
    }
}
