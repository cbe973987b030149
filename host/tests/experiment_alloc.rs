//! The experiments' host cycle (`ControlStep::step` + `predicted_torque`, every law, Kalman
//! velocity) and the plant's step-and-measure allocate nothing after setup: counted with a
//! global allocator wrapper (this test binary only).

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::Arc;
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Duration;

use host::experiment::{self, ControlStep, ControllerChoice, ExperimentSpec};
use host::model::{Model, SynthesisOptions};

struct Counting;
static ALLOCS: AtomicUsize = AtomicUsize::new(0);

thread_local! {
    /// Only this test's thread counts: the harness allocates on its own threads meanwhile.
    static ARMED: std::cell::Cell<bool> = const { std::cell::Cell::new(false) };
}

fn count() {
    if ARMED.with(|a| a.get()) {
        ALLOCS.fetch_add(1, Ordering::Relaxed);
    }
}

// SAFETY: forwards to the system allocator unchanged; only counts calls.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
        count();
        // SAFETY: same contract as the caller's.
        unsafe { System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

#[test]
fn the_host_cycle_and_the_plant_step_do_not_allocate() {
    let path = std::path::PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../data/modules/schunk-lwa4p.toml"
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
        ALLOCS.store(0, Ordering::Relaxed);
        ARMED.with(|a| a.set(true));
        for k in 0..200 {
            plant.measure_q_into(&mut q);
            step.step(k as f64 * 2e-3, &q, None, &mut tau).unwrap();
            step.predicted_torque(&mut tau_model);
            plant.set_torque(&tau).unwrap();
            plant.advance(period).unwrap();
        }
        ARMED.with(|a| a.set(false));
        assert_eq!(ALLOCS.load(Ordering::Relaxed), 0, "{c:?}");
        assert!(tau.iter().any(|t| *t != 0.0));
    }
}
