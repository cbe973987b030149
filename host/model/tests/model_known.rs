//! Known answers: the extended D-H table of the LWA-4P assembly I, derived by hand from the module
//! data (data/modules/schunk-lwa4p.toml, paper Table I) with the rules of `synthesis.md` §3.
//!
//! Chain: PB1.1 PB1.2 L1 PB2.1 PB2.2 L2 PB3.1 PB3.2 EE. All proximal parts are zero, so B = I.
//! * Row 1: F'_1 = A^dl(PB1.1) = Tz(0.1013) Rx(−π/2) Tz(0.1013): P = (0, 0.1013, 0.1013),
//!   A = (0, 1, 0) → intersecting axes, v = (1, 0, 0), s = +1, φ_1 = 0; O = (0, 0, −1) so
//!   α_1 = atan2(−1, 0) = −π/2, γ_1 = 0, a_1 = 0, n_1 = (0 − 0.1013)/(−1) = 0.1013,
//!   p_1 = 0·n − 0.1013 = −0.1013, d_1 = −p_1 = 0.1013.
//! * Row 2: F'_2 = A^l(L1) = Rz(−π/2) Tx(0.35) Rx(π) Rz(−π/2): P = (0, −0.35, 0), A = (0, 0, −1)
//!   → parallel axes, P' = Rᵀ P = (0, 0.35, 0), φ_2 = π/2; then N = (0, −1, 0), O = (−1, 0, 0):
//!   α_2 = atan2(0, −1) = π, γ_2 = atan2(−1, 0) = −π/2, a_2 = 0.35 (the length of L1),
//!   n_2 = 0, p_2 = 0, d_2 = n_1 − p_2 = 0.1013.
//! * Row 3 = row 1 of PB2.1 after φ_2: α_3 = −π/2, γ_3 = 0 − φ_2 = −π/2, n_3 = 0.1013, d_3 = 0.1013.
//! * Row 4: F'_4 = A^l(L2): P = (0, 0.0748, 0.1999), A = (0, −1, 0) → v = (−1, 0, 0), s = −1,
//!   v = (1, 0, 0), φ_4 = 0; O = (0, 0, 1): α_4 = π/2, γ_4 = 0, a_4 = 0, n_4 = −0.0748,
//!   p_4 = −0.1999, d_4 = 0.1013 + 0.1999 = 0.3012.
//! * Row 5 (PB3.1): α_5 = −π/2, γ_5 = 0, n_5 = 0.0748, p_5 = −0.0748, d_5 = −0.0748 + 0.0748 = 0.
//! * Row 6 (PB3.2 + EE): F'_6 = Tz(0.08), overlapped → φ_6 = 0, α_6 = 0, p_6 = −0.08, n_6 = 0,
//!   d_6 = 0.0748 + 0.08 = 0.1548; tool = I.
//!
//! Bodies: 3.9 (PB1.1 housing), 1.62 (L1), 3.9 (PB2.1), 1.0 (L2), 1.8 (PB3.1), 0.1 + 1.4 (PB3.2 + EE) kg.

mod model_common;

use modrob_model::{Model, SynthesisOptions};
use protocol::record::JointType;
use std::f64::consts::{FRAC_PI_2, PI};

/// Difference of two angles, wrapped to (−π, π].
fn angle_diff(a: f64, b: f64) -> f64 {
    let d = (a - b).rem_euclid(2.0 * PI);
    if d > PI { d - 2.0 * PI } else { d }
}

#[test]
fn lwa4p_assembly_i_dh_table() {
    let model =
        Model::from_records(&model_common::lwa4p("I"), &SynthesisOptions::default()).unwrap();
    assert_eq!(model.dof(), 6);
    // (a, α, γ, d, p, n) by hand, above.
    let want = [
        (0.0, -FRAC_PI_2, 0.0, 0.1013, -0.1013, 0.1013),
        (0.35, PI, -FRAC_PI_2, 0.1013, 0.0, 0.0),
        (0.0, -FRAC_PI_2, -FRAC_PI_2, 0.1013, -0.1013, 0.1013),
        (0.0, FRAC_PI_2, 0.0, 0.3012, -0.1999, -0.0748),
        (0.0, -FRAC_PI_2, 0.0, 0.0, -0.0748, 0.0748),
        (0.0, 0.0, 0.0, 0.1548, -0.08, 0.0),
    ];
    // f32 storage of the records: lengths agree to ~1e-8 m, angles to ~1e-7 rad.
    for (i, (row, w)) in model.dh().iter().zip(want).enumerate() {
        assert_eq!(row.joint, JointType::Revolute);
        assert!((row.a - w.0).abs() < 1e-6, "a_{}: {}", i + 1, row.a);
        assert!(
            angle_diff(row.alpha, w.1).abs() < 1e-6,
            "alpha_{}: {}",
            i + 1,
            row.alpha
        );
        assert!(
            angle_diff(row.gamma, w.2).abs() < 1e-6,
            "gamma_{}: {}",
            i + 1,
            row.gamma
        );
        assert!((row.d - w.3).abs() < 1e-6, "d_{}: {}", i + 1, row.d);
        assert!((row.p - w.4).abs() < 1e-6, "p_{}: {}", i + 1, row.p);
        assert!((row.n - w.5).abs() < 1e-6, "n_{}: {}", i + 1, row.n);
    }
    assert!((model.base() - nalgebra::Matrix4::identity()).abs().max() < 1e-12);
    assert!((model.tool() - nalgebra::Matrix4::identity()).abs().max() < 1e-6);
    let masses: Vec<f64> = model.bodies().iter().map(|b| b.mass).collect();
    for (m, w) in masses.iter().zip([3.9, 1.62, 3.9, 1.0, 1.8, 1.5]) {
        assert!((m - w).abs() < 1e-6, "{masses:?}");
    }
    // Rotor: k_r² I_m = 160² · 2.7e-5 = 0.6912 kg·m² for the PB1/PB2 joints.
    assert!((model.joints()[0].rotor - 0.6912).abs() < 1e-6);
}

#[test]
fn assemblies_ii_and_iii_end_at_the_last_joint() {
    for (asm, dof) in [("II", 6), ("III", 4)] {
        let model =
            Model::from_records(&model_common::lwa4p(asm), &SynthesisOptions::default()).unwrap();
        assert_eq!(model.dof(), dof);
        // Joint N is the last module: the last row is its distal part (PB3.2 / PB2.2: all zero).
        let last = model.dh().last().unwrap();
        assert_eq!((last.a, last.p, last.n), (0.0, 0.0, 0.0));
    }
}

#[test]
fn bad_records_are_refused_naming_the_module() {
    let mut recs = model_common::lwa4p("I");
    if let protocol::record::ModuleBody::Link(l) = &mut recs[2].body {
        l.mass.mass = f32::NAN;
    }
    let err = Model::from_records(&recs, &SynthesisOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("L1") && err.contains("1007") && err.contains("link.mass"),
        "{err}"
    );

    let recs: Vec<_> = model_common::lwa4p("I")
        .into_iter()
        .filter(|r| r.joint().is_none())
        .collect();
    let err = Model::from_records(&recs, &SynthesisOptions::default())
        .unwrap_err()
        .to_string();
    assert!(err.contains("no joint"), "{err}");

    let mut recs = model_common::lwa4p("I");
    let ee = recs.pop().unwrap();
    recs.insert(3, ee);
    let err = Model::from_records(&recs, &SynthesisOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("EE") && err.contains("1009") && err.contains("last"),
        "{err}"
    );
}

#[test]
fn near_parallel_axes_within_the_guard_are_refused_or_warned() {
    // Axis 3 tilted by 1e-4 rad about the x axis of L1's output frame, which is perpendicular to the
    // common normal of axes 2 and 3 (along y of J⁺_2): the axes are within ε = 1e-3 of parallel, and
    // meet ~3.5 km away, which a row with n = 0 cannot represent.
    let mut recs = model_common::lwa4p("I");
    if let protocol::record::ModuleBody::Joint(j) = &mut recs[3].body {
        j.proximal.kinematics.alpha = 1e-4;
    }
    let err = Model::from_records(&recs, &SynthesisOptions::default())
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("D-H row 2") && err.contains("PB1.2") && err.contains("PB2.1"),
        "{err}"
    );
    let model = Model::from_records(
        &recs,
        &SynthesisOptions {
            warn_on_inconsistency: true,
            ..SynthesisOptions::default()
        },
    )
    .unwrap();
    assert_eq!(model.warnings().len(), 1);
    assert!(model.warnings()[0].contains("D-H row 2"));

    // A tilt about the common normal itself is exactly representable (α absorbs it): accepted.
    let mut recs = model_common::lwa4p("I");
    if let protocol::record::ModuleBody::Link(l) = &mut recs[2].body {
        l.alpha = (PI - 1e-4) as f32;
    }
    assert!(Model::from_records(&recs, &SynthesisOptions::default()).is_ok());
}
