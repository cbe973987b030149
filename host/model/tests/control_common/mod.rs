//! Hand-written models with known closed forms for the controller tests and benches, and a small
//! RK4 plant. Shared by `host/tests/control_*.rs` and `host/benches/control.rs`.
#![allow(dead_code)]

use modrob_model::control::{ArmDynamics, JointParams};
use nalgebra::{DMatrix, DVector};

/// Standard gravity, m/s².
pub const G: f64 = 9.81;

/// A model whose M, C (Christoffel), g are known in closed form.
pub trait ClosedForm: ArmDynamics {
    /// Inertia matrix M(q) including reflected rotor inertia on the diagonal, kg·m².
    fn mass(&self, q: &[f64]) -> DMatrix<f64>;
    /// Christoffel-symbol Coriolis matrix C(q, q̇) (Ṁ − 2C skew-symmetric).
    fn coriolis(&self, q: &[f64], dq: &[f64]) -> DMatrix<f64>;
    /// Gravity torques g(q), N·m.
    fn grav(&self, q: &[f64]) -> DVector<f64>;
}

/// Planar two-link arm in a vertical plane (Spong, Hutchinson & Vidyasagar §7.3 / Siciliano
/// §7.3.2): q measured from the horizontal, gravity along −y.
#[derive(Clone, Debug)]
pub struct TwoLink {
    pub m: [f64; 2],
    pub l1: f64,
    pub lc: [f64; 2],
    pub inertia: [f64; 2],
    pub rotor: [f64; 2],
}

impl Default for TwoLink {
    fn default() -> Self {
        TwoLink {
            m: [2.0, 1.5],
            l1: 0.5,
            lc: [0.25, 0.2],
            inertia: [0.05, 0.03],
            rotor: [0.4, 0.2],
        }
    }
}

impl TwoLink {
    pub fn m_arr(&self, q: &[f64]) -> [[f64; 2]; 2] {
        let c2 = q[1].cos();
        let [m1, m2] = self.m;
        let [lc1, lc2] = self.lc;
        let [i1, i2] = self.inertia;
        let m11 = m1 * lc1 * lc1
            + m2 * (self.l1 * self.l1 + lc2 * lc2 + 2.0 * self.l1 * lc2 * c2)
            + i1
            + i2
            + self.rotor[0];
        let m12 = m2 * (lc2 * lc2 + self.l1 * lc2 * c2) + i2;
        let m22 = m2 * lc2 * lc2 + i2 + self.rotor[1];
        [[m11, m12], [m12, m22]]
    }

    pub fn c_arr(&self, q: &[f64], dq: &[f64]) -> [[f64; 2]; 2] {
        let h = -self.m[1] * self.l1 * self.lc[1] * q[1].sin();
        [[h * dq[1], h * (dq[0] + dq[1])], [-h * dq[0], 0.0]]
    }

    pub fn g_arr(&self, q: &[f64]) -> [f64; 2] {
        let [m1, m2] = self.m;
        let [lc1, lc2] = self.lc;
        let c1 = q[0].cos();
        let c12 = (q[0] + q[1]).cos();
        [
            (m1 * lc1 + m2 * self.l1) * G * c1 + m2 * lc2 * G * c12,
            m2 * lc2 * G * c12,
        ]
    }
}

impl ArmDynamics for TwoLink {
    fn dof(&self) -> usize {
        2
    }

    fn inverse_dynamics(
        &mut self,
        q: &[f64],
        dq: &[f64],
        dq_ref: &[f64],
        ddq: &[f64],
        tau: &mut [f64],
    ) {
        let m = self.m_arr(q);
        let c = self.c_arr(q, dq);
        let g = self.g_arr(q);
        for i in 0..2 {
            tau[i] = m[i][0] * ddq[0]
                + m[i][1] * ddq[1]
                + c[i][0] * dq_ref[0]
                + c[i][1] * dq_ref[1]
                + g[i];
        }
    }

    fn gravity(&mut self, q: &[f64], tau: &mut [f64]) {
        tau.copy_from_slice(&self.g_arr(q));
    }
}

impl ClosedForm for TwoLink {
    fn mass(&self, q: &[f64]) -> DMatrix<f64> {
        let m = self.m_arr(q);
        DMatrix::from_fn(2, 2, |r, c| m[r][c])
    }
    fn coriolis(&self, q: &[f64], dq: &[f64]) -> DMatrix<f64> {
        let c = self.c_arr(q, dq);
        DMatrix::from_fn(2, 2, |r, k| c[r][k])
    }
    fn grav(&self, q: &[f64]) -> DVector<f64> {
        DVector::from_row_slice(&self.g_arr(q))
    }
}

/// Single rigid pendulum on a geared motor: `(I + m l² + J_r) q̈ + m g l cos q = τ`.
#[derive(Clone, Debug)]
pub struct Pendulum {
    pub m: f64,
    pub l: f64,
    pub inertia: f64,
    pub rotor: f64,
}

impl Default for Pendulum {
    fn default() -> Self {
        Pendulum {
            m: 1.0,
            l: 0.3,
            inertia: 0.01,
            rotor: 0.2,
        }
    }
}

impl Pendulum {
    pub fn total_inertia(&self) -> f64 {
        self.inertia + self.m * self.l * self.l + self.rotor
    }
}

impl ArmDynamics for Pendulum {
    fn dof(&self) -> usize {
        1
    }
    fn inverse_dynamics(&mut self, q: &[f64], _: &[f64], _: &[f64], ddq: &[f64], tau: &mut [f64]) {
        tau[0] = self.total_inertia() * ddq[0] + self.m * G * self.l * q[0].cos();
    }
    fn gravity(&mut self, q: &[f64], tau: &mut [f64]) {
        tau[0] = self.m * G * self.l * q[0].cos();
    }
}

impl ClosedForm for Pendulum {
    fn mass(&self, _: &[f64]) -> DMatrix<f64> {
        DMatrix::from_element(1, 1, self.total_inertia())
    }
    fn coriolis(&self, _: &[f64], _: &[f64]) -> DMatrix<f64> {
        DMatrix::zeros(1, 1)
    }
    fn grav(&self, q: &[f64]) -> DVector<f64> {
        DVector::from_element(1, self.m * G * self.l * q[0].cos())
    }
}

/// Joint parameters matching a model's rotor inertias, with given friction and a torque limit.
pub fn joints(rotor: &[f64], friction: &[[f64; 2]], torque_limit: f64) -> Vec<JointParams> {
    rotor
        .iter()
        .zip(friction)
        .map(|(&r, f)| JointParams {
            viscous: f[0],
            coulomb: f[1],
            torque_limit,
            reflected_inertia: r,
        })
        .collect()
}

/// The plant: a closed-form model with true friction `β_v q̇ + β_c tanh(q̇/ε)` (`ε = 0` → sign),
/// integrated by classical RK4 with the torque held over each step.
pub struct Plant<M: ClosedForm> {
    pub model: M,
    pub friction: Vec<[f64; 2]>,
    pub sign_scale: f64,
    pub q: Vec<f64>,
    pub dq: Vec<f64>,
}

impl<M: ClosedForm> Plant<M> {
    pub fn new(model: M, friction: Vec<[f64; 2]>, sign_scale: f64, q0: Vec<f64>) -> Self {
        let n = q0.len();
        Plant {
            model,
            friction,
            sign_scale,
            q: q0,
            dq: vec![0.0; n],
        }
    }

    pub fn sign(&self, v: f64) -> f64 {
        if self.sign_scale > 0.0 {
            (v / self.sign_scale).tanh()
        } else {
            v.signum() * (v != 0.0) as u8 as f64
        }
    }

    /// Joint accelerations `M⁻¹ (u − C q̇ − g − f)`.
    pub fn accel(&self, q: &[f64], dq: &[f64], u: &[f64]) -> Vec<f64> {
        let n = q.len();
        let m = self.model.mass(q);
        let c = self.model.coriolis(q, dq);
        let g = self.model.grav(q);
        let dqv = DVector::from_row_slice(dq);
        let f = DVector::from_fn(n, |i, _| {
            self.friction[i][0] * dq[i] + self.friction[i][1] * self.sign(dq[i])
        });
        let rhs = DVector::from_row_slice(u) - c * dqv - g - f;
        let a = m.cholesky().expect("M positive definite").solve(&rhs);
        a.iter().copied().collect()
    }

    /// One RK4 step of `h` seconds with torque `u` held constant.
    pub fn step(&mut self, u: &[f64], h: f64) {
        let n = self.q.len();
        let add = |x: &[f64], k: &[f64], s: f64| -> Vec<f64> {
            x.iter().zip(k).map(|(a, b)| a + s * b).collect()
        };
        let (q0, v0) = (self.q.clone(), self.dq.clone());
        let k1q = v0.clone();
        let k1v = self.accel(&q0, &v0, u);
        let (q1, v1) = (add(&q0, &k1q, h / 2.0), add(&v0, &k1v, h / 2.0));
        let k2q = v1.clone();
        let k2v = self.accel(&q1, &v1, u);
        let (q2, v2) = (add(&q0, &k2q, h / 2.0), add(&v0, &k2v, h / 2.0));
        let k3q = v2.clone();
        let k3v = self.accel(&q2, &v2, u);
        let (q3, v3) = (add(&q0, &k3q, h), add(&v0, &k3v, h));
        let k4q = v3.clone();
        let k4v = self.accel(&q3, &v3, u);
        for i in 0..n {
            self.q[i] = q0[i] + h / 6.0 * (k1q[i] + 2.0 * k2q[i] + 2.0 * k3q[i] + k4q[i]);
            self.dq[i] = v0[i] + h / 6.0 * (k1v[i] + 2.0 * k2v[i] + 2.0 * k3v[i] + k4v[i]);
        }
    }
}

/// Called once per control cycle with `(t, plant, controller, tau)`.
pub type Observer<'a, M> =
    dyn FnMut(f64, &Plant<M>, &dyn modrob_model::control::Controller, &[f64]) + 'a;

/// A reference sample `(q_d, q̇_d, q̈_d)`.
pub type Sample = (Vec<f64>, Vec<f64>, Vec<f64>);

/// Runs `controller` against `plant` for `duration` s: every `dt` the controller sees the
/// plant's exact state and the reference at time t, its torque is held for `substeps` RK4 steps.
/// `observe(t, plant, controller, tau)` is called before each control cycle's torque is applied.
#[allow(clippy::too_many_arguments)]
pub fn run<M: ClosedForm>(
    plant: &mut Plant<M>,
    controller: &mut dyn modrob_model::control::Controller,
    dynamics: &mut dyn ArmDynamics,
    reference: &dyn Fn(f64) -> Sample,
    dt: f64,
    substeps: usize,
    duration: f64,
    observe: &mut Observer<'_, M>,
) {
    let n = plant.q.len();
    let mut tau = vec![0.0; n];
    let steps = (duration / dt).round() as usize;
    for k in 0..steps {
        let t = k as f64 * dt;
        let (q, dq, ddq) = reference(t);
        let state = modrob_model::control::Measured {
            q: &plant.q.clone(),
            dq: &plant.dq.clone(),
        };
        let r = modrob_model::control::Reference {
            q: &q,
            dq: &dq,
            ddq: &ddq,
        };
        controller
            .update(dynamics, &state, &r, dt, &mut tau)
            .unwrap();
        observe(t, plant, &*controller, &tau);
        for _ in 0..substeps {
            plant.step(&tau, dt / substeps as f64);
        }
    }
}

/// The paper trajectory as a reference closure.
pub fn paper(dof: usize) -> impl Fn(f64) -> Sample {
    let traj = modrob_model::control::PaperTrajectory::new(dof);
    move |t| {
        let (mut q, mut dq, mut ddq) = (vec![0.0; dof], vec![0.0; dof], vec![0.0; dof]);
        traj.sample(t, &mut q, &mut dq, &mut ddq);
        (q, dq, ddq)
    }
}
