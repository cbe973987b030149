//! [`ControlStep`]: one control cycle as a function of (measured state, time) → torque.
//!
//! It owns everything the host side of a run needs — the synthesized model, the control law, the
//! reference (the paper's trajectory, or the spec's [`Motion`]: hold, minimum-jerk move, spline
//! table) and the velocity estimate — all sized at construction, so
//! [`ControlStep::step`] allocates nothing. The direct plant mode ([`super::run`]) calls it once
//! per control period with the plant's encoder reading; a full-stack mode (commissioning over the
//! simulated CAN bus, SYNC → TPDO positions → `step` → RPDO torques with the firmware in the
//! loop) calls the same function with the positions decoded from the PDOs: that is the
//! integration point.

use std::sync::Arc;

use super::ExperimentError;
use super::spec::{ControllerChoice, ExperimentSpec, VelocitySource};
use modrob_model::control::{
    AdaptationGains, ArmDynamics, ControlError, Controller, DecentralizedPid, FrictionConfig,
    FrictionInit, FrictionVelocity, IdGains, InverseDynamics, JointParams, KalmanTuning,
    KinematicKalmanFilter, Measured, PaperTrajectory, PassivityBased, PbGains, PidTuning,
    Reference, motion::Motion,
};
use modrob_model::{Model, ModelDynamics};

/// The host side of one control cycle.
pub struct ControlStep {
    controller: Box<dyn Controller>,
    dynamics: ModelDynamics,
    joints: Vec<JointParams>,
    motion: Motion,
    /// The start position the motion is relative to, rad (m).
    q0: Vec<f64>,
    kalman: Option<KinematicKalmanFilter>,
    dt: f64,
    q_d: Vec<f64>,
    dq_d: Vec<f64>,
    ddq_d: Vec<f64>,
    q: Vec<f64>,
    dq: Vec<f64>,
    nominal: FrictionConfig,
}

/// Builds the control law of `spec` for `joints` (gains from [`super::Gains`]).
pub fn build_controller(
    spec: &ExperimentSpec,
    joints: &[JointParams],
) -> Result<Box<dyn Controller>, ControlError> {
    let n = joints.len();
    let g = &spec.gains;
    let friction = FrictionConfig {
        velocity: spec.friction_velocity,
        sign_scale: spec.sign_scale,
        init: spec.friction_init,
    };
    Ok(match spec.controller {
        ControllerChoice::Id => Box::new(InverseDynamics::new(
            joints,
            IdGains::from_natural_frequency(n, g.omega_n, g.zeta),
            friction,
        )?),
        ControllerChoice::Pb => Box::new(PassivityBased::new(
            joints,
            PbGains::uniform(n, g.pb_kv, g.pb_k),
            friction,
        )?),
        ControllerChoice::Pbafc => Box::new(PassivityBased::adaptive(
            joints,
            PbGains::uniform(n, g.pb_kv, g.pb_k),
            AdaptationGains::uniform(n, g.k_delta_beta),
            friction,
        )?),
        ControllerChoice::Pid => Box::new(DecentralizedPid::new(
            joints,
            PidTuning {
                omega_n: g.omega_n,
                zeta: g.zeta,
                integral_pole: 1.0,
            },
            friction,
        )?),
    })
}

impl ControlStep {
    /// The control step of `spec` on the synthesized `model`, at `spec.rate_hz`.
    /// `encoder_resolution[j]` is joint j's quantization step (rad), for the Kalman filter's
    /// measurement noise (together with `noise_std`, rad).
    pub fn new(
        spec: &ExperimentSpec,
        model: Arc<Model>,
        encoder_resolution: &[f64],
        noise_std: f64,
    ) -> Result<ControlStep, ExperimentError> {
        let joints = model.joint_params();
        let n = joints.len();
        let dt = 1.0 / spec.rate_hz;
        let controller = build_controller(spec, &joints).map_err(ExperimentError::Control)?;
        let kalman = match spec.velocity {
            VelocitySource::Kalman => {
                let tuning: Vec<KalmanTuning> = encoder_resolution
                    .iter()
                    .map(|&r| KalmanTuning {
                        noise_std,
                        ..KalmanTuning::new(r, spec.kalman_jerk_psd)
                    })
                    .collect();
                Some(KinematicKalmanFilter::new(dt, &tuning).map_err(ExperimentError::Control)?)
            }
            VelocitySource::Measured => None,
        };
        Ok(ControlStep {
            controller,
            dynamics: ModelDynamics::new(model),
            motion: spec
                .motion
                .clone()
                .unwrap_or_else(|| Motion::Paper(PaperTrajectory::new(n))),
            q0: match (&spec.motion, &spec.initial_q) {
                (Some(_), Some(q0)) if q0.len() == n => q0.clone(),
                _ => vec![0.0; n],
            },
            joints,
            kalman,
            dt,
            q_d: vec![0.0; n],
            dq_d: vec![0.0; n],
            ddq_d: vec![0.0; n],
            q: vec![0.0; n],
            dq: vec![0.0; n],
            nominal: FrictionConfig {
                velocity: FrictionVelocity::Desired,
                sign_scale: spec.sign_scale,
                init: FrictionInit::Nominal,
            },
        })
    }

    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.q.len()
    }

    /// Control period, s.
    pub fn dt(&self) -> f64 {
        self.dt
    }

    /// One cycle at time `t` (s since the trajectory's start): `q_meas` are the measured joint
    /// positions (rad); `dq_meas` the measured velocities (rad/s) — used only when the velocity
    /// source is [`VelocitySource::Measured`], otherwise the Kalman filter estimates them from
    /// `q_meas`. Writes the saturated torque command (N·m) into `tau_out`. Allocates nothing.
    /// On an error `tau_out` and the law are unchanged, but a Kalman filter that accepted
    /// `q_meas` has advanced (the caller stops the run on any error).
    pub fn step(
        &mut self,
        t: f64,
        q_meas: &[f64],
        dq_meas: Option<&[f64]>,
        tau_out: &mut [f64],
    ) -> Result<(), ControlError> {
        self.motion
            .sample(t, &self.q0, &mut self.q_d, &mut self.dq_d, &mut self.ddq_d);
        let n = self.dof();
        if q_meas.len() != n {
            return Err(ControlError::Dimension {
                what: "measured q",
                expected: n,
                got: q_meas.len(),
            });
        }
        self.q.copy_from_slice(q_meas);
        match (&mut self.kalman, dq_meas) {
            (Some(k), _) => {
                k.update(q_meas)?;
                self.dq.copy_from_slice(k.velocity());
            }
            (None, Some(dq)) => {
                if dq.len() != n {
                    return Err(ControlError::Dimension {
                        what: "measured dq",
                        expected: n,
                        got: dq.len(),
                    });
                }
                self.dq.copy_from_slice(dq);
            }
            (None, None) => {
                return Err(ControlError::Dimension {
                    what: "measured dq",
                    expected: n,
                    got: 0,
                });
            }
        }
        let state = Measured {
            q: &self.q,
            dq: &self.dq,
        };
        let reference = Reference {
            q: &self.q_d,
            dq: &self.dq_d,
            ddq: &self.ddq_d,
        };
        self.controller
            .update(&mut self.dynamics, &state, &reference, self.dt, tau_out)
    }

    /// The reference at `t` (s since the start) into `q`, `dq`, `ddq` (rad, rad/s, rad/s²), as
    /// [`Self::step`] tracks it; allocates nothing.
    pub fn sample_reference(&self, t: f64, q: &mut [f64], dq: &mut [f64], ddq: &mut [f64]) {
        self.motion.sample(t, &self.q0, q, dq, ddq);
    }

    /// Fig. 6: the torque the on-the-fly model predicts along the reference of the last
    /// [`Self::step`], `M(q_d) q̈_d + C(q_d, q̇_d) q̇_d + g(q_d) + f_nominal(q̇_d)`, N·m.
    pub fn predicted_torque(&mut self, out: &mut [f64]) {
        self.dynamics
            .inverse_dynamics(&self.q_d, &self.dq_d, &self.dq_d, &self.ddq_d, out);
        for (i, o) in out.iter_mut().enumerate() {
            let j = &self.joints[i];
            *o += self.nominal.torque([j.viscous, j.coulomb], self.dq_d[i]);
        }
    }

    /// Reference of the last cycle: `(q_d, q̇_d, q̈_d)`, rad, rad/s, rad/s².
    pub fn reference(&self) -> (&[f64], &[f64], &[f64]) {
        (&self.q_d, &self.dq_d, &self.ddq_d)
    }

    /// Velocity the controller used in the last cycle (estimate or measurement), rad/s.
    pub fn velocity(&self) -> &[f64] {
        &self.dq
    }

    /// The control law.
    pub fn controller(&self) -> &dyn Controller {
        self.controller.as_ref()
    }

    /// The per-joint parameters from the records (nominal friction, limits).
    pub fn joints(&self) -> &[JointParams] {
        &self.joints
    }

    /// The records' nominal `[β_v, β_c]` per joint.
    pub fn nominal_friction(&self) -> Vec<[f64; 2]> {
        self.joints.iter().map(|j| [j.viscous, j.coulomb]).collect()
    }
}
