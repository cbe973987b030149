//! `modrob control --omega-n/--zeta/--pb-gain` reach the control law: on the nominal plant the
//! inverse-dynamics error dynamics `ë + 2ζω_n ė + ω_n² e = 0` are driven by what the model
//! leaves out (friction, the zero-order hold of each 1 ms torque), so the tracking error grows
//! as ω_n falls (for a constant disturbance as 1/ω_n²; the hold's share grows more slowly).
//! Only that direction and a conservative factor are asserted: they come from the physics, not
//! from the code.

use modrob_rt::control_loop::{ControllerKind, Tuning};

fn max_error(kind: ControllerKind, tuning: Tuning) -> f64 {
    let path = modrob_records::default_modules();
    let recs = modrob_records::characterization::load_assembly(&path, "II").unwrap();
    let plant = sim::plant::PlantConfig::nominal(&recs);
    let run = modrob_lab::inprocess::TrackRun {
        kind,
        tuning,
        plant,
        seed: 1,
        rate_hz: 1000,
        duration_s: 2.0,
        motion: modrob_rt::control_loop::MotionRequest::Paper,
    };
    modrob_lab::inprocess::track(&recs, "II", run)
        .unwrap()
        .summary
        .max_all
}

#[test]
fn a_lower_natural_frequency_tracks_looser_and_the_paper_s_is_the_default() {
    let paper = max_error(ControllerKind::Id, Tuning::default());
    let soft = max_error(
        ControllerKind::Id,
        Tuning {
            omega_n: 15.0,
            ..Tuning::default()
        },
    );
    // Measured 2.8× (seed 1); (55/15)² ≈ 13 would be a pure constant disturbance.
    assert!(
        soft > 2.0 * paper,
        "ω_n 15: {soft} rad, ω_n 55: {paper} rad"
    );
    assert_eq!(Tuning::default().omega_n, 55.0);
    assert_eq!(Tuning::default().zeta, 0.65);
    assert_eq!(Tuning::default().pb_gain, 30.0);
}

#[test]
fn the_passivity_gain_reaches_the_pb_law() {
    let paper = max_error(ControllerKind::Pb, Tuning::default());
    let soft = max_error(
        ControllerKind::Pb,
        Tuning {
            pb_gain: 5.0,
            ..Tuning::default()
        },
    );
    assert!(soft > 2.0 * paper, "K 5: {soft} rad, K 30: {paper} rad");
}
