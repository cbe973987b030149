//! The paper's test trajectory: values, amplitudes and analytic derivatives.

use modrob_model::control::PaperTrajectory;
use std::f64::consts::PI;

fn sample(t: &PaperTrajectory, time: f64) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let n = t.dof();
    let (mut q, mut dq, mut ddq) = (vec![0.0; n], vec![0.0; n], vec![0.0; n]);
    t.sample(time, &mut q, &mut dq, &mut ddq);
    (q, dq, ddq)
}

#[test]
fn derivatives_match_finite_differences() {
    let traj = PaperTrajectory::new(6);
    let h = 1e-5;
    for k in 0..200 {
        let t = k as f64 * 0.1 + 0.013;
        let (q, dq, ddq) = sample(&traj, t);
        let (qp, dqp, _) = sample(&traj, t + h);
        let (qm, dqm, _) = sample(&traj, t - h);
        for i in 0..6 {
            let fd_v = (qp[i] - qm[i]) / (2.0 * h);
            let fd_a = (dqp[i] - dqm[i]) / (2.0 * h);
            assert!(
                (fd_v - dq[i]).abs() < 1e-7,
                "t={t} joint {i}: q̇ {} vs fd {fd_v}",
                dq[i]
            );
            assert!(
                (fd_a - ddq[i]).abs() < 1e-7,
                "t={t} joint {i}: q̈ {} vs fd {fd_a}",
                ddq[i]
            );
        }
        let _ = q;
    }
}

#[test]
fn paper_values() {
    let traj = PaperTrajectory::new(6);
    let expect = [-6.0, 2.0, -3.0, 5.0, -7.0, 7.0].map(|x| x * PI / 10.0);
    assert_eq!(traj.amplitudes(), &expect);
    let (q, dq, _) = sample(&traj, 0.0);
    assert!(q.iter().chain(&dq).all(|v| *v == 0.0));
    // q_d(2.5) = ρ sin(π/4) sin(π/2) = ρ/√2.
    let (q, _, _) = sample(&traj, 2.5);
    for i in 0..6 {
        assert!((q[i] - expect[i] / 2f64.sqrt()).abs() < 1e-12);
    }
    // Period 20 s.
    let (a, _, _) = sample(&traj, 3.7);
    let (b, _, _) = sample(&traj, 23.7);
    for i in 0..6 {
        assert!((a[i] - b[i]).abs() < 1e-12);
    }
}

#[test]
fn fewer_and_more_joints() {
    assert_eq!(
        PaperTrajectory::new(4).amplitudes(),
        &PaperTrajectory::new(6).amplitudes()[..4]
    );
    let eight = PaperTrajectory::new(8);
    assert_eq!(eight.amplitudes()[6], eight.amplitudes()[0]);
    assert_eq!(eight.amplitudes()[7], eight.amplitudes()[1]);
}
