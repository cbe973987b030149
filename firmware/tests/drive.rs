//! Joint drive logic against hand-written actuator/encoder fakes.

use std::cell::RefCell;
use std::rc::Rc;

use firmware::drive::{
    Applied, Drive, DriveError, DriveFault, DriveLimits, DriveState, LimitError, Limited,
    counts_to_position,
};
use firmware::hal::{Actuator, Encoder};
use protocol::record::{JointData, JointType};
use protocol::time::{Duration, Instant};

#[derive(Debug, Default, Clone, PartialEq)]
struct Hw {
    current: f32,
    brake: bool,
    enabled: bool,
    /// Every call, in order.
    log: Vec<&'static str>,
    fail: bool,
}

#[derive(Clone, Default)]
struct FakeActuator(Rc<RefCell<Hw>>);

impl Actuator for FakeActuator {
    type Error = &'static str;
    fn set_current(&mut self, amps: f32) -> Result<(), &'static str> {
        let mut h = self.0.borrow_mut();
        h.log.push("current");
        if h.fail {
            return Err("gate driver");
        }
        h.current = amps;
        Ok(())
    }
    fn set_brake(&mut self, engaged: bool) -> Result<(), &'static str> {
        let mut h = self.0.borrow_mut();
        h.log.push(if engaged { "brake" } else { "release" });
        if h.fail {
            return Err("gate driver");
        }
        h.brake = engaged;
        Ok(())
    }
    fn set_enabled(&mut self, enabled: bool) -> Result<(), &'static str> {
        let mut h = self.0.borrow_mut();
        h.log.push(if enabled { "enable" } else { "disable" });
        if h.fail {
            return Err("gate driver");
        }
        h.enabled = enabled;
        Ok(())
    }
}

struct FakeEncoder {
    counts: i32,
    cpr: u32,
    vel: Option<f32>,
}

impl Encoder for FakeEncoder {
    type Error = ();
    fn position_counts(&mut self) -> Result<i32, ()> {
        Ok(self.counts)
    }
    fn counts_per_rev(&self) -> u32 {
        self.cpr
    }
    fn velocity_counts_per_s(&mut self) -> Result<Option<f32>, ()> {
        Ok(self.vel)
    }
}

/// LWA-4P-like joint: torque limit 20 N·m, current limit 10 A, k_τ = 0.02 N·m/A, k_r = 100
/// → 2 N·m per A, so the current limit binds at 20 N·m too; tests vary the limits.
fn joint(torque_limit: f32, current_limit: f32) -> JointData {
    JointData {
        joint_type: JointType::Revolute,
        delta: 0.3,
        lower_limit: -3.0,
        upper_limit: 3.0,
        velocity_limit: 1.0,
        torque_limit,
        current_limit,
        rotor_inertia: 1e-5,
        gear_ratio: 100.0,
        viscous_friction: 0.1,
        coulomb_friction: 0.2,
        torque_constant: 0.02,
        rated_torque: 10.0,
    }
}

const DEADLINE: Duration = Duration::from_millis(10);

fn drive(j: &JointData) -> (Drive<FakeActuator, FakeEncoder>, Rc<RefCell<Hw>>) {
    let hw = Rc::new(RefCell::new(Hw::default()));
    let enc = FakeEncoder {
        counts: 0,
        cpr: 4096,
        vel: None,
    };
    let lim = DriveLimits::from_joint(j).unwrap();
    let d = Drive::new(FakeActuator(hw.clone()), enc, Some(lim), DEADLINE).unwrap();
    (d, hw)
}

fn t(ms: u64) -> Instant {
    Instant::from_millis(ms)
}

#[test]
fn construction_puts_the_hardware_in_the_safe_state() {
    let (d, hw) = drive(&joint(20.0, 10.0));
    let h = hw.borrow();
    assert_eq!(d.state(), DriveState::Stopped);
    assert_eq!((h.current, h.brake, h.enabled), (0.0, true, false));
    // Current to zero before the brake closes and the stage switches off.
    assert_eq!(h.log, ["current", "brake", "disable"]);
}

#[test]
fn torque_maps_to_current_through_kt_kr() {
    let (mut d, hw) = drive(&joint(20.0, 10.0));
    d.enable(t(0)).unwrap();
    {
        let h = hw.borrow();
        assert_eq!((h.brake, h.enabled), (false, true));
    }
    // 3 N·m / (0.02 N·m/A · 100) = 1.5 A.
    let a = d.command_torque(3.0, t(1)).unwrap();
    assert_eq!(
        a,
        Applied {
            current: 1.5,
            torque: 3.0,
            limited: Limited::No
        }
    );
    assert_eq!(hw.borrow().current, 1.5);
    let a = d.command_torque(-7.0, t(2)).unwrap();
    assert_eq!(a.current, -3.5);
}

#[test]
fn torque_limit_clamps_both_signs() {
    let (mut d, hw) = drive(&joint(5.0, 10.0));
    d.enable(t(0)).unwrap();
    let a = d.command_torque(12.0, t(1)).unwrap();
    assert_eq!(
        (a.current, a.torque, a.limited),
        (2.5, 5.0, Limited::Torque)
    );
    let a = d.command_torque(-12.0, t(2)).unwrap();
    assert_eq!((a.current, a.limited), (-2.5, Limited::Torque));
    assert_eq!(hw.borrow().current, -2.5);
}

#[test]
fn current_limit_clamps_after_the_torque_limit() {
    // 20 N·m allowed, but 4 A · 2 N·m/A = 8 N·m is all the current allows.
    let (mut d, hw) = drive(&joint(20.0, 4.0));
    d.enable(t(0)).unwrap();
    let a = d.command_torque(15.0, t(1)).unwrap();
    assert_eq!(
        (a.current, a.torque, a.limited),
        (4.0, 8.0, Limited::Current)
    );
    let a = d.command_torque(-30.0, t(2)).unwrap();
    assert_eq!((a.current, a.limited), (-4.0, Limited::Current));
    assert_eq!(hw.borrow().current, -4.0);
}

#[test]
fn non_finite_command_is_rejected_and_nothing_changes() {
    let (mut d, hw) = drive(&joint(20.0, 10.0));
    d.enable(t(0)).unwrap();
    d.command_torque(2.0, t(1)).unwrap();
    assert_eq!(d.command_torque(f32::NAN, t(2)), Err(DriveError::NonFinite));
    assert_eq!(
        d.command_torque(f32::INFINITY, t(2)),
        Err(DriveError::NonFinite)
    );
    assert_eq!(hw.borrow().current, 1.0);
}

#[test]
fn commands_are_refused_unless_enabled() {
    let (mut d, hw) = drive(&joint(20.0, 10.0));
    assert_eq!(d.command_torque(1.0, t(0)), Err(DriveError::NotEnabled));
    assert_eq!(hw.borrow().current, 0.0);
}

#[test]
fn a_module_without_limits_never_enables() {
    let hw = Rc::new(RefCell::new(Hw::default()));
    let enc = FakeEncoder {
        counts: 0,
        cpr: 1,
        vel: None,
    };
    let mut d = Drive::new(FakeActuator(hw.clone()), enc, None, DEADLINE).unwrap();
    assert_eq!(d.enable(t(0)), Err(DriveError::NoLimits));
    assert_eq!(d.command_torque(1.0, t(0)), Err(DriveError::NoLimits));
    let h = hw.borrow();
    assert_eq!((h.brake, h.enabled), (true, false));
}

#[test]
fn stop_on_command_zeroes_current_and_brakes() {
    let (mut d, hw) = drive(&joint(20.0, 10.0));
    d.enable(t(0)).unwrap();
    d.command_torque(4.0, t(1)).unwrap();
    hw.borrow_mut().log.clear();
    d.stop().unwrap();
    let h = hw.borrow();
    assert_eq!((h.current, h.brake, h.enabled), (0.0, true, false));
    assert_eq!(h.log, ["current", "brake", "disable"]);
    assert_eq!(d.state(), DriveState::Stopped);
    assert_eq!(d.fault(), None);
}

#[test]
fn watchdog_trips_only_after_the_deadline() {
    let (mut d, hw) = drive(&joint(20.0, 10.0));
    d.enable(t(0)).unwrap();
    d.command_torque(4.0, t(5)).unwrap();
    // Exactly the deadline old: still fine.
    assert_eq!(d.poll(t(15)), None);
    assert_eq!(d.state(), DriveState::Enabled);
    assert_eq!(
        d.poll(Instant::from_micros(15_001)),
        Some(DriveFault::CommandTimeout)
    );
    assert_eq!(d.state(), DriveState::Fault);
    assert_eq!(d.fault(), Some(DriveFault::CommandTimeout));
    {
        let h = hw.borrow();
        assert_eq!((h.current, h.brake, h.enabled), (0.0, true, false));
    }
    // Latched: commands and enable refused until a fault reset.
    assert_eq!(
        d.command_torque(1.0, t(16)),
        Err(DriveError::Faulted(DriveFault::CommandTimeout))
    );
    assert_eq!(
        d.enable(t(16)),
        Err(DriveError::Faulted(DriveFault::CommandTimeout))
    );
    d.clear_fault();
    assert_eq!(d.state(), DriveState::Stopped);
    d.enable(t(20)).unwrap();
    d.command_torque(1.0, t(21)).unwrap();
    assert_eq!(hw.borrow().current, 0.5);
}

#[test]
fn watchdog_runs_from_enable_without_any_command() {
    let (mut d, _) = drive(&joint(20.0, 10.0));
    d.enable(t(100)).unwrap();
    assert_eq!(d.poll(t(110)), None);
    assert_eq!(d.poll(t(111)), Some(DriveFault::CommandTimeout));
}

#[test]
fn actuator_failure_latches_a_fault_and_still_tries_every_safe_step() {
    let (mut d, hw) = drive(&joint(20.0, 10.0));
    d.enable(t(0)).unwrap();
    hw.borrow_mut().fail = true;
    hw.borrow_mut().log.clear();
    assert_eq!(
        d.command_torque(1.0, t(1)),
        Err(DriveError::Actuator("gate driver"))
    );
    assert_eq!(d.fault(), Some(DriveFault::Actuator));
    // The failed current write, then the whole safe-stop sequence.
    assert_eq!(hw.borrow().log, ["current", "current", "brake", "disable"]);
}

#[test]
fn external_trip_keeps_the_first_fault() {
    let (mut d, _) = drive(&joint(20.0, 10.0));
    d.enable(t(0)).unwrap();
    d.trip(DriveFault::External);
    d.trip(DriveFault::CommandTimeout);
    assert_eq!(d.fault(), Some(DriveFault::External));
}

#[test]
fn encoder_counts_become_raw_joint_position_without_delta() {
    let (mut d, _) = drive(&joint(20.0, 10.0));
    assert_eq!(d.position().unwrap(), 0.0);
    // Quarter turn of a 4096-count encoder; δ^J = 0.3 of the record is NOT added.
    let hw = Rc::new(RefCell::new(Hw::default()));
    let enc = FakeEncoder {
        counts: 1024,
        cpr: 4096,
        vel: Some(-2048.0),
    };
    let lim = DriveLimits::from_joint(&joint(20.0, 10.0)).unwrap();
    let mut d = Drive::new(FakeActuator(hw), enc, Some(lim), DEADLINE).unwrap();
    assert!((d.position().unwrap() - std::f32::consts::FRAC_PI_2).abs() < 1e-6);
    assert!((d.velocity().unwrap().unwrap() + std::f32::consts::PI).abs() < 1e-6);
    // Multi-turn and negative.
    let q = counts_to_position(-3 * 4096 - 2048, 4096, JointType::Revolute);
    assert!((q + 3.5 * std::f32::consts::TAU).abs() < 1e-5);
    assert_eq!(counts_to_position(500, 1000, JointType::Prismatic), 0.5);
}

#[test]
fn limits_name_the_bad_record_field() {
    let mut j = joint(20.0, 10.0);
    j.current_limit = 0.0;
    assert_eq!(
        DriveLimits::from_joint(&j),
        Err(LimitError::NotPositive("current_limit"))
    );
    let mut j = joint(20.0, 10.0);
    j.torque_constant = f32::NAN;
    assert_eq!(
        DriveLimits::from_joint(&j),
        Err(LimitError::NotPositive("torque_constant"))
    );
    let mut j = joint(20.0, 10.0);
    j.gear_ratio = -1.0;
    assert_eq!(
        DriveLimits::from_joint(&j),
        Err(LimitError::NotPositive("gear_ratio"))
    );
}
