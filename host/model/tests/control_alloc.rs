//! Every controller's cycle and the Kalman update allocate nothing: counted with a global
//! allocator wrapper (this test binary only).

mod control_common;
use control_common::*;
use modrob_model::control::*;

#[path = "support/counting_alloc.rs"]
mod counting_alloc;
use counting_alloc::Counter;

#[test]
fn cycles_do_not_allocate() {
    let mut arm = TwoLink::default();
    let j = joints(&arm.rotor, &[[2.0, 1.0], [1.5, 0.8]], 100.0);
    let f = FrictionConfig::default();
    let mut controllers: Vec<Box<dyn Controller>> = vec![
        Box::new(InverseDynamics::new(&j, IdGains::paper(2), f).unwrap()),
        Box::new(PassivityBased::new(&j, PbGains::paper(2), f).unwrap()),
        Box::new(
            PassivityBased::adaptive(&j, PbGains::paper(2), AdaptationGains::paper(2), f).unwrap(),
        ),
        Box::new(DecentralizedPid::new(&j, PidTuning::default(), f).unwrap()),
        Box::new(GravityHold::new(&j).unwrap()),
    ];
    let mut kf = KinematicKalmanFilter::new(2e-3, &[KalmanTuning::new(1e-4, 1e3); 2]).unwrap();
    let traj = PaperTrajectory::new(2);
    let (mut qd, mut dqd, mut ddqd) = ([0.0; 2], [0.0; 2], [0.0; 2]);
    let mut tau = [0.0; 2];
    let q = [0.1, -0.2];
    let counter = Counter::start();
    for k in 0..100 {
        traj.sample(k as f64 * 2e-3, &mut qd, &mut dqd, &mut ddqd);
        kf.update(&q).unwrap();
        let state = Measured {
            q: &q,
            dq: kf.velocity(),
        };
        let r = Reference {
            q: &qd,
            dq: &dqd,
            ddq: &ddqd,
        };
        for c in controllers.iter_mut() {
            c.update(&mut arm, &state, &r, 2e-3, &mut tau).unwrap();
        }
    }
    let n = counter.stop();
    assert_eq!(n, 0, "{n} allocations in 100 cycles");
}
