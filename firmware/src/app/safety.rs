//! The safety reactions: a fault (CiA 402 fault, zero current, brake, EMCY with the error
//! register), the safe stop, the drive's own faults (limits, encoder, command deadline), the
//! host heartbeat lost, and the torque path — the power stage follows the CiA 402 state, a target
//! torque 0x6071 (‰ of 0x6076, clamped to 0x6072) goes to the drive.

use protocol::cia402;
use protocol::cob::NodeId;
use protocol::emcy::{self, Emcy};
use protocol::time::Instant;

use super::Module;
use crate::drive::{DriveFault, DriveState};
use crate::hal::{Actuator, CanPort, Encoder, InputPin, NorFlash, OutputPin};
use crate::od::{self, status};

/// EMCY error code "RPDO timeout" (CiA 301 table 21): no torque command within the deadline.
pub const EMCY_RPDO_TIMEOUT: u16 = od::emcy_code::RPDO_TIMEOUT;
/// EMCY error code "communication, generic" used when leaving operational with the drive enabled.
pub const EMCY_STATE: u16 = od::emcy_code::STATE;

impl<C, I, O, F, A, E> Module<C, I, O, F, A, E>
where
    C: CanPort,
    I: InputPin,
    O: OutputPin,
    F: NorFlash,
    A: Actuator,
    E: Encoder,
{
    /// The power stage is on (the joint drive follows torque commands).
    pub(super) fn drive_enabled(&self) -> bool {
        self.drive
            .as_ref()
            .is_some_and(|d| d.state() == DriveState::Enabled)
    }

    /// Safe stop without a fault: zero current, brake, stage off; 0x6077 reads 0.
    pub(super) fn stop_drive(&mut self) {
        if let Some(d) = self.drive.as_mut() {
            let _ = d.stop();
        }
        self.last_command = None;
        self.dict.torque_actual = 0;
    }

    /// Safe stop with a CiA 402 fault and an EMCY.
    pub(super) fn fault(&mut self, f: DriveFault, code: u16, reg: u8) {
        self.fault_vendor(f, code, reg, [0; 5]);
    }

    /// [`Self::fault`] with the EMCY's manufacturer bytes.
    pub(super) fn fault_vendor(&mut self, f: DriveFault, code: u16, reg: u8, vendor: [u8; 5]) {
        if let Some(d) = self.drive.as_mut() {
            d.trip(f);
        }
        self.last_command = None;
        self.dict.torque_actual = 0;
        self.dict.cia.fault();
        self.dict.error_register |= reg | emcy::register::PROFILE | emcy::register::GENERIC;
        self.send_emcy(Emcy {
            error_code: code,
            error_register: self.dict.error_register,
            vendor,
        });
    }

    /// The CiA 402 fault and EMCY of a fault the drive latched by itself (limits, encoder).
    pub(super) fn drive_fault(&mut self, f: DriveFault) {
        match f {
            DriveFault::Limit(l, v) => {
                warn!("joint limit exceeded: CiA 402 fault");
                self.dict.status |= status::JOINT_LIMIT;
                self.fault_vendor(f, l.emcy_code(), 0, l.to_vendor(v));
            }
            DriveFault::Encoder => {
                self.dict.status |= status::HARDWARE;
                self.fault(f, emcy::code::SENSOR, 0);
            }
            DriveFault::CommandTimeout => {
                self.dict.status |= status::COMMAND_TIMEOUT;
                self.fault(
                    f,
                    od::emcy_code::RPDO_TIMEOUT,
                    emcy::register::COMMUNICATION,
                );
            }
            DriveFault::Actuator | DriveFault::External => {
                self.dict.status |= status::HARDWARE;
                self.fault(f, emcy::code::CURRENT_OUTPUT, emcy::register::CURRENT);
            }
        }
    }

    /// The host heartbeat (0x1016) timed out: an enabled drive faults (EMCY 0x8130 with the CiA
    /// 402 fault), a disabled one only reports it; a fault reset fails until it is back.
    pub(super) fn host_lost(&mut self, host: NodeId) {
        warn!("host heartbeat (node {}) lost", host.get());
        self.dict.host_lost = true;
        self.dict.status |= status::HEARTBEAT_LOST;
        if self.drive_enabled() || self.dict.cia.power_enabled() {
            self.fault(
                DriveFault::External,
                emcy::code::HEARTBEAT,
                emcy::register::COMMUNICATION,
            );
        } else {
            self.emcy(emcy::code::HEARTBEAT, emcy::register::COMMUNICATION, 0);
        }
    }

    /// Follow the CiA 402 state with the power stage.
    pub(super) fn sync_drive(&mut self, now: Instant) {
        let want = self.dict.cia.power_enabled();
        if self.dict.cia.state() == cia402::DriveState::SwitchOnDisabled {
            // A fault reset went through (transition 15) or the drive was disabled.
            if let Some(d) = self.drive.as_mut() {
                d.clear_fault();
            }
            self.dict.status &=
                !(status::COMMAND_TIMEOUT | status::HEARTBEAT_LOST | status::JOINT_LIMIT);
            if !self.dict.host_lost {
                self.dict.error_register &=
                    !(emcy::register::PROFILE | emcy::register::COMMUNICATION);
            }
        }
        if want && !self.drive_enabled() {
            let r = match self.drive.as_mut() {
                Some(d) => d.enable(now).is_ok(),
                None => false,
            };
            if r {
                self.last_command = Some(now);
            } else {
                self.fault(DriveFault::Actuator, emcy::code::HARDWARE, 0);
                self.dict.status |= status::HARDWARE;
            }
        } else if !want && self.drive_enabled() {
            self.stop_drive();
        }
    }

    /// Apply 0x6071 to the drive.
    pub(super) fn command(&mut self, now: Instant) {
        if !self.dict.cia.follows_setpoint() || !self.drive_enabled() {
            return;
        }
        let rated = f64::from(self.rated_torque);
        let max = i32::from(self.dict.max_torque);
        let permille = i32::from(self.dict.target_torque).clamp(-max, max);
        let tau = od::nm_from_permille(permille, rated) as f32;
        let Some(d) = self.drive.as_mut() else { return };
        match d.command_torque(tau, now) {
            Ok(a) => {
                self.last_command = Some(now);
                self.dict.torque_actual = od::permille_from_nm(f64::from(a.torque), rated);
            }
            Err(_) => {
                let f = d.fault().unwrap_or(DriveFault::Actuator);
                self.drive_fault(f);
            }
        }
    }
}
