//! Kinematic Kalman filter on a quantized sinusoid: its velocity beats finite differences.

use modrob_model::control::{KalmanTuning, KinematicKalmanFilter};

fn quantize(x: f64, step: f64) -> f64 {
    (x / step).floor() * step
}

#[test]
fn velocity_rms_beats_finite_differences() {
    let (dt, step) = (2e-3, 1e-4); // 500 Hz, ~2^16 counts per joint revolution
    let (amp, w) = (1.0, 2.0 * std::f64::consts::PI * 0.5);
    // Jerk amplitude A ω³ ≈ 31 rad/s³; PSD chosen for the signal band.
    let mut kf = KinematicKalmanFilter::new(dt, &[KalmanTuning::new(step, 2e3); 2]).unwrap();
    let (mut sq_kf, mut sq_fd, mut count) = (0.0, 0.0, 0);
    let mut prev = None;
    for k in 0..5000 {
        let t = k as f64 * dt;
        // Joint 1 the sinusoid, joint 0 a phase-shifted copy (independent filters).
        let z = [
            quantize(amp * (w * t + 1.0).sin(), step),
            quantize(amp * (w * t).sin(), step),
        ];
        kf.update(&z).unwrap();
        let v_true = amp * w * (w * t).cos();
        if let Some(p) = prev
            && t > 1.0
        {
            // Backward difference: the causal estimate available at the same instant.
            let fd = (z[1] - p) / dt;
            sq_fd += (fd - v_true) * (fd - v_true);
            sq_kf += (kf.velocity()[1] - v_true) * (kf.velocity()[1] - v_true);
            count += 1;
        }
        prev = Some(z[1]);
    }
    let (rms_kf, rms_fd) = ((sq_kf / count as f64).sqrt(), (sq_fd / count as f64).sqrt());
    eprintln!("velocity RMS: kalman {rms_kf:.3e} rad/s, backward difference {rms_fd:.3e} rad/s");
    assert!(
        rms_kf < 0.5 * rms_fd,
        "kalman {rms_kf:e} vs finite difference {rms_fd:e}"
    );
    // The estimate is also close in absolute terms (|v| up to π rad/s).
    assert!(rms_kf < 0.02, "kalman RMS {rms_kf:e}");
}

#[test]
fn gain_converges_to_steady_state() {
    let mut kf = KinematicKalmanFilter::new(1e-3, &[KalmanTuning::new(1e-4, 1e3)]).unwrap();
    kf.update(&[0.0]).unwrap();
    for _ in 0..3000 {
        kf.update(&[0.0]).unwrap();
    }
    assert!(kf.is_steady_state(0));
    let g1 = kf.gain(0);
    kf.update(&[0.0]).unwrap();
    let g2 = kf.gain(0);
    for i in 0..3 {
        assert!(
            (g1[i] - g2[i]).abs() <= 1e-9 * g1[i].abs(),
            "{g1:?} vs {g2:?}"
        );
        assert!(g1[i] > 0.0);
    }
    assert!(g1[0] < 1.0);
    kf.reset();
    kf.update(&[0.0]).unwrap();
    assert!(!kf.is_steady_state(0));
}

#[test]
fn bad_tuning_and_inputs_are_rejected() {
    assert!(KinematicKalmanFilter::new(0.0, &[KalmanTuning::new(1e-4, 1.0)]).is_err());
    let e = KinematicKalmanFilter::new(
        1e-3,
        &[KalmanTuning::new(1e-4, 1.0), KalmanTuning::new(1e-4, -1.0)],
    )
    .unwrap_err();
    assert!(e.to_string().contains("jerk_psd of joint 1"), "{e}");
    let mut kf = KinematicKalmanFilter::new(1e-3, &[KalmanTuning::new(1e-4, 1.0)]).unwrap();
    assert!(kf.update(&[0.0, 1.0]).is_err());
    let e = kf.update(&[f64::NAN]).unwrap_err();
    assert!(e.to_string().contains("encoder position[0]"), "{e}");
}
