//! `check_limits` on the LWA-4P (assembly II): the paper's trajectory from a start position near
//! a limit is refused over its whole period but allowed over a run short enough to stay inside;
//! explicit moves are walked whole whatever the horizon. The limits (±π, π/2 rad/s) and the
//! amplitudes (ρ₅ = −0.7π) are the records' and the paper's; the times follow from
//! `shape(t) = sin(πt/10) sin(πt/5)` by hand.

use modrob_model::control::PaperTrajectory;
use modrob_model::control::motion::{Motion, MotionError, check_limits};
use modrob_model::{Model, SynthesisOptions};

fn model() -> Model {
    let path = modrob_records::default_modules();
    let recs = modrob_records::characterization::load_assembly(&path, "II").unwrap();
    Model::from_records(&recs, &SynthesisOptions::default()).unwrap()
}

#[test]
fn the_paper_trajectory_is_checked_over_the_run_and_moves_whole() {
    let m = model();
    // shape = 2 sin²x cos x (x = πt/10) peaks at cos x = 1/√3: 0.770 at t = 3.04 s and rises
    // until then, to 0.559 at t = 2 s. Joint 5 (ρ = −0.7π = −2.199) from −1.6 reaches
    // −1.6 − 1.693 = −3.293 < −π within the period, but only −1.6 − 1.229 = −2.829 in 2 s.
    let q0 = [0.0, 0.0, 0.0, 0.0, -1.6, 0.0];
    let paper = Motion::Paper(PaperTrajectory::new(6));
    match check_limits(&m, &paper, &q0, None) {
        Err(MotionError::Limit {
            joint: 5,
            quantity: "position",
            ..
        }) => {}
        other => panic!("{other:?}"),
    }
    check_limits(&m, &paper, &q0, Some(2.0)).unwrap();
    // A move beyond the upper limit is refused even if the run would end before reaching it.
    let goto = Motion::Goto {
        target: vec![0.0, 0.0, 0.0, 0.0, 0.0, 4.0],
        duration_s: 20.0,
    };
    assert!(matches!(
        check_limits(&m, &goto, &[0.0; 6], Some(1.0)),
        Err(MotionError::Limit { joint: 6, .. })
    ));
}
