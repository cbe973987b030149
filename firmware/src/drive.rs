//! Joint drive logic: torque command → limited motor current, safe stop, encoder counts → joint
//! position, and the command-deadline watchdog ([`Drive`], independent of CANopen); and the CiA 402
//! state of the module's drive ([`Cia402`]: state machine, controlword, the switch-on gate).
//!
//! Actuator map (paper Eq. 2 and `docs/synthesis.md`): joint torque `τ = k_τ k_r i`, with the motor
//! torque constant `k_τ` (N·m/A, motor side) and the gear ratio `k_r` from the module record. A
//! commanded torque is clamped first to `±torque_limit` (joint side), then the resulting current
//! `i = τ / (k_τ k_r)` to `±current_limit`.
//!
//! States: `Stopped` (zero current, brake engaged, stage disabled — the state after construction),
//! `Enabled` (accepting torque commands), `Fault` (as `Stopped`, plus a latched [`DriveFault`] that
//! only [`Drive::clear_fault`] resets). A drive built without limits (module with no valid record)
//! never enables.
//!
//! # Joint limits (the record's `lower_limit`, `upper_limit`, `velocity_limit`)
//! Every torque command and every [`Drive::poll`] while enabled read the encoder (position, and
//! velocity — measured, or the difference of two positions ≥ 1 ms apart when the encoder has
//! none). Positions are the raw joint coordinate q (without δ^J), as the record's limits are.
//! * Inside the limits the torque passes.
//! * Beyond a limit (`q > upper_limit`, `q < lower_limit`, `|q̇| > velocity_limit`) torque that
//!   pushes further out is refused: its outward part is zeroed ([`Limited::Position`],
//!   [`Limited::Velocity`]); torque back inside passes.
//! * Beyond a limit plus its margin ([`DriveLimits::position_margin`]: 5 % of the range, at most
//!   [`POSITION_MARGIN_MAX`]; [`DriveLimits::velocity_margin`]: 10 % of the velocity limit, at
//!   least [`VELOCITY_MARGIN_MIN`]) the
//!   drive trips with [`DriveFault::Limit`] (zero current, brake, stage off); the CANopen layer
//!   makes that a CiA 402 fault with EMCY 0x8612 / 0x8400 naming the limit and the value.
//! * Recovery: only [`Drive::clear_fault`] (CiA 402 fault reset), then a new enable. A drive
//!   enabled while beyond a position limit plus margin is in *recovery* for that limit: only torque
//!   back inside passes, and it trips again if the joint goes a further margin out; recovery ends
//!   once the joint is back within limit + margin.
//!
//! Every record limit is enforced: the record has no "unlimited" value (validation requires finite
//! limits, `lower_limit < upper_limit`, `velocity_limit > 0`); a continuous joint is described by
//! a wide range (the LWA-4P file gives ±π and, without a data-sheet value, the conservative default
//! velocity limit of `modrob_records::characterization`).

use core::f32::consts::TAU;
use core::time::Duration;

use protocol::cia402::{self, Command, ModeOfOperation};
use protocol::emcy::JointLimit;
use protocol::record::{JointData, JointType};
use protocol::time::Instant;

use crate::hal::{Actuator, Encoder};

/// The record fields the drive enforces, checked once at assembly time.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct DriveLimits {
    /// Revolute: q in rad, τ in N·m; prismatic: q in m, τ in N.
    pub joint_type: JointType,
    /// Joint-side torque limit magnitude, N·m (N), > 0.
    pub torque_limit: f32,
    /// Motor current limit magnitude, A, > 0.
    pub current_limit: f32,
    /// `k_τ k_r`: joint torque per ampere, N·m/A (N/A), > 0.
    pub torque_per_amp: f32,
    /// Lower position limit, rad (m): the record's `lower_limit`.
    pub lower: f32,
    /// Upper position limit, rad (m): the record's `upper_limit`, > `lower`.
    pub upper: f32,
    /// Velocity limit magnitude, rad/s (m/s): the record's `velocity_limit`, > 0.
    pub velocity: f32,
    /// How far beyond a position limit the drive faults, rad (m): 5 % of the range, at most
    /// [`POSITION_MARGIN_MAX`].
    pub position_margin: f32,
    /// How far beyond the velocity limit the drive faults, rad/s (m/s): 10 % of it, at least
    /// [`VELOCITY_MARGIN_MIN`].
    pub velocity_margin: f32,
}

/// Position margin as a fraction of the range `upper − lower`.
pub const POSITION_MARGIN_FRACTION: f32 = 0.05;
/// Largest position margin, rad (m): 0.1 rad ≈ 5.7°.
pub const POSITION_MARGIN_MAX: f32 = 0.1;
/// Velocity margin as a fraction of the velocity limit.
pub const VELOCITY_MARGIN_FRACTION: f32 = 0.1;
/// Smallest velocity margin, rad/s (m/s): at least a few control periods of acceleration, so
/// the host (which stops at the limit itself) can brake the arm before the drive has to, even
/// for a very low limit (0.01 rad/s: one 4 ms period of 1 rad/s² adds 0.004 rad/s).
pub const VELOCITY_MARGIN_MIN: f32 = 0.05;
/// Shortest interval of the position-difference velocity estimate (encoders without velocity).
pub const VELOCITY_ESTIMATE_MIN_DT: Duration = Duration::from_millis(1);

/// A record field the drive cannot work with.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum LimitError {
    /// The named field of the record's joint data is not finite and > 0.
    NotPositive(&'static str),
    /// `lower_limit` and `upper_limit` are not finite with `lower_limit < upper_limit`.
    PositionRange,
}

impl DriveLimits {
    /// Limits from a record's joint data; every used field must be finite and > 0.
    pub fn from_joint(j: &JointData) -> Result<Self, LimitError> {
        let pos = |v: f32, name: &'static str| {
            if v.is_finite() && v > 0.0 {
                Ok(v)
            } else {
                Err(LimitError::NotPositive(name))
            }
        };
        let torque_limit = pos(j.torque_limit, "torque_limit")?;
        let current_limit = pos(j.current_limit, "current_limit")?;
        let kt = pos(j.torque_constant, "torque_constant")?;
        let kr = pos(j.gear_ratio, "gear_ratio")?;
        let torque_per_amp = pos(kt * kr, "torque_constant*gear_ratio")?;
        let velocity = pos(j.velocity_limit, "velocity_limit")?;
        let (lower, upper) = (j.lower_limit, j.upper_limit);
        let range = upper - lower;
        if !(lower.is_finite() && upper.is_finite() && range.is_finite() && range > 0.0) {
            return Err(LimitError::PositionRange);
        }
        Ok(DriveLimits {
            joint_type: j.joint_type,
            torque_limit,
            current_limit,
            torque_per_amp,
            lower,
            upper,
            velocity,
            position_margin: (POSITION_MARGIN_FRACTION * range).min(POSITION_MARGIN_MAX),
            velocity_margin: (VELOCITY_MARGIN_FRACTION * velocity).max(VELOCITY_MARGIN_MIN),
        })
    }
}

/// Drive state (a reduced CiA 402 state machine: the CANopen layer maps its states onto these).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DriveState {
    /// Zero current, brake engaged, power stage disabled.
    Stopped,
    /// Power stage enabled, brake released, following torque commands.
    Enabled,
    /// Like `Stopped`, with a latched fault.
    Fault,
}

/// Why the drive stopped on its own.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DriveFault {
    /// No torque command for longer than the command deadline.
    CommandTimeout,
    /// The actuator reported an error.
    Actuator,
    /// A stop requested by the application (e.g. host heartbeat lost).
    External,
    /// The joint went beyond a limit plus its margin; the value measured then (rad, m, rad/s or
    /// m/s).
    Limit(JointLimit, f32),
    /// The encoder failed while enabled: the limits cannot be checked.
    Encoder,
}

/// Which limit cut a torque command.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Limited {
    /// Not limited.
    No,
    /// Clamped to `±torque_limit`.
    Torque,
    /// Clamped to `±current_limit`.
    Current,
    /// Beyond a position limit: the outward torque was zeroed.
    Position,
    /// Beyond the velocity limit: the torque accelerating further was zeroed.
    Velocity,
}

/// What an accepted torque command did.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Applied {
    /// Motor current sent to the actuator, A.
    pub current: f32,
    /// Joint torque that current produces, `k_τ k_r i`, N·m (N).
    pub torque: f32,
    /// Which limit, if any, changed the command.
    pub limited: Limited,
}

/// Errors of [`Drive`]; `A` and `E` are the actuator's and encoder's error types.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum DriveError<A, E> {
    /// The module has no valid record: torque stays disabled.
    NoLimits,
    /// The drive is not enabled (stopped or faulted).
    NotEnabled,
    /// A fault is latched; clear it first.
    Faulted(DriveFault),
    /// The torque command is NaN or infinite; nothing was applied.
    NonFinite,
    /// The actuator failed (the drive is now in `Fault`).
    Actuator(A),
    /// The encoder failed (while enabled: the drive is now in `Fault`).
    Encoder(E),
    /// The joint is beyond a limit plus its margin: the drive is now in `Fault`
    /// ([`DriveFault::Limit`]); nothing was applied.
    Limit(JointLimit, f32),
}

/// The CiA 402 side of a module's drive: the power drive state machine ([`cia402::StateMachine`]) and the
/// controlword 0x6040 last accepted, with the rule that gates it. Every module has one (a link
/// module's stays switch-on disabled: it refuses to switch on); the object dictionary serves its
/// controlword, statusword 0x6041 and mode 0x6060/0x6061, the application follows its state with
/// the power stage ([`Drive`]).
#[derive(Clone, Debug)]
pub struct Cia402 {
    machine: cia402::StateMachine,
    controlword: u16,
}

/// A controlword that would switch the drive on while torque is refused
/// ([`Cia402::handle_controlword`]); nothing changed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SwitchOnRefused;

impl Default for Cia402 {
    fn default() -> Self {
        Self::new()
    }
}

impl Cia402 {
    /// After power-up (and after NMT reset node): self-test done (transition 1), switch on
    /// disabled, controlword 0, no mode.
    pub fn new() -> Self {
        let mut machine = cia402::StateMachine::new();
        machine.power_up_done();
        Cia402 {
            machine,
            controlword: 0,
        }
    }

    /// CiA 402 state.
    pub fn state(&self) -> cia402::DriveState {
        self.machine.state()
    }

    /// The power stage should be on (operation enabled, quick stop or fault reaction active).
    pub fn power_enabled(&self) -> bool {
        self.machine.power_enabled()
    }

    /// Torque set-points are followed (operation enabled).
    pub fn follows_setpoint(&self) -> bool {
        self.machine.follows_setpoint()
    }

    /// 0x6040: the controlword last accepted.
    pub fn controlword(&self) -> u16 {
        self.controlword
    }

    /// 0x6041: the statusword; bit 7 (warning) is `warning`, bit 4 (voltage enabled) follows the
    /// power stage.
    pub fn statusword(&self, warning: bool) -> u16 {
        self.machine
            .statusword(self.machine.power_enabled(), warning)
    }

    /// 0x6061 (and 0x6060 read back): the mode of operation.
    pub fn mode(&self) -> ModeOfOperation {
        self.machine.mode()
    }

    /// 0x6060: only cyclic synchronous torque (10) or no mode (0); anything else is refused,
    /// unchanged.
    pub fn set_mode(&mut self, mode: ModeOfOperation) -> Result<(), ModeOfOperation> {
        if !matches!(
            mode,
            ModeOfOperation::CyclicSyncTorque | ModeOfOperation::None
        ) {
            return Err(mode);
        }
        self.machine.set_mode(mode);
        Ok(())
    }

    /// A controlword from an SDO write or an RPDO. "Switch on" and "enable operation" are
    /// refused unless `torque_allowed` (a valid joint record, a drive, the program running).
    /// Accepted, it is kept as 0x6040; unless `host_lost` (the host heartbeat is missing) the
    /// fault condition is gone, so a fault reset (rising edge of bit 7) succeeds; then the
    /// transition it commands is applied.
    pub fn handle_controlword(
        &mut self,
        cw: u16,
        torque_allowed: bool,
        host_lost: bool,
    ) -> Result<(), SwitchOnRefused> {
        let cmd = Command::decode(cw);
        if !torque_allowed && matches!(cmd, Command::SwitchOn | Command::EnableOperation) {
            return Err(SwitchOnRefused);
        }
        self.controlword = cw;
        if !host_lost {
            // Heartbeat back (or never lost); a command timeout is gone once noticed.
            self.machine.clear_fault_condition();
        }
        self.machine.handle_controlword(cw);
        Ok(())
    }

    /// A fault (transition 13) whose reaction — zero current, brake — is complete at once
    /// (transition 14): the state is Fault.
    pub fn fault(&mut self) {
        self.machine.fault();
        self.machine.fault_reaction_done();
    }
}

/// The joint drive of one joint module.
pub struct Drive<A: Actuator, E: Encoder> {
    actuator: A,
    encoder: E,
    limits: Option<DriveLimits>,
    deadline: Duration,
    state: DriveState,
    fault: Option<DriveFault>,
    last_command: Instant,
    applied: Option<Applied>,
    /// Enabled beyond a position limit plus margin: that limit and the largest excursion
    /// (beyond the limit) allowed before the drive trips again.
    recovery: Option<(JointLimit, f32)>,
    /// Last position sample and its time (the velocity estimate without a velocity encoder).
    last_q: Option<(f32, Instant)>,
    /// Last velocity estimate, rad/s (m/s).
    last_v: f32,
}

/// The joint's measured state at one instant, as the limit checks see it.
#[derive(Clone, Copy, Debug, PartialEq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct JointReading {
    /// Raw joint position, rad (m).
    pub q: f32,
    /// Joint velocity, rad/s (m/s): measured, or estimated from positions.
    pub v: f32,
}

type Res<T, A, E> = Result<T, DriveError<<A as Actuator>::Error, <E as Encoder>::Error>>;

impl<A: Actuator, E: Encoder> Drive<A, E> {
    /// A stopped drive. `limits = None` for a module without a valid record: it never enables.
    /// `command_deadline`: a torque command older than this stops the drive with
    /// [`DriveFault::CommandTimeout`]. Puts the actuator in the safe state.
    pub fn new(
        actuator: A,
        encoder: E,
        limits: Option<DriveLimits>,
        command_deadline: Duration,
    ) -> Res<Self, A, E> {
        let mut d = Drive {
            actuator,
            encoder,
            limits,
            deadline: command_deadline,
            state: DriveState::Stopped,
            fault: None,
            last_command: Instant::ZERO,
            applied: None,
            recovery: None,
            last_q: None,
            last_v: 0.0,
        };
        d.apply_safe_state().map_err(DriveError::Actuator)?;
        Ok(d)
    }

    /// Current state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// The latched fault, if any.
    pub fn fault(&self) -> Option<DriveFault> {
        self.fault
    }

    /// The limits in force (`None`: torque refused).
    pub fn limits(&self) -> Option<&DriveLimits> {
        self.limits.as_ref()
    }

    /// The last accepted command's effect, while enabled.
    pub fn applied(&self) -> Option<Applied> {
        self.applied
    }

    /// The actuator (e.g. for a board to read its status).
    pub fn actuator(&self) -> &A {
        &self.actuator
    }

    /// The encoder.
    pub fn encoder(&self) -> &E {
        &self.encoder
    }

    /// Releases the brake and enables the power stage with zero current. The deadline starts at
    /// `now`: without a torque command within it, the watchdog stops the drive.
    pub fn enable(&mut self, now: Instant) -> Res<(), A, E> {
        if self.limits.is_none() {
            return Err(DriveError::NoLimits);
        }
        if let Some(f) = self.fault {
            return Err(DriveError::Faulted(f));
        }
        if self.state == DriveState::Enabled {
            return Ok(());
        }
        let Some(lim) = self.limits else {
            return Err(DriveError::NoLimits);
        };
        let reading = self.read(now).map_err(DriveError::Encoder)?;
        // Beyond a position limit plus margin: enabled in recovery (only inward torque passes,
        // a further margin out trips again).
        self.recovery = position_excursion(&lim, reading.q)
            .filter(|(_, x)| *x > lim.position_margin)
            .map(|(l, x)| (l, x + lim.position_margin));
        let r = (|| {
            self.actuator.set_current(0.0)?;
            self.actuator.set_enabled(true)?;
            self.actuator.set_brake(false)
        })();
        if let Err(e) = r {
            self.trip(DriveFault::Actuator);
            return Err(DriveError::Actuator(e));
        }
        self.state = DriveState::Enabled;
        self.last_command = now;
        self.applied = Some(Applied {
            current: 0.0,
            torque: 0.0,
            limited: Limited::No,
        });
        info!("drive enabled");
        Ok(())
    }

    /// Applies a joint torque command `tau` (N·m, or N for prismatic) received at `now`.
    pub fn command_torque(&mut self, tau: f32, now: Instant) -> Res<Applied, A, E> {
        let Some(lim) = self.limits else {
            return Err(DriveError::NoLimits);
        };
        if let Some(f) = self.fault {
            return Err(DriveError::Faulted(f));
        }
        if self.state != DriveState::Enabled {
            return Err(DriveError::NotEnabled);
        }
        if !tau.is_finite() {
            return Err(DriveError::NonFinite);
        }
        let reading = self.supervise(&lim, now)?;
        let (tau, restricted) = restrict_torque(&lim, reading, tau);
        let mut out = limit_torque(&lim, tau);
        if let Some(r) = restricted
            && out.limited == Limited::No
        {
            out.limited = r;
        }
        if let Err(e) = self.actuator.set_current(out.current) {
            self.trip(DriveFault::Actuator);
            return Err(DriveError::Actuator(e));
        }
        self.last_command = now;
        self.applied = Some(out);
        Ok(out)
    }

    /// Watchdog: call every cycle. Stops the drive with [`DriveFault::CommandTimeout`] when the
    /// last command (or the enable) is older than the deadline. Returns the fault it latched now.
    ///
    /// Also checks the joint limits while enabled (module docs): a joint beyond a limit plus its
    /// margin trips [`DriveFault::Limit`], an encoder error [`DriveFault::Encoder`].
    pub fn poll(&mut self, now: Instant) -> Option<DriveFault> {
        if self.state == DriveState::Enabled
            && now.saturating_duration_since(self.last_command) > self.deadline
        {
            warn!("torque command deadline missed: safe stop");
            self.trip(DriveFault::CommandTimeout);
            return Some(DriveFault::CommandTimeout);
        }
        if self.state == DriveState::Enabled
            && let Some(lim) = self.limits
            && self.supervise(&lim, now).is_err()
        {
            return self.fault;
        }
        None
    }

    /// Reads the encoder, checks the hard limits (limit + margin; in recovery the recovery
    /// bound) and trips on a violation or an encoder error.
    fn supervise(&mut self, lim: &DriveLimits, now: Instant) -> Res<JointReading, A, E> {
        let reading = match self.read(now) {
            Ok(r) => r,
            Err(e) => {
                warn!("encoder failed while enabled: safe stop");
                self.trip(DriveFault::Encoder);
                return Err(DriveError::Encoder(e));
            }
        };
        if let Some((l, bound)) = self.recovery {
            match position_excursion(lim, reading.q) {
                Some((l2, x)) if l2 == l && x > lim.position_margin => {
                    if x > bound {
                        return Err(self.trip_limit(l, reading.q));
                    }
                }
                _ => self.recovery = None,
            }
        }
        if let Some((l, value)) = hard_violation(lim, reading, self.recovery.map(|r| r.0)) {
            return Err(self.trip_limit(l, value));
        }
        Ok(reading)
    }

    fn trip_limit(&mut self, l: JointLimit, value: f32) -> DriveError<A::Error, E::Error> {
        warn!("joint beyond its limit plus margin: safe stop");
        self.trip(DriveFault::Limit(l, value));
        DriveError::Limit(l, value)
    }

    /// Position and velocity now: the velocity measured, else the difference to the last
    /// sample at least [`VELOCITY_ESTIMATE_MIN_DT`] ago (else the last estimate).
    fn read(&mut self, now: Instant) -> Result<JointReading, E::Error> {
        let jt = self.joint_type();
        let cpr = self.encoder.counts_per_rev();
        let q = counts_to_position(self.encoder.position_counts()?, cpr, jt);
        let measured = self.encoder.velocity_counts_per_s()?;
        let v = match measured {
            Some(v) => counts_to_position_f(v, cpr, jt),
            None => match self.last_q {
                Some((q0, t0)) => {
                    let dt = now.saturating_duration_since(t0);
                    if dt >= VELOCITY_ESTIMATE_MIN_DT {
                        self.last_v = (q - q0) / dt.as_secs_f32();
                        self.last_q = Some((q, now));
                    }
                    self.last_v
                }
                None => {
                    self.last_q = Some((q, now));
                    0.0
                }
            },
        };
        if measured.is_some() {
            self.last_v = v;
        }
        Ok(JointReading { q, v })
    }

    /// Safe stop on command (no fault): zero current, brake, stage off.
    pub fn stop(&mut self) -> Res<(), A, E> {
        self.applied = None;
        if self.fault.is_none() {
            self.state = DriveState::Stopped;
        }
        self.apply_safe_state().map_err(|e| {
            self.fault = Some(DriveFault::Actuator);
            self.state = DriveState::Fault;
            DriveError::Actuator(e)
        })
    }

    /// Safe stop with a latched fault (e.g. [`DriveFault::External`] when the host heartbeat is lost).
    pub fn trip(&mut self, fault: DriveFault) {
        self.fault.get_or_insert(fault);
        self.state = DriveState::Fault;
        self.applied = None;
        // Best effort: every step is attempted even if one fails; the fault is already latched.
        let _ = self.apply_safe_state();
    }

    /// Fault reset (CiA 402 "fault reset"): back to `Stopped`. The cause must be gone; a new
    /// timeout needs a new enable first. After a limit fault the next enable starts in recovery
    /// if the joint is still beyond the limit plus margin (module docs).
    pub fn clear_fault(&mut self) {
        if self.state == DriveState::Fault {
            self.fault = None;
            self.state = DriveState::Stopped;
        }
    }

    /// The limit the drive is recovering from (enabled beyond it plus margin), if any.
    pub fn recovering(&self) -> Option<JointLimit> {
        self.recovery.map(|r| r.0)
    }

    /// Raw joint position `q` (rad, or m for prismatic) — without the record's offset δ^J.
    pub fn position(&mut self) -> Res<f32, A, E> {
        let c = self
            .encoder
            .position_counts()
            .map_err(DriveError::Encoder)?;
        Ok(counts_to_position(
            c,
            self.encoder.counts_per_rev(),
            self.joint_type(),
        ))
    }

    /// Joint velocity (rad/s or m/s), if the encoder measures it.
    pub fn velocity(&mut self) -> Res<Option<f32>, A, E> {
        let v = self
            .encoder
            .velocity_counts_per_s()
            .map_err(DriveError::Encoder)?;
        let cpr = self.encoder.counts_per_rev();
        Ok(v.map(|v| counts_to_position_f(v, cpr, self.joint_type())))
    }

    fn joint_type(&self) -> JointType {
        self.limits
            .map(|l| l.joint_type)
            .unwrap_or(JointType::Revolute)
    }

    /// Zero current first (stop producing torque), then brake, then stage off. Every step is
    /// attempted; the first error is returned.
    fn apply_safe_state(&mut self) -> Result<(), A::Error> {
        let a = self.actuator.set_current(0.0);
        let b = self.actuator.set_brake(true);
        let c = self.actuator.set_enabled(false);
        a.and(b).and(c)
    }
}

/// The position limit `q` is beyond and by how much (> 0), if any.
pub fn position_excursion(lim: &DriveLimits, q: f32) -> Option<(JointLimit, f32)> {
    if q > lim.upper {
        Some((JointLimit::PositionUpper, q - lim.upper))
    } else if q < lim.lower {
        Some((JointLimit::PositionLower, lim.lower - q))
    } else {
        None
    }
}

/// The velocity limit `v` is beyond and by how much (> 0), if any.
pub fn velocity_excursion(lim: &DriveLimits, v: f32) -> Option<(JointLimit, f32)> {
    if v > lim.velocity {
        Some((JointLimit::VelocityPositive, v - lim.velocity))
    } else if v < -lim.velocity {
        Some((JointLimit::VelocityNegative, -lim.velocity - v))
    } else {
        None
    }
}

/// A limit exceeded by more than its margin, with the measured value (q or q̇); `recovering`:
/// a position limit whose margin check is replaced by the recovery bound.
pub fn hard_violation(
    lim: &DriveLimits,
    r: JointReading,
    recovering: Option<JointLimit>,
) -> Option<(JointLimit, f32)> {
    if let Some((l, x)) = position_excursion(lim, r.q)
        && x > lim.position_margin
        && recovering != Some(l)
    {
        return Some((l, r.q));
    }
    if let Some((l, x)) = velocity_excursion(lim, r.v)
        && x > lim.velocity_margin
    {
        return Some((l, r.v));
    }
    None
}

/// Zeroes `tau` if it pushes further beyond a position or velocity limit the joint is already
/// beyond (module docs); the second value says which limit did. `tau` must be finite.
pub fn restrict_torque(lim: &DriveLimits, r: JointReading, tau: f32) -> (f32, Option<Limited>) {
    let outward = |l: JointLimit| tau * l.sign() > 0.0;
    if let Some((l, _)) = position_excursion(lim, r.q)
        && outward(l)
    {
        return (0.0, Some(Limited::Position));
    }
    if let Some((l, _)) = velocity_excursion(lim, r.v)
        && outward(l)
    {
        return (0.0, Some(Limited::Velocity));
    }
    (tau, None)
}

/// Clamps `tau` to the torque limit, converts to current (`i = τ / (k_τ k_r)`), clamps the
/// current to the current limit. `tau` must be finite.
pub fn limit_torque(lim: &DriveLimits, tau: f32) -> Applied {
    let mut limited = Limited::No;
    let mut t = tau;
    if t.abs() > lim.torque_limit {
        t = lim.torque_limit.copysign(t);
        limited = Limited::Torque;
    }
    let mut i = t / lim.torque_per_amp;
    if i.abs() > lim.current_limit {
        i = lim.current_limit.copysign(i);
        limited = Limited::Current;
    }
    Applied {
        current: i,
        torque: i * lim.torque_per_amp,
        limited,
    }
}

/// Encoder counts → raw joint coordinate: revolute `2π·counts/cpr` rad, prismatic `counts/cpr` m.
pub fn counts_to_position(counts: i32, counts_per_rev: u32, joint_type: JointType) -> f32 {
    // f64 intermediate: counts up to 2^31 keep their resolution before the final rounding.
    let c = f64::from(counts);
    let cpr = f64::from(counts_per_rev.max(1));
    match joint_type {
        JointType::Revolute => (c * core::f64::consts::TAU / cpr) as f32,
        JointType::Prismatic => (c / cpr) as f32,
    }
}

fn counts_to_position_f(counts: f32, counts_per_rev: u32, joint_type: JointType) -> f32 {
    let cpr = counts_per_rev.max(1) as f32;
    match joint_type {
        JointType::Revolute => counts * TAU / cpr,
        JointType::Prismatic => counts / cpr,
    }
}
