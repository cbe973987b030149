//! ns per control cycle of every controller (and the Kalman update), generic over the model.
//!
//! Two models: the hand-written planar 2-link arm from the tests, and the synthesized
//! [`modrob_model::ModelDynamics`] of LWA-4P assembly I (6 joints, built through the record path).

use criterion::{Criterion, criterion_group, criterion_main};
use modrob_model::control::*;
use std::hint::black_box;

#[path = "../tests/control_common/mod.rs"]
mod control_common;
use control_common::{TwoLink, joints};

/// Benchmarks one cycle of each controller on `dynamics` with `params` (one per joint).
fn bench_model(
    c: &mut Criterion,
    label: &str,
    dynamics: &mut dyn ArmDynamics,
    params: &[JointParams],
) {
    let n = params.len();
    let f = FrictionConfig::default();
    let mut controllers: Vec<Box<dyn Controller>> = vec![
        Box::new(InverseDynamics::new(params, IdGains::paper(n), f).unwrap()),
        Box::new(PassivityBased::new(params, PbGains::paper(n), f).unwrap()),
        Box::new(
            PassivityBased::adaptive(params, PbGains::paper(n), AdaptationGains::paper(n), f)
                .unwrap(),
        ),
        Box::new(DecentralizedPid::new(params, PidTuning::default(), f).unwrap()),
        Box::new(GravityHold::new(params).unwrap()),
    ];
    let traj = PaperTrajectory::new(n);
    let (mut qd, mut dqd, mut ddqd) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    traj.sample(3.3, &mut qd, &mut dqd, &mut ddqd);
    let q: Vec<f64> = qd.iter().map(|x| x + 0.01).collect();
    let dq: Vec<f64> = dqd.iter().map(|x| x - 0.02).collect();
    let mut tau = vec![0.0; n];
    let mut group = c.benchmark_group(format!("control/{label}"));
    for ctrl in controllers.iter_mut() {
        group.bench_function(ctrl.name(), |b| {
            b.iter(|| {
                let state = Measured {
                    q: black_box(&q),
                    dq: black_box(&dq),
                };
                let r = Reference {
                    q: &qd,
                    dq: &dqd,
                    ddq: &ddqd,
                };
                ctrl.update(dynamics, &state, &r, 2e-3, &mut tau).unwrap();
                black_box(&tau);
            })
        });
    }
    group.bench_function("inverse_dynamics_only", |b| {
        b.iter(|| {
            dynamics.inverse_dynamics(black_box(&q), &dq, &dq, &ddqd, &mut tau);
            black_box(&tau);
        })
    });
    let mut kf = KinematicKalmanFilter::new(2e-3, &vec![KalmanTuning::new(1e-4, 1e3); n]).unwrap();
    group.bench_function("kalman_update", |b| {
        b.iter(|| {
            // The cost is data-independent: a fixed sample is fine.
            kf.update(black_box(&q)).unwrap();
            black_box(kf.velocity());
        })
    });
    group.bench_function("paper_trajectory_sample", |b| {
        b.iter(|| traj.sample(black_box(4.2), &mut qd, &mut dqd, &mut ddqd))
    });
    group.finish();
}

fn two_link(c: &mut Criterion) {
    let mut arm = TwoLink::default();
    let params = joints(&arm.rotor.clone(), &[[2.0, 1.0], [1.5, 0.8]], 1e3);
    bench_model(c, "two_link", &mut arm, &params);
}

fn lwa4p_assembly_i(c: &mut Criterion) {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../data/modules/schunk-lwa4p.toml");
    let records = modrob_records::characterization::load_assembly(&path, "I").unwrap();
    let model =
        modrob_model::Model::from_records(&records, &modrob_model::SynthesisOptions::default())
            .unwrap();
    let params = model.joint_params();
    let mut dynamics = modrob_model::ModelDynamics::new(std::sync::Arc::new(model));
    bench_model(c, "lwa4p_I", &mut dynamics, &params);
}

criterion_group!(benches, two_link, lwa4p_assembly_i);
criterion_main!(benches);
