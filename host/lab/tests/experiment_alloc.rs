//! The experiments' host cycle (`ControlStep::step` + `predicted_torque`, every law, Kalman
//! velocity) and the plant's step-and-measure allocate nothing after setup: counted with a
//! global allocator wrapper (this test binary only).

use std::sync::Arc;
use std::time::Duration;

use modrob_lab::experiment::{self, ControlStep, ControllerChoice, ExperimentSpec};
use modrob_model::{Model, SynthesisOptions};

// One copy of the counting allocator for every host crate's tests: `modrob-model` owns it.
#[path = "../../model/tests/support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::Counter;

#[test]
fn the_host_cycle_and_the_plant_step_do_not_allocate() {
    let path = std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../data/modules/schunk-lwa4p.toml"
    ));
    for c in [
        ControllerChoice::Id,
        ControllerChoice::Pb,
        ControllerChoice::Pbafc,
        ControllerChoice::Pid,
    ] {
        let spec = ExperimentSpec::from_file(&path, "I", c).unwrap();
        let served = experiment::served_records(&spec.records).unwrap();
        let model = Arc::new(Model::from_records(&served, &SynthesisOptions::default()).unwrap());
        let mut plant = experiment::build_plant(&spec).unwrap();
        let n = plant.dof();
        let res: Vec<f64> = (0..n).map(|j| plant.encoder_resolution(j)).collect();
        let mut step = ControlStep::new(&spec, model, &res, 0.0).unwrap();
        let (mut q, mut tau, mut tau_model) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let period = Duration::from_millis(2);
        let counter = Counter::start();
        for k in 0..200 {
            plant.measure_q_into(&mut q);
            step.step(k as f64 * 2e-3, &q, None, &mut tau).unwrap();
            step.predicted_torque(&mut tau_model);
            plant.set_torque(&tau).unwrap();
            plant.advance(period).unwrap();
        }
        assert_eq!(counter.stop(), 0, "{c:?}");
        assert!(tau.iter().any(|t| *t != 0.0));
    }
}
