//! The simulated arm: state, torque input with saturation, fixed-step RK4, encoder readings.
//!
//! Integrator: classical 4th-order Runge-Kutta with the torque held constant over a step
//! (zero-order hold, as a drive applies a setpoint). Why not a semi-implicit (symplectic) Euler:
//! with a configuration-dependent `M(q)` the Hamiltonian is not separable, so the simple
//! explicit-symplectic schemes lose their structure (and their order is 1–2), while RK4's energy
//! error is O(h⁴) — at 0.2 ms it is orders of magnitude below anything a controller sees
//! (`tests/plant_energy.rs` bounds it) — and it handles velocity-dependent friction without
//! special cases.

use core::time::Duration;

use protocol::record::{JointType, ModuleRecord};

use super::chain::Chain;
use super::config::PlantConfig;
use super::dynamics::{Energy, Workspace};
use super::{JointSet, PlantError};
use crate::rng::SimRng;

/// RK4 is stable on the negative real axis up to |λ h| ≈ 2.785; we refuse above this margin.
const RK4_STABILITY_MARGIN: f64 = 2.0;

/// The simulated arm.
#[derive(Clone, Debug)]
pub struct Plant {
    chain: Chain,
    config: PlantConfig,
    noise: SimRng,
    step_s: f64,
    step_ns: u128,
    steps: u64,
    target_ns: u128,
    q: Vec<f64>,
    dq: Vec<f64>,
    commanded: Vec<f64>,
    applied: Vec<f64>,
    saturated: JointSet,
    saturation_s: Vec<f64>,
    ever_beyond_limits: JointSet,
    resolution: Vec<f64>,
    ws: Workspace,
    // RK4 stage buffers: accelerations k1..k4, stage state, net torque.
    k: [Vec<f64>; 4],
    vel: [Vec<f64>; 4],
    q_stage: Vec<f64>,
    dq_stage: Vec<f64>,
    tau_net: Vec<f64>,
}

impl Plant {
    /// A plant of the arm assembled from `records` (chain order), at rest at q = 0 with zero
    /// torque. `seed` drives the encoder noise. The payload of `config`, if any, is added to
    /// the last body.
    pub fn new(
        records: &[ModuleRecord],
        config: PlantConfig,
        seed: u64,
    ) -> Result<Plant, PlantError> {
        let mut chain = Chain::from_records(records)?;
        let n = chain.dof();
        if n > JointSet::CAPACITY {
            return Err(PlantError::InvalidConfig {
                field: "joints".into(),
                value: n as f64,
                reason: "more joints than the plant supports (64)",
            });
        }
        if config.friction.len() != n {
            return Err(PlantError::ConfigLength {
                field: "friction",
                expected: n,
                got: config.friction.len(),
            });
        }
        let step_s = config.step.as_secs_f64();
        if config.step.is_zero() {
            return Err(PlantError::InvalidConfig {
                field: "step".into(),
                value: step_s,
                reason: "must be > 0",
            });
        }
        let positive = |field: &str, v: f64| {
            if v.is_finite() && v > 0.0 {
                Ok(())
            } else {
                Err(PlantError::InvalidConfig {
                    field: field.into(),
                    value: v,
                    reason: "must be finite and > 0",
                })
            }
        };
        positive("coulomb_velocity_scale", config.coulomb_velocity_scale)?;
        positive(
            "encoder_counts_per_rev",
            f64::from(config.encoder_counts_per_rev),
        )?;
        positive(
            "encoder_resolution_prismatic",
            config.encoder_resolution_prismatic,
        )?;
        if !(config.encoder_noise.is_finite() && config.encoder_noise >= 0.0) {
            return Err(PlantError::InvalidConfig {
                field: "encoder_noise".into(),
                value: config.encoder_noise,
                reason: "must be finite and >= 0",
            });
        }
        for (j, f) in config.friction.iter().enumerate() {
            for (name, v) in [("viscous", f.viscous), ("coulomb", f.coulomb)] {
                if !(v.is_finite() && v >= 0.0) {
                    return Err(PlantError::InvalidConfig {
                        field: format!("friction[{j}].{name}"),
                        value: v,
                        reason: "must be finite and >= 0",
                    });
                }
            }
        }
        if let Some(p) = &config.payload {
            let finite =
                p.com.iter().all(|c| c.is_finite()) && p.inertia_com.iter().all(|c| c.is_finite());
            if !(p.mass.is_finite() && p.mass >= 0.0 && finite) {
                return Err(PlantError::InvalidConfig {
                    field: "payload".into(),
                    value: p.mass,
                    reason: "mass must be >= 0 and every value finite",
                });
            }
            chain.add_payload(&p.inertial());
        }
        // Stiffness of the friction term against the inertia at q = 0.
        let m0 = chain.mass_matrix(&vec![0.0; n]);
        for (j, f) in config.friction.iter().enumerate() {
            let rate = (f.viscous + f.coulomb / config.coulomb_velocity_scale) / m0[(j, j)];
            let product = rate * step_s;
            if !product.is_finite() || product > RK4_STABILITY_MARGIN {
                return Err(PlantError::StiffFriction {
                    joint: j,
                    serial: chain.joints[j].serial,
                    rate,
                    step_s,
                    product,
                });
            }
        }
        let resolution = chain
            .joints
            .iter()
            .map(|j| match j.joint_type {
                JointType::Revolute => {
                    core::f64::consts::TAU / f64::from(config.encoder_counts_per_rev)
                }
                JointType::Prismatic => config.encoder_resolution_prismatic,
            })
            .collect();
        let z = vec![0.0; n];
        let plant = Plant {
            ws: chain.workspace(),
            chain,
            noise: SimRng::new(seed),
            step_s,
            step_ns: config.step.as_nanos(),
            config,
            steps: 0,
            target_ns: 0,
            q: z.clone(),
            dq: z.clone(),
            commanded: z.clone(),
            applied: z.clone(),
            saturated: JointSet::EMPTY,
            saturation_s: z.clone(),
            ever_beyond_limits: JointSet::EMPTY,
            resolution,
            k: [z.clone(), z.clone(), z.clone(), z.clone()],
            vel: [z.clone(), z.clone(), z.clone(), z.clone()],
            q_stage: z.clone(),
            dq_stage: z.clone(),
            tau_net: z,
        };
        // Refuse a chain whose inertia matrix is singular already at rest.
        plant
            .chain
            .forward_dynamics(&plant.q, &plant.dq, &plant.applied)?;
        Ok(plant)
    }

    /// The composed chain (the independent dynamics oracle), payload included.
    pub fn chain(&self) -> &Chain {
        &self.chain
    }

    /// The configuration the plant runs with.
    pub fn config(&self) -> &PlantConfig {
        &self.config
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.chain.dof()
    }

    fn check(&self, what: &'static str, x: &[f64]) -> Result<(), PlantError> {
        if x.len() != self.dof() {
            return Err(PlantError::InputLength {
                what,
                expected: self.dof(),
                got: x.len(),
            });
        }
        if let Some((index, &value)) = x.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(PlantError::NonFiniteInput { what, index, value });
        }
        Ok(())
    }

    /// Puts the arm at q (rad, m) with velocity dq; time and torque are kept.
    pub fn set_state(&mut self, q: &[f64], dq: &[f64]) -> Result<(), PlantError> {
        self.check("q", q)?;
        self.check("dq", dq)?;
        self.q.copy_from_slice(q);
        self.dq.copy_from_slice(dq);
        self.ever_beyond_limits = self.ever_beyond_limits.union(self.beyond_limits());
        Ok(())
    }

    /// Commands joint torques (N·m, N), held until the next call. Each is clamped to ±the
    /// joint's torque limit; the returned set names the joints that were clamped.
    /// A wrong length or a non-finite entry is refused and nothing changes.
    pub fn set_torque(&mut self, tau: &[f64]) -> Result<JointSet, PlantError> {
        self.check("tau", tau)?;
        let mut sat = JointSet::EMPTY;
        for (j, (&t, joint)) in tau.iter().zip(&self.chain.joints).enumerate() {
            let lim = joint.torque_limit;
            self.commanded[j] = t;
            self.applied[j] = t.clamp(-lim, lim);
            if t.abs() > lim {
                sat.insert(j);
            }
        }
        self.saturated = sat;
        Ok(sat)
    }

    /// The true friction torque at velocity `dq`, N·m: `β_v q̇ + β_c tanh(q̇ / v_s)`.
    pub fn friction_torque(&self, joint: usize, dq: f64) -> f64 {
        let f = self.config.friction[joint];
        f.viscous * dq + f.coulomb * (dq / self.config.coulomb_velocity_scale).tanh()
    }

    /// q̈ for a stage state into `self.k[stage]`.
    fn stage(&mut self, stage: usize, use_stage_state: bool) -> Result<(), PlantError> {
        let (q, dq) = if use_stage_state {
            (&self.q_stage, &self.dq_stage)
        } else {
            (&self.q, &self.dq)
        };
        let vs = self.config.coulomb_velocity_scale;
        for (j, t) in self.tau_net.iter_mut().enumerate() {
            let f = self.config.friction[j];
            *t = self.applied[j] - (f.viscous * dq[j] + f.coulomb * (dq[j] / vs).tanh());
        }
        self.vel[stage].copy_from_slice(dq);
        self.chain
            .forward_dynamics_into(&mut self.ws, q, dq, &self.tau_net, &mut self.k[stage])
    }

    fn set_stage(&mut self, from: usize, h: f64) {
        for j in 0..self.q.len() {
            self.q_stage[j] = self.q[j] + h * self.vel[from][j];
            self.dq_stage[j] = self.dq[j] + h * self.k[from][j];
        }
    }

    /// One fixed RK4 step of [`PlantConfig::step`].
    pub fn step(&mut self) -> Result<(), PlantError> {
        let h = self.step_s;
        self.stage(0, false)?;
        self.set_stage(0, 0.5 * h);
        self.stage(1, true)?;
        self.set_stage(1, 0.5 * h);
        self.stage(2, true)?;
        self.set_stage(2, h);
        self.stage(3, true)?;
        for j in 0..self.q.len() {
            let (v, a) = (&self.vel, &self.k);
            self.q[j] += h / 6.0 * (v[0][j] + 2.0 * v[1][j] + 2.0 * v[2][j] + v[3][j]);
            self.dq[j] += h / 6.0 * (a[0][j] + 2.0 * a[1][j] + 2.0 * a[2][j] + a[3][j]);
        }
        if let Some(joint) =
            (0..self.q.len()).find(|&j| !(self.q[j].is_finite() && self.dq[j].is_finite()))
        {
            return Err(PlantError::Diverged {
                time_s: self.time().as_secs_f64(),
                joint,
            });
        }
        for j in self.saturated.iter() {
            self.saturation_s[j] += h;
        }
        self.steps += 1;
        self.target_ns = self.target_ns.max(u128::from(self.steps) * self.step_ns);
        self.ever_beyond_limits = self.ever_beyond_limits.union(self.beyond_limits());
        Ok(())
    }

    /// Advances simulated time by `dt` in whole steps; a remainder shorter than a step is kept
    /// and taken by a later call (so `advance(1 ms)` with a 0.3 ms step does not drift).
    /// Returns the number of steps taken.
    pub fn advance(&mut self, dt: Duration) -> Result<u64, PlantError> {
        self.target_ns += dt.as_nanos();
        let mut n = 0;
        while (u128::from(self.steps) + 1) * self.step_ns <= self.target_ns {
            self.step()?;
            n += 1;
        }
        Ok(n)
    }

    /// Joint positions, rad (m).
    pub fn q(&self) -> &[f64] {
        &self.q
    }

    /// Joint velocities, rad/s (m/s).
    pub fn dq(&self) -> &[f64] {
        &self.dq
    }

    /// Simulated time since the plant started: whole steps taken × step.
    pub fn time(&self) -> Duration {
        let ns = u128::from(self.steps) * self.step_ns;
        Duration::new((ns / 1_000_000_000) as u64, (ns % 1_000_000_000) as u32)
    }

    /// Torque the actuators apply (the last command after saturation), N·m (N).
    pub fn applied_torque(&self) -> &[f64] {
        &self.applied
    }

    /// The last commanded torque before saturation, N·m (N).
    pub fn commanded_torque(&self) -> &[f64] {
        &self.commanded
    }

    /// Joints whose last command was clamped.
    pub fn saturated(&self) -> JointSet {
        self.saturated
    }

    /// Simulated time each joint has spent saturated, s.
    pub fn saturation_time(&self) -> &[f64] {
        &self.saturation_s
    }

    /// Encoder resolution of joint j, rad (m) per count.
    pub fn encoder_resolution(&self, joint: usize) -> f64 {
        self.resolution[joint]
    }

    /// Encoder reading into `counts`: `round((q + σ n) / resolution)` with n ~ N(0, 1) drawn
    /// fresh from the plant's noise stream for each joint and call. Fills the first
    /// min(`counts.len()`, dof) entries.
    pub fn measure_counts(&mut self, counts: &mut [i64]) {
        let sigma = self.config.encoder_noise;
        for (j, c) in counts.iter_mut().enumerate().take(self.q.len()) {
            let noise = if sigma > 0.0 {
                sigma * self.noise.normal()
            } else {
                0.0
            };
            *c = ((self.q[j] + noise) / self.resolution[j]).round() as i64;
        }
    }

    /// Measured positions (quantized, noisy), rad (m), into the first min(`out.len()`, dof)
    /// entries of `out`; allocates nothing.
    pub fn measure_q_into(&mut self, out: &mut [f64]) {
        let sigma = self.config.encoder_noise;
        for (j, o) in out.iter_mut().enumerate().take(self.q.len()) {
            let noise = if sigma > 0.0 {
                sigma * self.noise.normal()
            } else {
                0.0
            };
            let r = self.resolution[j];
            *o = ((self.q[j] + noise) / r).round() * r;
        }
    }

    /// Measured positions (quantized, noisy), rad (m).
    pub fn measured_q(&mut self) -> Vec<f64> {
        let mut out = vec![0.0; self.dof()];
        self.measure_q_into(&mut out);
        out
    }

    /// Mechanical energy (rigid bodies + rotors + gravity), J. Friction and torque change it;
    /// without either it is conserved up to the integration error.
    pub fn energy(&mut self) -> Energy {
        self.chain.energy_ws(&mut self.ws, &self.q, &self.dq)
    }

    /// Joints now beyond their record's position limits (the plant does not stop them).
    pub fn beyond_limits(&self) -> JointSet {
        let mut s = JointSet::EMPTY;
        for (j, joint) in self.chain.joints.iter().enumerate() {
            if self.q[j] < joint.lower_limit || self.q[j] > joint.upper_limit {
                s.insert(j);
            }
        }
        s
    }

    /// Joints that have been beyond their limits at any step so far.
    pub fn ever_beyond_limits(&self) -> JointSet {
        self.ever_beyond_limits
    }
}
