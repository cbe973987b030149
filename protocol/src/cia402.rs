//! CiA 402 drive profile: the power drive state machine (controlword 0x6040 → statusword 0x6041),
//! fault reaction, quick stop, and the modes-of-operation / cyclic synchronous torque objects.
//!
//! ```text
//!        (power on) ─► NotReadyToSwitchOn ─1─► SwitchOnDisabled ─2─► ReadyToSwitchOn ─3─► SwitchedOn ─4─► OperationEnabled
//!   SwitchOnDisabled ◄─7── ReadyToSwitchOn ◄─6── SwitchedOn ◄─5── OperationEnabled
//!   SwitchOnDisabled ◄─10─ SwitchedOn;  ◄─9─ OperationEnabled;  ReadyToSwitchOn ◄─8─ OperationEnabled
//!   OperationEnabled ─11─► QuickStopActive ─12─► SwitchOnDisabled;  QuickStopActive ─16─► OperationEnabled
//!   any ─13─► FaultReactionActive ─14─► Fault ─15 (fault reset, rising edge of bit 7)─► SwitchOnDisabled
//! ```
//! Transitions 1, 12 (after the quick-stop ramp), 13, 14 are device-internal: the firmware calls
//! [`StateMachine::power_up_done`], [`StateMachine::quick_stop_done`], [`StateMachine::fault`], [`StateMachine::fault_reaction_done`].

/// Object indices of the profile used by modrob.
pub mod obj {
    /// Controlword, U16 rw.
    pub const CONTROLWORD: u16 = 0x6040;
    /// Statusword, U16 ro.
    pub const STATUSWORD: u16 = 0x6041;
    /// Quick-stop option code, I16 rw.
    pub const QUICK_STOP_OPTION: u16 = 0x605A;
    /// Modes of operation, I8 rw.
    pub const MODES_OF_OPERATION: u16 = 0x6060;
    /// Modes of operation display, I8 ro.
    pub const MODES_OF_OPERATION_DISPLAY: u16 = 0x6061;
    /// Position actual value, I32 ro (increments).
    pub const POSITION_ACTUAL: u16 = 0x6064;
    /// Velocity actual value, I32 ro (increments/s).
    pub const VELOCITY_ACTUAL: u16 = 0x606C;
    /// Target torque, I16 rw (‰ of motor rated torque 0x6076).
    pub const TARGET_TORQUE: u16 = 0x6071;
    /// Max torque, U16 rw (‰ of 0x6076).
    pub const MAX_TORQUE: u16 = 0x6072;
    /// Motor rated torque, U32 rw (mN·m).
    pub const MOTOR_RATED_TORQUE: u16 = 0x6076;
    /// Torque actual value, I16 ro (‰ of 0x6076).
    pub const TORQUE_ACTUAL: u16 = 0x6077;
    /// Software position limit, RECORD: sub 1 min, sub 2 max position, I32 (increments).
    pub const SOFTWARE_POSITION_LIMIT: u16 = 0x607D;
    /// Max profile velocity, U32 (increments/s).
    pub const MAX_PROFILE_VELOCITY: u16 = 0x607F;
    /// Supported drive modes, U32 ro (bit 9 = CST).
    pub const SUPPORTED_DRIVE_MODES: u16 = 0x6502;
}

/// Bits of supported drive modes 0x6502 (U32, CiA 402-2): one bit per mode the drive supports;
/// bits 11..=15 reserved, 16..=31 manufacturer-specific.
pub mod supported_modes {
    /// Bit 0: profile position (pp).
    pub const PP: u32 = 1 << 0;
    /// Bit 1: velocity (vl).
    pub const VL: u32 = 1 << 1;
    /// Bit 2: profile velocity (pv).
    pub const PV: u32 = 1 << 2;
    /// Bit 3: profile torque (tq).
    pub const TQ: u32 = 1 << 3;
    /// Bit 5: homing (hm).
    pub const HM: u32 = 1 << 5;
    /// Bit 6: interpolated position (ip).
    pub const IP: u32 = 1 << 6;
    /// Bit 7: cyclic synchronous position (csp).
    pub const CSP: u32 = 1 << 7;
    /// Bit 8: cyclic synchronous velocity (csv).
    pub const CSV: u32 = 1 << 8;
    /// Bit 9: cyclic synchronous torque (cst), modrob's mode.
    pub const CST: u32 = 1 << 9;
    /// Bit 10: cyclic synchronous torque with commutation angle (cstca).
    pub const CSTCA: u32 = 1 << 10;
}

/// Modes of operation (0x6060 / 0x6061, I8).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum ModeOfOperation {
    /// 0: no mode.
    None,
    /// 1: profile position.
    ProfilePosition,
    /// 3: profile velocity.
    ProfileVelocity,
    /// 4: profile torque.
    ProfileTorque,
    /// 6: homing.
    Homing,
    /// 7: interpolated position.
    InterpolatedPosition,
    /// 8: cyclic synchronous position.
    CyclicSyncPosition,
    /// 9: cyclic synchronous velocity.
    CyclicSyncVelocity,
    /// 10: cyclic synchronous torque (modrob's mode).
    CyclicSyncTorque,
    /// Anything else (manufacturer modes are negative), kept.
    Unknown(i8),
}

impl ModeOfOperation {
    /// From the object value.
    pub const fn from_i8(v: i8) -> Self {
        match v {
            0 => ModeOfOperation::None,
            1 => ModeOfOperation::ProfilePosition,
            3 => ModeOfOperation::ProfileVelocity,
            4 => ModeOfOperation::ProfileTorque,
            6 => ModeOfOperation::Homing,
            7 => ModeOfOperation::InterpolatedPosition,
            8 => ModeOfOperation::CyclicSyncPosition,
            9 => ModeOfOperation::CyclicSyncVelocity,
            10 => ModeOfOperation::CyclicSyncTorque,
            v => ModeOfOperation::Unknown(v),
        }
    }
    /// The object value.
    pub const fn to_i8(self) -> i8 {
        match self {
            ModeOfOperation::None => 0,
            ModeOfOperation::ProfilePosition => 1,
            ModeOfOperation::ProfileVelocity => 3,
            ModeOfOperation::ProfileTorque => 4,
            ModeOfOperation::Homing => 6,
            ModeOfOperation::InterpolatedPosition => 7,
            ModeOfOperation::CyclicSyncPosition => 8,
            ModeOfOperation::CyclicSyncVelocity => 9,
            ModeOfOperation::CyclicSyncTorque => 10,
            ModeOfOperation::Unknown(v) => v,
        }
    }
}

/// Drive states.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DriveState {
    /// Not ready to switch on (self test).
    NotReadyToSwitchOn,
    /// Switch on disabled.
    SwitchOnDisabled,
    /// Ready to switch on.
    ReadyToSwitchOn,
    /// Switched on (power stage on, no torque).
    SwitchedOn,
    /// Operation enabled (torque follows the set-point).
    OperationEnabled,
    /// Quick stop active.
    QuickStopActive,
    /// Fault reaction active.
    FaultReactionActive,
    /// Fault.
    Fault,
}

impl DriveState {
    /// The state bits of the statusword (bits 0, 1, 2, 3, 5, 6).
    pub const fn status_bits(self) -> u16 {
        match self {
            DriveState::NotReadyToSwitchOn => 0x0000,
            DriveState::SwitchOnDisabled => 0x0040,
            DriveState::ReadyToSwitchOn => 0x0021,
            DriveState::SwitchedOn => 0x0023,
            DriveState::OperationEnabled => 0x0027,
            DriveState::QuickStopActive => 0x0007,
            DriveState::FaultReactionActive => 0x000F,
            DriveState::Fault => 0x0008,
        }
    }
    /// Decode from a statusword (host side), by the CiA 402 masks 0x4F / 0x6F.
    pub const fn from_statusword(sw: u16) -> Option<Self> {
        Some(match (sw & 0x4F, sw & 0x6F) {
            (0x00, _) => DriveState::NotReadyToSwitchOn,
            (0x40, _) => DriveState::SwitchOnDisabled,
            (_, 0x21) => DriveState::ReadyToSwitchOn,
            (_, 0x23) => DriveState::SwitchedOn,
            (_, 0x27) => DriveState::OperationEnabled,
            (_, 0x07) => DriveState::QuickStopActive,
            (0x0F, _) => DriveState::FaultReactionActive,
            (0x08, _) => DriveState::Fault,
            _ => return None,
        })
    }
}

/// Device-control commands coded in the controlword (bits 0–3, 7).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Command {
    /// `0xxx x110` (0x0006).
    Shutdown,
    /// `0xxx 0111` (0x0007) — also "disable operation" from Operation enabled.
    SwitchOn,
    /// `0xxx 1111` (0x000F).
    EnableOperation,
    /// `0xxx xx0x` (0x0000).
    DisableVoltage,
    /// `0xxx x01x` (0x0002).
    QuickStop,
    /// Bit 7 rising edge (0x0080).
    FaultReset,
}

impl Command {
    /// The canonical controlword.
    pub const fn controlword(self) -> u16 {
        match self {
            Command::Shutdown => 0x0006,
            Command::SwitchOn => 0x0007,
            Command::EnableOperation => 0x000F,
            Command::DisableVoltage => 0x0000,
            Command::QuickStop => 0x0002,
            Command::FaultReset => 0x0080,
        }
    }
    /// Decode bits 0–3 (bit 7 edges are handled by [`StateMachine`]).
    pub const fn decode(cw: u16) -> Command {
        if cw & 0x02 == 0 {
            Command::DisableVoltage
        } else if cw & 0x04 == 0 {
            Command::QuickStop
        } else if cw & 0x01 == 0 {
            Command::Shutdown
        } else if cw & 0x08 == 0 {
            Command::SwitchOn
        } else {
            Command::EnableOperation
        }
    }
}

/// The CiA 402 power drive system state machine (FSA) of one joint; the physical drive that owns
/// it is `firmware::drive::Drive`.
#[derive(Clone, Debug)]
pub struct StateMachine {
    state: DriveState,
    last_cw: u16,
    quick_stop_option: i16,
    fault_present: bool,
    mode: ModeOfOperation,
}

impl Default for StateMachine {
    fn default() -> Self {
        Self::new()
    }
}

impl StateMachine {
    /// A drive in Not ready to switch on, quick-stop option 2 (ramp, then Switch on disabled), no mode.
    pub const fn new() -> Self {
        StateMachine {
            state: DriveState::NotReadyToSwitchOn,
            last_cw: 0,
            quick_stop_option: 2,
            fault_present: false,
            mode: ModeOfOperation::None,
        }
    }

    /// Current state.
    pub fn state(&self) -> DriveState {
        self.state
    }

    /// Torque may be applied (Operation enabled, or Quick stop active while ramping down).
    pub fn power_enabled(&self) -> bool {
        matches!(
            self.state,
            DriveState::OperationEnabled
                | DriveState::QuickStopActive
                | DriveState::FaultReactionActive
        )
    }

    /// Set-points are followed: Operation enabled.
    pub fn follows_setpoint(&self) -> bool {
        self.state == DriveState::OperationEnabled
    }

    /// 0x605A write. Codes 5..=8 keep the drive in Quick stop active (transition 16 allowed).
    pub fn set_quick_stop_option(&mut self, code: i16) {
        self.quick_stop_option = code;
    }

    /// 0x6060 write.
    pub fn set_mode(&mut self, mode: ModeOfOperation) {
        self.mode = mode;
    }

    /// 0x6061.
    pub fn mode(&self) -> ModeOfOperation {
        self.mode
    }

    /// Statusword: state bits, plus bit 4 voltage enabled (`voltage`), bit 7 warning, bit 9 remote
    /// (always: controlled over CAN), bit 12 "drive follows target" in CSx modes when enabled.
    pub fn statusword(&self, voltage: bool, warning: bool) -> u16 {
        let mut sw = self.state.status_bits() | 1 << 9;
        if voltage {
            sw |= 1 << 4;
        }
        if warning {
            sw |= 1 << 7;
        }
        let csx = matches!(
            self.mode,
            ModeOfOperation::CyclicSyncPosition
                | ModeOfOperation::CyclicSyncVelocity
                | ModeOfOperation::CyclicSyncTorque
        );
        if csx && self.state == DriveState::OperationEnabled {
            sw |= 1 << 12;
        }
        sw
    }

    /// Transition 1: self-test done.
    pub fn power_up_done(&mut self) -> Option<u8> {
        (self.state == DriveState::NotReadyToSwitchOn).then(|| {
            self.state = DriveState::SwitchOnDisabled;
            1
        })
    }

    /// Transition 13: a fault was detected (from any state but Fault / Fault reaction active).
    pub fn fault(&mut self) -> Option<u8> {
        self.fault_present = true;
        match self.state {
            DriveState::Fault | DriveState::FaultReactionActive => None,
            _ => {
                self.state = DriveState::FaultReactionActive;
                Some(13)
            }
        }
    }

    /// The fault condition went away (a fault reset may now succeed).
    pub fn clear_fault_condition(&mut self) {
        self.fault_present = false;
    }

    /// Transition 14: fault reaction (e.g. brake, torque off) complete.
    pub fn fault_reaction_done(&mut self) -> Option<u8> {
        (self.state == DriveState::FaultReactionActive).then(|| {
            self.state = DriveState::Fault;
            14
        })
    }

    /// Transition 12 after the quick-stop ramp when the option code is 1..=4 (else stay, Quick stop active).
    pub fn quick_stop_done(&mut self) -> Option<u8> {
        (self.state == DriveState::QuickStopActive && (1..=4).contains(&self.quick_stop_option))
            .then(|| {
                self.state = DriveState::SwitchOnDisabled;
                12
            })
    }

    /// A controlword was written: apply the transition it commands; returns its number (CiA 402
    /// figure 8), or `None` if it commands nothing in this state. "Switch on + enable operation"
    /// (0x000F) from Ready to switch on performs 3 and 4 and returns 4.
    pub fn handle_controlword(&mut self, cw: u16) -> Option<u8> {
        let rising_reset = cw & 0x80 != 0 && self.last_cw & 0x80 == 0;
        self.last_cw = cw;
        use DriveState as S;
        if self.state == S::Fault {
            if rising_reset && !self.fault_present {
                self.state = S::SwitchOnDisabled;
                return Some(15);
            }
            return None;
        }
        if cw & 0x80 != 0 {
            return None; // fault-reset bit held outside Fault: no other command is decoded
        }
        let (to, t) = match (self.state, Command::decode(cw)) {
            (S::SwitchOnDisabled, Command::Shutdown) => (S::ReadyToSwitchOn, 2),
            (S::ReadyToSwitchOn, Command::SwitchOn) => (S::SwitchedOn, 3),
            (S::ReadyToSwitchOn, Command::EnableOperation) => (S::OperationEnabled, 4),
            (S::SwitchedOn, Command::EnableOperation) => (S::OperationEnabled, 4),
            (S::OperationEnabled, Command::SwitchOn) => (S::SwitchedOn, 5),
            (S::SwitchedOn, Command::Shutdown) => (S::ReadyToSwitchOn, 6),
            (S::ReadyToSwitchOn, Command::QuickStop | Command::DisableVoltage) => {
                (S::SwitchOnDisabled, 7)
            }
            (S::OperationEnabled, Command::Shutdown) => (S::ReadyToSwitchOn, 8),
            (S::OperationEnabled, Command::DisableVoltage) => (S::SwitchOnDisabled, 9),
            (S::SwitchedOn, Command::QuickStop | Command::DisableVoltage) => {
                (S::SwitchOnDisabled, 10)
            }
            (S::OperationEnabled, Command::QuickStop) => (S::QuickStopActive, 11),
            (S::QuickStopActive, Command::DisableVoltage) => (S::SwitchOnDisabled, 12),
            (S::QuickStopActive, Command::EnableOperation)
                if (5..=8).contains(&self.quick_stop_option) =>
            {
                (S::OperationEnabled, 16)
            }
            _ => return None,
        };
        self.state = to;
        Some(t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use DriveState as S;

    #[test]
    fn all_transitions() {
        let mut d = StateMachine::new();
        assert_eq!(d.handle_controlword(0x06), None, "nothing before self test");
        assert_eq!(d.power_up_done(), Some(1));
        let steps: [(u16, u8, DriveState); 12] = [
            (0x06, 2, S::ReadyToSwitchOn),
            (0x07, 3, S::SwitchedOn),
            (0x0F, 4, S::OperationEnabled),
            (0x07, 5, S::SwitchedOn),
            (0x06, 6, S::ReadyToSwitchOn),
            (0x00, 7, S::SwitchOnDisabled),
            (0x06, 2, S::ReadyToSwitchOn),
            (0x0F, 4, S::OperationEnabled),
            (0x06, 8, S::ReadyToSwitchOn),
            (0x0F, 4, S::OperationEnabled),
            (0x00, 9, S::SwitchOnDisabled),
            (0x06, 2, S::ReadyToSwitchOn),
        ];
        for (cw, t, s) in steps {
            assert_eq!(d.handle_controlword(cw), Some(t), "cw {cw:#x}");
            assert_eq!(d.state(), s);
            assert_eq!(
                DriveState::from_statusword(d.statusword(true, false)),
                Some(s)
            );
        }
        assert_eq!(d.handle_controlword(0x07), Some(3));
        assert_eq!(d.handle_controlword(0x02), Some(10));
        d.handle_controlword(0x06);
        d.handle_controlword(0x0F);
        assert_eq!(d.handle_controlword(0x02), Some(11));
        assert_eq!(d.state(), S::QuickStopActive);
        assert_eq!(
            d.handle_controlword(0x0F),
            None,
            "option 2: no transition 16"
        );
        assert_eq!(d.quick_stop_done(), Some(12));
        d.set_quick_stop_option(6);
        d.handle_controlword(0x06);
        d.handle_controlword(0x0F);
        d.handle_controlword(0x02);
        assert_eq!(d.quick_stop_done(), None, "option 6 stays in quick stop");
        assert_eq!(d.handle_controlword(0x0F), Some(16));
        d.handle_controlword(0x02);
        assert_eq!(d.handle_controlword(0x00), Some(12));
        // Fault path.
        d.handle_controlword(0x06);
        d.handle_controlword(0x0F);
        assert_eq!(d.fault(), Some(13));
        assert_eq!(
            d.handle_controlword(0x06),
            None,
            "commands ignored in fault reaction"
        );
        assert_eq!(d.fault_reaction_done(), Some(14));
        assert_eq!(d.statusword(false, false) & 0x4F, 0x08);
        assert_eq!(d.handle_controlword(0x80), None, "fault still present");
        d.clear_fault_condition();
        assert_eq!(d.handle_controlword(0x80), None, "needs a rising edge");
        d.handle_controlword(0x00);
        assert_eq!(d.handle_controlword(0x80), Some(15));
        assert_eq!(d.state(), S::SwitchOnDisabled);
    }

    #[test]
    fn statusword_bits_and_modes() {
        let mut d = StateMachine::new();
        d.power_up_done();
        d.set_mode(ModeOfOperation::from_i8(10));
        assert_eq!(d.mode(), ModeOfOperation::CyclicSyncTorque);
        d.handle_controlword(0x06);
        d.handle_controlword(0x0F);
        assert_eq!(d.statusword(true, false), 0x1237);
        assert_eq!(ModeOfOperation::from_i8(-3), ModeOfOperation::Unknown(-3));
        assert_eq!(Command::decode(0x000F), Command::EnableOperation);
        for c in [
            Command::Shutdown,
            Command::SwitchOn,
            Command::EnableOperation,
            Command::DisableVoltage,
            Command::QuickStop,
        ] {
            assert_eq!(Command::decode(c.controlword()), c);
        }
    }
}
