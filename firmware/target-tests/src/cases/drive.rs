//! Drive limits and torque clamps (`firmware::drive`) on the target: the same joint and figures as
//! `firmware/tests/drive.rs` (a small copy: those use `Rc<RefCell>` fakes, these run without std).

use firmware::drive::{
    Applied, Drive, DriveError, DriveFault, DriveLimits, DriveState, LimitError, Limited,
};
use protocol::emcy::JointLimit;
use protocol::record::{JointData, JointType};
use protocol::time::{Duration, Instant};

use super::fakes::{FakeActuator, FakeEncoder, Hw, Shaft};

/// k_τ = 0.02 N·m/A, k_r = 100 → 2 N·m per A; limits ±3 rad, 1 rad/s.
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
/// Counts per revolution of the test encoder.
const CPR: u32 = 1 << 20;

fn t(ms: u64) -> Instant {
    Instant::from_millis(ms)
}

fn drive<'a>(
    j: &JointData,
    hw: &'a Hw,
    shaft: &'a Shaft,
) -> Drive<FakeActuator<'a>, FakeEncoder<'a>> {
    let lim = DriveLimits::from_joint(j).expect("test joint has usable limits");
    Drive::new(
        FakeActuator(hw),
        FakeEncoder { shaft, cpr: CPR },
        Some(lim),
        DEADLINE,
    )
    .expect("fake hardware does not fail")
}

pub fn torque_maps_to_current_and_clamps() {
    let (hw, shaft) = (Hw::default(), Shaft::new());
    let mut d = drive(&joint(20.0, 10.0), &hw, &shaft);
    assert_eq!(d.state(), DriveState::Stopped);
    assert_eq!(
        (hw.current.get(), hw.brake.get(), hw.enabled.get()),
        (0.0, true, false)
    );
    assert_eq!(d.command_torque(1.0, t(0)), Err(DriveError::NotEnabled));
    d.enable(t(0)).expect("enable");
    assert_eq!((hw.brake.get(), hw.enabled.get()), (false, true));
    // 3 N·m / (0.02 N·m/A · 100) = 1.5 A.
    let a = d.command_torque(3.0, t(1)).expect("command");
    assert_eq!(
        a,
        Applied {
            current: 1.5,
            torque: 3.0,
            limited: Limited::No
        }
    );
    assert_eq!(hw.current.get(), 1.5);
    assert_eq!(d.command_torque(-7.0, t(2)).expect("command").current, -3.5);

    // Torque limit 5 N·m, both signs.
    let mut d = drive(&joint(5.0, 10.0), &hw, &shaft);
    d.enable(t(0)).expect("enable");
    let a = d.command_torque(12.0, t(1)).expect("command");
    assert_eq!(
        (a.current, a.torque, a.limited),
        (2.5, 5.0, Limited::Torque)
    );
    let a = d.command_torque(-12.0, t(2)).expect("command");
    assert_eq!((a.current, a.limited), (-2.5, Limited::Torque));
    assert_eq!(hw.current.get(), -2.5);

    // 20 N·m allowed, but 4 A · 2 N·m/A = 8 N·m is all the current allows.
    let mut d = drive(&joint(20.0, 4.0), &hw, &shaft);
    d.enable(t(0)).expect("enable");
    let a = d.command_torque(15.0, t(1)).expect("command");
    assert_eq!(
        (a.current, a.torque, a.limited),
        (4.0, 8.0, Limited::Current)
    );
    let a = d.command_torque(-30.0, t(2)).expect("command");
    assert_eq!((a.current, a.limited), (-4.0, Limited::Current));
    // The largest finite commands clamp too (no overflow to ∞ on the FPU).
    let a = d.command_torque(f32::MAX, t(3)).expect("command");
    assert_eq!((a.current, a.limited), (4.0, Limited::Current));
    let a = d.command_torque(f32::MIN, t(4)).expect("command");
    assert_eq!((a.current, a.limited), (-4.0, Limited::Current));
}

pub fn non_finite_commands_and_limits_are_refused() {
    let (hw, shaft) = (Hw::default(), Shaft::new());
    let mut d = drive(&joint(20.0, 10.0), &hw, &shaft);
    d.enable(t(0)).expect("enable");
    d.command_torque(2.0, t(1)).expect("command");
    // A NaN made by the FPU at run time (0/0), besides the constants.
    let (zero, also_zero) = (core::hint::black_box(0.0f32), core::hint::black_box(0.0f32));
    for bad in [f32::NAN, f32::INFINITY, f32::NEG_INFINITY, zero / also_zero] {
        assert_eq!(
            d.command_torque(bad, t(2)),
            Err(DriveError::NonFinite),
            "{bad}"
        );
    }
    assert_eq!(hw.current.get(), 1.0, "a refused command changes nothing");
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
    let mut j = joint(20.0, 10.0);
    j.lower_limit = 1.0;
    j.upper_limit = 1.0;
    assert_eq!(DriveLimits::from_joint(&j), Err(LimitError::PositionRange));
}

pub fn watchdog_trips_after_the_deadline_and_latches() {
    let (hw, shaft) = (Hw::default(), Shaft::new());
    let mut d = drive(&joint(20.0, 10.0), &hw, &shaft);
    d.enable(t(0)).expect("enable");
    d.command_torque(4.0, t(5)).expect("command");
    assert_eq!(d.poll(t(15)), None, "exactly the deadline old: still fine");
    assert_eq!(
        d.poll(Instant::from_micros(15_001)),
        Some(DriveFault::CommandTimeout)
    );
    assert_eq!(d.state(), DriveState::Fault);
    assert_eq!(
        (hw.current.get(), hw.brake.get(), hw.enabled.get()),
        (0.0, true, false)
    );
    assert_eq!(
        d.command_torque(1.0, t(16)),
        Err(DriveError::Faulted(DriveFault::CommandTimeout))
    );
    d.clear_fault();
    d.enable(t(20)).expect("enable after the fault reset");
    d.command_torque(1.0, t(21)).expect("command");
    assert_eq!(hw.current.get(), 0.5);
}

/// Sets the joint to `q` rad, velocity `v` rad/s.
fn set(shaft: &Shaft, q: f64, v: f64) {
    let c = |x: f64| x / core::f64::consts::TAU * f64::from(CPR);
    let counts = c(q);
    // Round half away from zero without std (`f64::round` is std-only).
    let r = if counts >= 0.0 {
        counts + 0.5
    } else {
        counts - 0.5
    };
    shaft.counts.set(r as i32);
    shaft.velocity.set(Some(c(v) as f32));
}

pub fn position_and_velocity_limits_refuse_outward_torque_then_fault() {
    let (hw, shaft) = (Hw::default(), Shaft::new());
    // [-0.5, 0.5] rad (margin 5 % of 1 rad = 0.05 rad), 1 rad/s (margin 0.1 rad/s).
    let mut j = joint(20.0, 10.0);
    j.lower_limit = -0.5;
    j.upper_limit = 0.5;
    j.velocity_limit = 1.0;
    let mut d = drive(&j, &hw, &shaft);
    let l = *d.limits().expect("limits");
    assert!(
        (l.position_margin - 0.05).abs() < 1e-7,
        "{}",
        l.position_margin
    );
    assert!(
        (l.velocity_margin - 0.1).abs() < 1e-7,
        "{}",
        l.velocity_margin
    );
    d.enable(t(0)).expect("enable");
    set(&shaft, 0.49, 0.0);
    assert_eq!(d.command_torque(3.0, t(1)).expect("command").current, 1.5);
    // 0.52 rad: beyond the upper limit, within the margin: outward torque refused, inward passes.
    set(&shaft, 0.52, 0.0);
    let a = d.command_torque(3.0, t(2)).expect("command");
    assert_eq!(
        (a.current, a.torque, a.limited),
        (0.0, 0.0, Limited::Position)
    );
    let a = d.command_torque(-3.0, t(3)).expect("command");
    assert_eq!((a.current, a.limited), (-1.5, Limited::No));
    // Beyond the velocity limit, accelerating torque is refused.
    set(&shaft, 0.0, 1.05);
    let a = d.command_torque(2.0, t(4)).expect("command");
    // (velocity 1.05 rad/s is within the 0.1 rad/s margin: refused, not faulted)
    assert_eq!((a.current, a.limited), (0.0, Limited::Velocity));
    assert_eq!(d.command_torque(-2.0, t(5)).expect("command").current, -1.0);
    // Beyond limit + margin (0.56 > 0.55 rad) the drive faults: zero current, brake.
    set(&shaft, 0.56, 0.0);
    match d.poll(t(6)) {
        Some(DriveFault::Limit(JointLimit::PositionUpper, q)) => {
            assert!((q - 0.56).abs() < 1e-5, "{q}")
        }
        other => panic!("position beyond limit + margin must fault: {other:?}"),
    }
    assert_eq!(d.state(), DriveState::Fault);
    assert_eq!(
        (hw.current.get(), hw.brake.get(), hw.enabled.get()),
        (0.0, true, false)
    );
}
