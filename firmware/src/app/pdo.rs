//! The PDO exchange: RPDO1 in (default: the torque group frame of `protocol::pdo`, target torque
//! 0x6071 and/or controlword 0x6040), latched and applied at SYNC (transmission type 1); TPDO1 out
//! on SYNC (default: position 0x6064, velocity 0x606C, sampled from the encoder just before).

use protocol::emcy;
use protocol::pdo::{MappingEntry, RpdoLatch, TpdoTrigger, TransmissionType};
use protocol::record;
use protocol::time::Instant;
use protocol::wire::CanFrame;

use super::Module;
use crate::hal::{Actuator, CanPort, Encoder, InputPin, NorFlash, OutputPin};
use crate::od::{self, Change, Dict, status};

impl<C, I, O, F, A, E> Module<C, I, O, F, A, E>
where
    C: CanPort,
    I: InputPin,
    O: OutputPin,
    F: NorFlash,
    A: Actuator,
    E: Encoder,
{
    /// The RPDO1 / TPDO1 objects from the dictionary's communication and mapping parameters
    /// (disabled: none).
    pub(super) fn rebuild_pdos(&mut self) {
        let d = &self.dict;
        self.rpdo = (d.rpdo_cob & od::PDO_DISABLED == 0)
            .then(|| Dict::<F>::mapping(&d.rpdo_map, d.rpdo_count).ok())
            .flatten()
            .map(|m| {
                let t = TransmissionType::from_u8(d.rpdo_type);
                ((d.rpdo_cob & 0x7FF) as u16, m, RpdoLatch::new(t))
            });
        self.tpdo = (d.tpdo_cob & od::PDO_DISABLED == 0)
            .then(|| Dict::<F>::mapping(&d.tpdo_map, d.tpdo_count).ok())
            .flatten()
            .map(|m| {
                let t = TransmissionType::from_u8(d.tpdo_type);
                ((d.tpdo_cob & 0x7FF) as u16, m, TpdoTrigger::new(t))
            });
    }

    /// A received (latched) RPDO1: its target torque and controlword go to the drive; a frame
    /// of the wrong length raises EMCY 0x8210.
    pub(super) fn apply_rpdo(&mut self, now: Instant, data: &[u8]) {
        let Some((_, m, _)) = self.rpdo.as_ref() else {
            return;
        };
        let mut values = [0u64; 8];
        let n = m.entries().len();
        if m.unpack(data, &mut values[..n]).is_err() {
            self.emcy(emcy::code::PDO_LENGTH, emcy::register::COMMUNICATION, 0);
            return;
        }
        let mut entries = [MappingEntry::from_u32(0); 8];
        entries[..n].copy_from_slice(m.entries());
        let (mut controlword, mut torque) = (false, false);
        for (e, v) in entries[..n].iter().zip(values) {
            match (e.index, e.sub) {
                (od::TARGET_TORQUE, 0) => {
                    self.dict.target_torque = v as u16 as i16;
                    torque = true;
                }
                // A refused switch-on from a PDO is dropped (no answer to give).
                (od::CONTROLWORD, 0) => controlword |= self.dict.controlword(v as u16).is_ok(),
                _ => {}
            }
        }
        // The drive follows the controlword before it takes the torque of the same frame.
        if controlword {
            self.apply(Change::Controlword, now);
        }
        if torque {
            self.apply(Change::TargetTorque, now);
        }
    }

    /// SYNC in operational: sample the encoder, apply the latched RPDO, send TPDO1 if due.
    pub(super) fn on_sync(&mut self, now: Instant) {
        self.sample();
        if let Some((_, _, latch)) = self.rpdo.as_mut()
            && let Some((data, len)) = latch.on_sync()
        {
            self.apply_rpdo(now, &data[..usize::from(len)]);
        }
        let due = self
            .tpdo
            .as_mut()
            .is_some_and(|(_, _, trig)| trig.on_sync());
        let frame = match self.tpdo.as_ref() {
            Some((cob_id, m, _)) if due => {
                let mut values = [0u64; 8];
                let n = m.entries().len();
                for (v, e) in values.iter_mut().zip(m.entries()) {
                    *v = self.dict.pdo_value(*e);
                }
                let mut out = [0u8; 8];
                match m.pack(&values[..n], &mut out) {
                    Ok(len) => CanFrame::new_standard(*cob_id, &out[..len]),
                    Err(_) => None,
                }
            }
            _ => None,
        };
        self.queue(frame);
    }

    /// Encoder → 0x6064 / 0x606C.
    pub(super) fn sample(&mut self) {
        let Some(d) = self.drive.as_mut() else { return };
        // 0x6064 is in encoder increments (0x2006 per revolution): back from the drive's q.
        let q = match d.position() {
            Ok(q) => q,
            Err(_) => {
                self.dict.status |= status::HARDWARE;
                return;
            }
        };
        let cpr = d.encoder().counts_per_rev();
        let counts = match d.limits().map(|l| l.joint_type) {
            Some(record::JointType::Prismatic) => f64::from(q) * f64::from(cpr),
            _ => f64::from(q) / core::f64::consts::TAU * f64::from(cpr),
        };
        self.dict.position = round_i32(counts);
        let v = d.velocity().ok().flatten().unwrap_or(0.0);
        let vc = match d.limits().map(|l| l.joint_type) {
            Some(record::JointType::Prismatic) => f64::from(v) * f64::from(cpr),
            _ => f64::from(v) / core::f64::consts::TAU * f64::from(cpr),
        };
        self.dict.velocity = round_i32(vc);
    }
}

/// `x` rounded to the nearest integer (halves away from zero), saturated at the `i32` range.
pub(super) fn round_i32(x: f64) -> i32 {
    let r = if x >= 0.0 { x + 0.5 } else { x - 0.5 };
    r.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}
