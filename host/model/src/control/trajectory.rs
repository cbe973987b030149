//! The paper's test trajectory (§V): `q_d(t) = ρ sin(πt/10) sin(πt/5)`,
//! `ρ = (1/10)[−6π, 2π, −3π, 5π, −7π, 7π]`, zero initial position and velocity, twice
//! differentiable. For N < 6 joints the first N entries are used (as the paper does for
//! assembly III); for N > 6 the amplitudes repeat cyclically (`ρ_i = ρ_{i mod 6}`) — an extension
//! of ours, the paper has at most 6 axes.
//!
//! With `a = π/10`, `s₁ = sin at`, `c₁ = cos at`, `s₂ = sin 2at`, `c₂ = cos 2at`:
//! `q̇_d = ρ a (c₁ s₂ + 2 s₁ c₂)`, `q̈_d = ρ a² (4 c₁ c₂ − 5 s₁ s₂)`.

use core::f64::consts::PI;

/// The paper's six amplitudes ρ, rad.
pub const PAPER_RHO: [f64; 6] = [
    -0.6 * PI,
    0.2 * PI,
    -0.3 * PI,
    0.5 * PI,
    -0.7 * PI,
    0.7 * PI,
];

/// The paper's test trajectory for N joints.
#[derive(Clone, Debug, PartialEq)]
pub struct PaperTrajectory {
    rho: Vec<f64>,
}

impl PaperTrajectory {
    /// Trajectory for `dof` joints (amplitudes per module doc).
    pub fn new(dof: usize) -> Self {
        PaperTrajectory {
            rho: (0..dof).map(|i| PAPER_RHO[i % PAPER_RHO.len()]).collect(),
        }
    }

    /// Same shape with explicit amplitudes, rad.
    pub fn with_amplitudes(rho: Vec<f64>) -> Self {
        PaperTrajectory { rho }
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.rho.len()
    }

    /// Amplitudes ρ, rad.
    pub fn amplitudes(&self) -> &[f64] {
        &self.rho
    }

    /// Writes `q_d(t)`, `q̇_d(t)`, `q̈_d(t)` (rad, rad/s, rad/s²) for `t` in s. Slices shorter than
    /// [`Self::dof`] receive their first entries only.
    pub fn sample(&self, t: f64, q: &mut [f64], dq: &mut [f64], ddq: &mut [f64]) {
        let a = PI / 10.0;
        let (s1, c1) = (a * t).sin_cos();
        let (s2, c2) = (2.0 * a * t).sin_cos();
        let shape = s1 * s2;
        let dshape = a * (c1 * s2 + 2.0 * s1 * c2);
        let ddshape = a * a * (4.0 * c1 * c2 - 5.0 * s1 * s2);
        for (((rho, q), dq), ddq) in self.rho.iter().zip(q).zip(dq).zip(ddq) {
            *q = rho * shape;
            *dq = rho * dshape;
            *ddq = rho * ddshape;
        }
    }
}
