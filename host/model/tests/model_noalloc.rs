//! No algorithm allocates per call: a counting global allocator counts the allocations made by this
//! thread while the algorithms run on a preallocated workspace (LWA-4P I and a random assembly with
//! prismatic joints), and the count must stay 0. The counter itself is checked to see allocations.

mod model_common;

use std::sync::Arc;

use modrob_model::control::ArmDynamics;
use modrob_model::{self as model, Model, ModelDynamics, SynthesisOptions, Workspace};
use nalgebra::DMatrix;

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::count;

fn run_all(model: &Model) {
    let n = model.dof();
    let mut ws = Workspace::new(model);
    let mut md = ModelDynamics::new(Arc::new(model.clone()));
    let q: Vec<f64> = (0..n).map(|i| 0.1 * i as f64 - 0.2).collect();
    let dq: Vec<f64> = (0..n).map(|i| 0.3 - 0.05 * i as f64).collect();
    let dqr: Vec<f64> = (0..n).map(|i| 0.2 + 0.01 * i as f64).collect();
    let ddq: Vec<f64> = (0..n).map(|i| 0.5 * i as f64).collect();
    let mut tau = vec![0.0; n];
    let mut mm = DMatrix::zeros(n, n);
    let mut jac = DMatrix::zeros(6, n);
    let (allocs, ()) = count(|| {
        for _ in 0..3 {
            model::rnea(model, &mut ws, &q, &dq, &ddq, &mut tau);
            model::rnea_modified(model, &mut ws, &q, &dq, &dqr, &ddq, &mut tau);
            model::gravity(model, &mut ws, &q, &mut tau);
            model::coriolis(model, &mut ws, &q, &dq, &mut tau);
            model::coriolis_times(model, &mut ws, &q, &dq, &dqr, &mut tau);
            model::mass_matrix(model, &mut ws, &q, &mut mm);
            model::mass_matrix_rnea(model, &mut ws, &q, &mut mm);
            model::forward_kinematics(model, &mut ws, &q);
            std::hint::black_box(model::tool_pose(model, &mut ws, &q));
            model::tool_jacobian(model, &mut ws, &q, &mut jac);
            md.inverse_dynamics(&q, &dq, &dqr, &ddq, &mut tau);
            md.gravity(&q, &mut tau);
        }
    });
    assert_eq!(
        allocs, 0,
        "{allocs} allocations in the real-time algorithms"
    );
}

#[test]
fn algorithms_do_not_allocate() {
    // The counter works: a Vec allocates once.
    let (a, v) = count(|| vec![1u8; 64]);
    assert_eq!(a, 1);
    drop(v);

    let lwa = Model::from_records(&model_common::lwa4p("I"), &SynthesisOptions::default()).unwrap();
    run_all(&lwa);
    // A random assembly that contains a prismatic joint.
    let seed = (0..)
        .find(|s| {
            model_common::random_assembly(*s, 8).iter().any(|r| {
                r.joint()
                    .is_some_and(|j| j.joint.joint_type == protocol::record::JointType::Prismatic)
            })
        })
        .unwrap();
    let m = Model::from_records(
        &model_common::random_assembly(seed, 8),
        &SynthesisOptions::default(),
    )
    .unwrap();
    run_all(&m);
}
