//! Simulated joint hardware: the firmware's [`Actuator`] and [`Encoder`] traits over a shared
//! [`JointIo`] cell that a physics plant reads (current, brake, enable) and writes (position,
//! velocity). The plant itself lives elsewhere; this module is only the wiring.

use std::cell::Cell;
use std::f64::consts::TAU;
use std::rc::Rc;

use firmware::hal::{Actuator, Encoder};

/// Signals between one simulated joint drive and the plant. SI units, joint side for motion.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct JointIo {
    /// Motor current reference set by the firmware, A.
    pub current: f32,
    /// Brake engaged (holds the joint).
    pub brake: bool,
    /// Power stage enabled (no torque when disabled).
    pub enabled: bool,
    /// Joint position written by the plant, rad (m for prismatic).
    pub position: f64,
    /// Joint velocity written by the plant, rad/s (m/s).
    pub velocity: f64,
}

impl JointIo {
    /// The current the motor actually carries: zero unless the stage is enabled, A.
    pub fn effective_current(&self) -> f32 {
        if self.enabled { self.current } else { 0.0 }
    }
}

/// Shared handle: the plant side keeps one clone, the actuator and encoder another.
pub type JointCell = Rc<Cell<JointIo>>;

/// A new joint signal cell: stage disabled, brake released, at rest at q = 0.
pub fn joint_cell() -> JointCell {
    Rc::new(Cell::new(JointIo::default()))
}

/// Injected actuator failure.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ActuatorFault;

/// Simulated power stage.
#[derive(Clone, Debug)]
pub struct SimActuator {
    io: JointCell,
    fault: Rc<Cell<bool>>,
}

impl SimActuator {
    /// An actuator writing into `io`.
    pub fn new(io: JointCell) -> Self {
        SimActuator {
            io,
            fault: Rc::new(Cell::new(false)),
        }
    }

    /// While `true`, every call fails with [`ActuatorFault`] (e.g. a gate-driver fault).
    pub fn fault_handle(&self) -> Rc<Cell<bool>> {
        self.fault.clone()
    }

    fn update(&mut self, f: impl FnOnce(&mut JointIo)) -> Result<(), ActuatorFault> {
        if self.fault.get() {
            return Err(ActuatorFault);
        }
        let mut v = self.io.get();
        f(&mut v);
        self.io.set(v);
        Ok(())
    }
}

impl Actuator for SimActuator {
    type Error = ActuatorFault;

    fn set_current(&mut self, amps: f32) -> Result<(), ActuatorFault> {
        self.update(|v| v.current = amps)
    }

    fn set_brake(&mut self, engaged: bool) -> Result<(), ActuatorFault> {
        self.update(|v| v.brake = engaged)
    }

    fn set_enabled(&mut self, enabled: bool) -> Result<(), ActuatorFault> {
        self.update(|v| v.enabled = enabled)
    }
}

/// Simulated joint-side encoder with `counts_per_rev` resolution (quantizes the plant position).
#[derive(Clone, Debug)]
pub struct SimEncoder {
    io: JointCell,
    counts_per_rev: u32,
    has_velocity: bool,
}

impl SimEncoder {
    /// An encoder reading `io`; `has_velocity`: whether the drive also reports velocity.
    pub fn new(io: JointCell, counts_per_rev: u32, has_velocity: bool) -> Self {
        SimEncoder {
            io,
            counts_per_rev: counts_per_rev.max(1),
            has_velocity,
        }
    }
}

impl Encoder for SimEncoder {
    type Error = core::convert::Infallible;

    fn position_counts(&mut self) -> Result<i32, Self::Error> {
        let c = (self.io.get().position / TAU * f64::from(self.counts_per_rev)).round();
        Ok(c.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32)
    }

    fn counts_per_rev(&self) -> u32 {
        self.counts_per_rev
    }

    fn velocity_counts_per_s(&mut self) -> Result<Option<f32>, Self::Error> {
        Ok(self
            .has_velocity
            .then(|| (self.io.get().velocity / TAU * f64::from(self.counts_per_rev)) as f32))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware::drive::{Drive, DriveLimits};
    use protocol::record::JointType;
    use protocol::time::{Duration, Instant};

    fn limits() -> DriveLimits {
        DriveLimits {
            joint_type: JointType::Revolute,
            torque_limit: 10.0,
            current_limit: 5.0,
            torque_per_amp: 4.0,
            lower: -10.0,
            upper: 10.0,
            velocity: 100.0,
            position_margin: 0.1,
            velocity_margin: 10.0,
        }
    }

    #[test]
    fn drive_over_sim_hardware_reaches_the_plant_signals() {
        let io = joint_cell();
        let act = SimActuator::new(io.clone());
        let enc = SimEncoder::new(io.clone(), 1 << 16, true);
        let mut d = Drive::new(act, enc, Some(limits()), Duration::from_millis(5)).unwrap();
        assert_eq!(io.get().effective_current(), 0.0);
        assert!(io.get().brake);
        d.enable(Instant::ZERO).unwrap();
        d.command_torque(6.0, Instant::from_millis(1)).unwrap();
        assert_eq!(io.get().effective_current(), 1.5);
        assert!(!io.get().brake);
        // The plant moves the joint: 1 rad, quantized to 2^16 counts per turn.
        let mut v = io.get();
        v.position = 1.0;
        v.velocity = -0.5;
        io.set(v);
        let q = d.position().unwrap();
        assert!((q - 1.0).abs() < TAU as f32 / 65536.0);
        assert!((d.velocity().unwrap().unwrap() + 0.5).abs() < 1e-5);
        // Missed deadline: the plant sees zero current and the brake.
        d.poll(Instant::from_millis(7));
        assert_eq!(io.get().effective_current(), 0.0);
        assert!(io.get().brake);
    }

    #[test]
    fn injected_actuator_fault_latches_in_the_drive() {
        let io = joint_cell();
        let act = SimActuator::new(io.clone());
        let fault = act.fault_handle();
        let enc = SimEncoder::new(io.clone(), 1000, false);
        let mut d = Drive::new(act, enc, Some(limits()), Duration::from_millis(5)).unwrap();
        d.enable(Instant::ZERO).unwrap();
        fault.set(true);
        assert!(d.command_torque(1.0, Instant::from_millis(1)).is_err());
        assert_eq!(d.fault(), Some(firmware::drive::DriveFault::Actuator));
        assert_eq!(d.velocity().unwrap(), None);
    }
}
