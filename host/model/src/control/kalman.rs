//! Kinematic Kalman filter per joint (Bélanger, Dobrovolny, Helmy & Zhang 1998, "Estimation of
//! angular velocity and acceleration from shaft-encoder measurements", IJRR 17(11)) — the paper's
//! joint-velocity estimate (§V).
//!
//! Per joint the state is `x = [q, q̇, q̈]` (rad, rad/s, rad/s²) driven by white jerk of power
//! spectral density `S_j` (rad²/s⁵); the measurement is the encoder position `z = q + v` with
//! `Var v = Δ²/12 + σ²` (uniform quantization of step Δ plus optional white noise σ). Discretized
//! exactly at the fixed sample time T:
//!
//! `Φ = [[1, T, T²/2], [0, 1, T], [0, 0, 1]]`,
//! `Q = S_j [[T⁵/20, T⁴/8, T³/6], [T⁴/8, T³/3, T²/2], [T³/6, T²/2, T]]`.
//!
//! The gain is time-varying (full covariance recursion per joint, 3×3, no allocation) and
//! converges to the steady-state gain within a few hundred samples; once a joint's gain changes
//! by less than 1e-12 relative between samples, the covariance recursion is skipped and the
//! filter runs with that steady-state gain (until [`KinematicKalmanFilter::reset`]). Tuning: `S_j` trades lag for
//! noise — larger follows faster motions, smaller smooths more; the steady-state velocity
//! bandwidth grows like `(S_j / R)^(1/6)`.

use super::error::{ControlError, check_finite};

type M3 = [[f64; 3]; 3];

/// Default jerk PSD S_j, rad²/s⁵: with the default 2¹⁹-count encoder (R = Δ²/12 ≈ 1.2e-11 rad²)
/// the velocity bandwidth `(S_j/R)^(1/6)` is ≈ 210 rad/s. The experiments' default and the
/// real-time CANopen arm's (position-only TPDOs) filter tuning.
pub const DEFAULT_JERK_PSD: f64 = 1.0e3;

/// Noise model of one joint.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct KalmanTuning {
    /// Encoder quantization step Δ at the joint, rad (e.g. `2π / (counts_per_rev · gear_ratio)`).
    pub resolution: f64,
    /// Additional white measurement noise σ, rad.
    pub noise_std: f64,
    /// Jerk power spectral density S_j, rad²/s⁵.
    pub jerk_psd: f64,
    /// Standard deviation of the initial velocity guess (0), rad/s.
    pub initial_velocity_std: f64,
    /// Standard deviation of the initial acceleration guess (0), rad/s².
    pub initial_acceleration_std: f64,
}

impl KalmanTuning {
    /// Quantization Δ (rad) and jerk PSD S_j (rad²/s⁵); no extra noise; initial uncertainty
    /// 1 rad/s and 10 rad/s².
    pub fn new(resolution: f64, jerk_psd: f64) -> Self {
        KalmanTuning {
            resolution,
            noise_std: 0.0,
            jerk_psd,
            initial_velocity_std: 1.0,
            initial_acceleration_std: 10.0,
        }
    }

    /// Measurement variance `Δ²/12 + σ²`, rad².
    pub fn measurement_variance(&self) -> f64 {
        self.resolution * self.resolution / 12.0 + self.noise_std * self.noise_std
    }
}

/// One filter per joint with a common fixed sample time.
#[derive(Clone, Debug)]
pub struct KinematicKalmanFilter {
    dt: f64,
    phi: M3,
    tuning: Vec<KalmanTuning>,
    q_noise: Vec<M3>,
    r: Vec<f64>,
    p: Vec<M3>,
    q: Vec<f64>,
    dq: Vec<f64>,
    ddq: Vec<f64>,
    /// Last gain per joint; once it stops changing the covariance recursion is skipped.
    k: Vec<[f64; 3]>,
    converged: Vec<bool>,
    initialized: bool,
}

/// Relative gain change below which a joint's filter is treated as steady-state.
const GAIN_CONVERGED: f64 = 1e-12;

impl KinematicKalmanFilter {
    /// Filter for `tuning.len()` joints sampled every `dt` s.
    pub fn new(dt: f64, tuning: &[KalmanTuning]) -> Result<Self, ControlError> {
        if !(dt.is_finite() && dt > 0.0) {
            return Err(ControlError::TimeStep(dt));
        }
        for (joint, t) in tuning.iter().enumerate() {
            for (what, value, strict) in [
                ("resolution", t.resolution, false),
                ("noise_std", t.noise_std, false),
                ("jerk_psd", t.jerk_psd, true),
                ("initial_velocity_std", t.initial_velocity_std, false),
                (
                    "initial_acceleration_std",
                    t.initial_acceleration_std,
                    false,
                ),
            ] {
                let ok = value.is_finite() && if strict { value > 0.0 } else { value >= 0.0 };
                if !ok {
                    return Err(ControlError::Parameter {
                        what,
                        joint,
                        value,
                        requirement: "must be finite and non-negative (jerk_psd positive)",
                    });
                }
            }
            if t.measurement_variance() <= 0.0 {
                return Err(ControlError::Parameter {
                    what: "resolution",
                    joint,
                    value: t.resolution,
                    requirement: "resolution or noise_std must be positive",
                });
            }
        }
        let n = tuning.len();
        let t = dt;
        let phi = [[1.0, t, t * t / 2.0], [0.0, 1.0, t], [0.0, 0.0, 1.0]];
        let q_noise = tuning
            .iter()
            .map(|k| {
                let s = k.jerk_psd;
                let (t2, t3) = (t * t, t * t * t);
                let (t4, t5) = (t3 * t, t3 * t2);
                [
                    [s * t5 / 20.0, s * t4 / 8.0, s * t3 / 6.0],
                    [s * t4 / 8.0, s * t3 / 3.0, s * t2 / 2.0],
                    [s * t3 / 6.0, s * t2 / 2.0, s * t],
                ]
            })
            .collect();
        Ok(KinematicKalmanFilter {
            dt,
            phi,
            r: tuning
                .iter()
                .map(KalmanTuning::measurement_variance)
                .collect(),
            tuning: tuning.to_vec(),
            q_noise,
            p: vec![[[0.0; 3]; 3]; n],
            q: vec![0.0; n],
            dq: vec![0.0; n],
            ddq: vec![0.0; n],
            k: vec![[0.0; 3]; n],
            converged: vec![false; n],
            initialized: false,
        })
    }

    /// Sample time, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// Processes one sample of encoder positions (rad), taken `dt` after the previous one. The
    /// first sample after construction or [`Self::reset`] initializes `q = z`, `q̇ = q̈ = 0`.
    pub fn update(&mut self, z: &[f64]) -> Result<(), ControlError> {
        check_finite("encoder position", z, self.q.len())?;
        if !self.initialized {
            for (i, &zi) in z.iter().enumerate() {
                let t = &self.tuning[i];
                self.q[i] = zi;
                self.dq[i] = 0.0;
                self.ddq[i] = 0.0;
                self.converged[i] = false;
                self.p[i] = [
                    [self.r[i], 0.0, 0.0],
                    [0.0, t.initial_velocity_std * t.initial_velocity_std, 0.0],
                    [
                        0.0,
                        0.0,
                        t.initial_acceleration_std * t.initial_acceleration_std,
                    ],
                ];
            }
            self.initialized = true;
            return Ok(());
        }
        let phi = &self.phi;
        for (i, &zi) in z.iter().enumerate() {
            // Predict: x⁻ = Φ x.
            let xp = mat_vec(phi, &[self.q[i], self.dq[i], self.ddq[i]]);
            let k = if self.converged[i] {
                self.k[i]
            } else {
                // P⁻ = Φ P Φᵀ + Q; with H = [1, 0, 0]: K = P⁻ Hᵀ / (H P⁻ Hᵀ + R).
                let pp = add(&mat_mul_t(&mat_mul(phi, &self.p[i]), phi), &self.q_noise[i]);
                let s = pp[0][0] + self.r[i];
                let k = [pp[0][0] / s, pp[1][0] / s, pp[2][0] / s];
                // P = (I − K H) P⁻, symmetrized against rounding.
                let kh = [0, 1, 2].map(|r| [0, 1, 2].map(|c| pp[r][c] - k[r] * pp[0][c]));
                self.p[i] = [0, 1, 2].map(|r| [0, 1, 2].map(|c| 0.5 * (kh[r][c] + kh[c][r])));
                let prev = self.k[i];
                self.converged[i] =
                    (0..3).all(|j| (k[j] - prev[j]).abs() <= GAIN_CONVERGED * k[j].abs());
                self.k[i] = k;
                k
            };
            let innovation = zi - xp[0];
            self.q[i] = xp[0] + k[0] * innovation;
            self.dq[i] = xp[1] + k[1] * innovation;
            self.ddq[i] = xp[2] + k[2] * innovation;
        }
        Ok(())
    }

    /// Filtered positions, rad.
    pub fn position(&self) -> &[f64] {
        &self.q
    }

    /// Estimated velocities, rad/s.
    pub fn velocity(&self) -> &[f64] {
        &self.dq
    }

    /// Estimated accelerations, rad/s².
    pub fn acceleration(&self) -> &[f64] {
        &self.ddq
    }

    /// Current Kalman gain `[k_q, k_q̇, k_q̈]` of joint `i` that the next update would use after
    /// its prediction (1, 1/s, 1/s²); after convergence this is the steady-state gain.
    pub fn gain(&self, i: usize) -> [f64; 3] {
        if self.converged[i] {
            return self.k[i];
        }
        let pp = add(
            &mat_mul_t(&mat_mul(&self.phi, &self.p[i]), &self.phi),
            &self.q_noise[i],
        );
        let s = pp[0][0] + self.r[i];
        [pp[0][0] / s, pp[1][0] / s, pp[2][0] / s]
    }

    /// Whether joint `i` runs with its converged steady-state gain.
    pub fn is_steady_state(&self, i: usize) -> bool {
        self.converged[i]
    }

    /// Forgets the state; the next sample re-initializes.
    pub fn reset(&mut self) {
        self.initialized = false;
    }
}

fn mat_vec(a: &M3, x: &[f64; 3]) -> [f64; 3] {
    [0, 1, 2].map(|r| a[r][0] * x[0] + a[r][1] * x[1] + a[r][2] * x[2])
}

fn mat_mul(a: &M3, b: &M3) -> M3 {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| a[r][0] * b[0][c] + a[r][1] * b[1][c] + a[r][2] * b[2][c]))
}

/// `a bᵀ`.
fn mat_mul_t(a: &M3, b: &M3) -> M3 {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| a[r][0] * b[c][0] + a[r][1] * b[c][1] + a[r][2] * b[c][2]))
}

fn add(a: &M3, b: &M3) -> M3 {
    [0, 1, 2].map(|r| [0, 1, 2].map(|c| a[r][c] + b[r][c]))
}
