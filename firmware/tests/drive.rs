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

// ---------------------------------------------------------------------------------------------
// Joint limits (issue 13 item 1): position and velocity limits of the record.

use firmware::drive::{POSITION_MARGIN_MAX, VELOCITY_MARGIN_FRACTION, VELOCITY_MARGIN_MIN};
use protocol::emcy::JointLimit;

/// An encoder the test moves: (position counts, velocity counts/s).
#[derive(Clone)]
struct MovingEncoder(Rc<RefCell<(i32, Option<f32>)>>);

const CPR: u32 = 1 << 20;

impl Encoder for MovingEncoder {
    type Error = ();
    fn position_counts(&mut self) -> Result<i32, ()> {
        Ok(self.0.borrow().0)
    }
    fn counts_per_rev(&self) -> u32 {
        CPR
    }
    fn velocity_counts_per_s(&mut self) -> Result<Option<f32>, ()> {
        Ok(self.0.borrow().1)
    }
}

type Joint = Rc<RefCell<(i32, Option<f32>)>>;

/// Sets the joint to `q` rad, velocity `v` rad/s (`None`: the encoder measures none).
fn set(j: &Joint, q: f64, v: Option<f64>) {
    let c = |x: f64| x / std::f64::consts::TAU * f64::from(CPR);
    *j.borrow_mut() = (c(q).round() as i32, v.map(|v| c(v) as f32));
}

/// Joint limited to [-0.5, 0.5] rad (margin 5 % of 1 rad = 0.05 rad) and 1 rad/s (margin
/// 0.1 rad/s); 2 N·m per A.
fn limited_drive(
    velocity_measured: bool,
) -> (Drive<FakeActuator, MovingEncoder>, Rc<RefCell<Hw>>, Joint) {
    let mut j = joint(20.0, 10.0);
    j.lower_limit = -0.5;
    j.upper_limit = 0.5;
    j.velocity_limit = 1.0;
    let hw = Rc::new(RefCell::new(Hw::default()));
    let enc: Joint = Rc::new(RefCell::new((0, velocity_measured.then_some(0.0))));
    let lim = DriveLimits::from_joint(&j).unwrap();
    let d = Drive::new(
        FakeActuator(hw.clone()),
        MovingEncoder(enc.clone()),
        Some(lim),
        DEADLINE,
    )
    .unwrap();
    (d, hw, enc)
}

#[test]
fn margins_are_five_percent_of_the_range_capped_and_ten_percent_of_the_velocity() {
    let (d, _, _) = limited_drive(true);
    let l = d.limits().unwrap();
    assert_eq!((l.lower, l.upper, l.velocity), (-0.5, 0.5, 1.0));
    assert!((l.position_margin - 0.05).abs() < 1e-7);
    assert!((l.velocity_margin - 0.1).abs() < 1e-7);
    assert_eq!(VELOCITY_MARGIN_FRACTION, 0.1);
    // ±3 rad: 5 % of 6 rad = 0.3 rad, capped at 0.1 rad.
    let wide = DriveLimits::from_joint(&joint(20.0, 10.0)).unwrap();
    assert_eq!(wide.position_margin, POSITION_MARGIN_MAX);
    assert_eq!(POSITION_MARGIN_MAX, 0.1);
    // 0.01 rad/s: 10 % would be 0.001 rad/s, less than one control period of acceleration.
    let mut slow = joint(20.0, 10.0);
    slow.velocity_limit = 0.01;
    let slow = DriveLimits::from_joint(&slow).unwrap();
    assert_eq!(slow.velocity_margin, VELOCITY_MARGIN_MIN);
    assert_eq!(VELOCITY_MARGIN_MIN, 0.05);
    let mut bad = joint(20.0, 10.0);
    bad.lower_limit = 1.0;
    bad.upper_limit = 1.0;
    assert_eq!(
        DriveLimits::from_joint(&bad),
        Err(LimitError::PositionRange)
    );
}

#[test]
fn inside_the_limits_torque_passes_beyond_a_position_limit_outward_torque_is_refused() {
    let (mut d, hw, enc) = limited_drive(true);
    d.enable(t(0)).unwrap();
    set(&enc, 0.49, Some(0.0));
    assert_eq!(d.command_torque(3.0, t(1)).unwrap().current, 1.5);
    // 0.52 rad: beyond the upper limit, within the margin.
    set(&enc, 0.52, Some(0.0));
    let a = d.command_torque(3.0, t(2)).unwrap();
    assert_eq!(
        (a.current, a.torque, a.limited),
        (0.0, 0.0, Limited::Position)
    );
    assert_eq!(hw.borrow().current, 0.0);
    // Back inside passes.
    let a = d.command_torque(-3.0, t(3)).unwrap();
    assert_eq!((a.current, a.limited), (-1.5, Limited::No));
    // The lower limit, mirrored.
    set(&enc, -0.53, Some(0.0));
    let a = d.command_torque(-3.0, t(4)).unwrap();
    assert_eq!((a.current, a.limited), (0.0, Limited::Position));
    assert_eq!(d.command_torque(2.0, t(5)).unwrap().current, 1.0);
    assert_eq!(d.state(), DriveState::Enabled);
}

#[test]
fn beyond_a_position_limit_plus_margin_the_drive_faults_naming_the_limit() {
    let (mut d, hw, enc) = limited_drive(true);
    d.enable(t(0)).unwrap();
    d.command_torque(3.0, t(1)).unwrap();
    set(&enc, 0.56, Some(0.0));
    // Even torque back inside: the drive stops first.
    match d.command_torque(-3.0, t(2)) {
        Err(DriveError::Limit(JointLimit::PositionUpper, q)) => {
            assert!((q - 0.56).abs() < 1e-5, "{q}")
        }
        other => panic!("{other:?}"),
    }
    assert_eq!(d.state(), DriveState::Fault);
    assert!(matches!(
        d.fault(),
        Some(DriveFault::Limit(JointLimit::PositionUpper, _))
    ));
    let h = hw.borrow();
    assert_eq!((h.current, h.brake, h.enabled), (0.0, true, false));
    drop(h);
    // The watchdog poll catches it without any command too (lower limit).
    let (mut d, hw, enc) = limited_drive(true);
    d.enable(t(0)).unwrap();
    d.command_torque(-3.0, t(1)).unwrap();
    set(&enc, -0.5, Some(0.0));
    assert_eq!(d.poll(t(2)), None, "exactly at the limit");
    set(&enc, -0.551, Some(0.0));
    assert!(matches!(
        d.poll(t(3)),
        Some(DriveFault::Limit(JointLimit::PositionLower, q)) if (q + 0.551).abs() < 1e-5
    ));
    assert_eq!(hw.borrow().current, 0.0);
    assert_eq!(d.state(), DriveState::Fault);
}

#[test]
fn after_a_limit_fault_only_a_fault_reset_recovers_and_only_inward_torque_passes() {
    let (mut d, hw, enc) = limited_drive(true);
    d.enable(t(0)).unwrap();
    set(&enc, 0.6, Some(0.0));
    assert!(d.command_torque(1.0, t(1)).is_err());
    // No enable, no command while the fault is latched.
    assert!(matches!(d.enable(t(2)), Err(DriveError::Faulted(_))));
    assert!(matches!(
        d.command_torque(-1.0, t(2)),
        Err(DriveError::Faulted(_))
    ));
    d.clear_fault();
    d.enable(t(3)).unwrap();
    assert_eq!(d.recovering(), Some(JointLimit::PositionUpper));
    // Outward torque zeroed, inward passes.
    let a = d.command_torque(4.0, t(4)).unwrap();
    assert_eq!((a.current, a.limited), (0.0, Limited::Position));
    assert_eq!(d.command_torque(-4.0, t(5)).unwrap().current, -2.0);
    assert_eq!(hw.borrow().current, -2.0);
    // Coming back inside limit + margin ends the recovery: the normal margin applies again.
    set(&enc, 0.52, Some(0.0));
    d.command_torque(-4.0, t(6)).unwrap();
    assert_eq!(d.recovering(), None);
    set(&enc, 0.56, Some(0.0));
    assert!(matches!(
        d.command_torque(-4.0, t(7)),
        Err(DriveError::Limit(JointLimit::PositionUpper, _))
    ));
}

#[test]
fn in_recovery_drifting_a_further_margin_out_trips_again() {
    let (mut d, _, enc) = limited_drive(true);
    d.enable(t(0)).unwrap();
    set(&enc, 0.6, Some(0.0));
    assert!(d.command_torque(0.0, t(1)).is_err());
    d.clear_fault();
    d.enable(t(2)).unwrap();
    // 0.1 rad beyond at enable: up to 0.15 rad beyond is tolerated.
    set(&enc, 0.64, Some(0.0));
    assert!(d.command_torque(-1.0, t(3)).is_ok());
    set(&enc, 0.66, Some(0.0));
    assert!(matches!(
        d.poll(t(4)),
        Some(DriveFault::Limit(JointLimit::PositionUpper, _))
    ));
}

#[test]
fn beyond_the_velocity_limit_accelerating_torque_is_refused_and_plus_margin_faults() {
    let (mut d, hw, enc) = limited_drive(true);
    d.enable(t(0)).unwrap();
    set(&enc, 0.0, Some(0.95));
    assert_eq!(d.command_torque(2.0, t(1)).unwrap().current, 1.0);
    set(&enc, 0.0, Some(1.05));
    let a = d.command_torque(2.0, t(2)).unwrap();
    assert_eq!((a.current, a.limited), (0.0, Limited::Velocity));
    // Braking torque passes.
    assert_eq!(d.command_torque(-2.0, t(3)).unwrap().current, -1.0);
    set(&enc, 0.0, Some(-1.12));
    match d.command_torque(2.0, t(4)) {
        Err(DriveError::Limit(JointLimit::VelocityNegative, v)) => {
            assert!((v + 1.12).abs() < 1e-5, "{v}")
        }
        other => panic!("{other:?}"),
    }
    let h = hw.borrow();
    assert_eq!((h.current, h.brake, h.enabled), (0.0, true, false));
}

#[test]
fn without_a_velocity_encoder_the_velocity_comes_from_positions() {
    let (mut d, _, enc) = limited_drive(false);
    d.enable(t(0)).unwrap();
    set(&enc, 0.0, None);
    d.command_torque(1.0, t(1)).unwrap();
    // 0.5 mrad in 1 ms = 0.5 rad/s: fine.
    set(&enc, 0.0005, None);
    assert_eq!(d.command_torque(1.0, t(2)).unwrap().limited, Limited::No);
    // 1.5 mrad in the next 1 ms = 1.5 rad/s > 1.1 rad/s.
    set(&enc, 0.002, None);
    assert!(matches!(
        d.command_torque(1.0, t(3)),
        Err(DriveError::Limit(JointLimit::VelocityPositive, v)) if (v - 1.5).abs() < 0.01
    ));
}
