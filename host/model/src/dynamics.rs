//! [`ModelDynamics`]: the synthesized model behind the controllers' [`ArmDynamics`] trait.

use std::sync::Arc;

use super::arm::{Model, Workspace};
use super::rnea::{gravity, rnea_modified};
use crate::control::ArmDynamics;

/// A model and its own workspace; evaluating it never allocates.
#[derive(Clone, Debug)]
pub struct ModelDynamics {
    model: Arc<Model>,
    ws: Workspace,
}

impl ModelDynamics {
    /// Preallocate a workspace for `model`.
    pub fn new(model: Arc<Model>) -> Self {
        let ws = Workspace::new(&model);
        ModelDynamics { model, ws }
    }

    /// The model.
    pub fn model(&self) -> &Model {
        &self.model
    }
}

impl ArmDynamics for ModelDynamics {
    fn dof(&self) -> usize {
        self.model.dof()
    }

    /// Modified RNEA (rigid body) plus the reflected rotor inertia `k_r² I_m q̈_i`; no friction.
    fn inverse_dynamics(
        &mut self,
        q: &[f64],
        dq: &[f64],
        dq_ref: &[f64],
        ddq: &[f64],
        tau: &mut [f64],
    ) {
        rnea_modified(&self.model, &mut self.ws, q, dq, dq_ref, ddq, tau);
        for ((t, j), a) in tau.iter_mut().zip(&self.model.joints).zip(ddq) {
            *t += j.rotor * a;
        }
    }

    fn gravity(&mut self, q: &[f64], tau: &mut [f64]) {
        gravity(&self.model, &mut self.ws, q, tau);
    }
}
