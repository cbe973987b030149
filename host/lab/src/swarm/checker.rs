//! The invariant checker of the swarm campaign — outside the code under test.
//!
//! It never asks the master: it is a device of the simulated world that samples every module's
//! drive (CiA 402 state from the firmware, the power stage's effective current from the
//! simulated hardware) every [`SAMPLE`] of virtual time, and reads the modules' flash images
//! with its own reader of the record store's slot format (`firmware::storage` layout: magic,
//! sequence, length, data CRC-32, header CRC-32 — re-implemented here, not called) and
//! `protocol::record::decode`. A record is *valid* for the checker when it decodes, passes
//! `protocol::record::validate`, and is physically plausible by the checker's own limits
//! ([`plausible`]).
//!
//! When torque appears on any joint (an *enable episode* starts), the checker decodes every
//! module's flash at that instant; the campaign later compares those records with the records
//! the master built the model from that was in force (invariant 1).

use std::cell::RefCell;
use std::rc::Rc;

use crc::{CRC_32_ISO_HDLC, Crc};
use protocol::cia402::DriveState;
use protocol::record::{self, ModuleBody, ModuleRecord};
use protocol::time::{Duration, Instant};
use sim::assembly::SIM_LAYOUT;
use sim::module::ModuleHandle;
use sim::world::{Device, DeviceCtx};

/// Sampling period of the drive observer.
pub const SAMPLE: Duration = Duration::from_micros(100);
/// Largest plausible |length| (D-H a, p, n, centre of mass), m.
pub const MAX_LENGTH_M: f32 = 10.0;
/// Largest plausible mass of one part, kg.
pub const MAX_MASS_KG: f32 = 1000.0;

const MAGIC: u32 = 0x5352_524D;
const HEADER_SPACE: usize = 32;
const CRC32: Crc<u32> = Crc::<u32>::new(&CRC_32_ISO_HDLC);

/// Why one of the two flash slots holds no record for the checker.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SlotFault {
    /// The slot's header lies outside the flash image.
    #[error("outside the flash")]
    OutsideFlash,
    /// The header is erased (all 0xFF).
    #[error("blank")]
    Blank,
    /// The header's magic word is not the store's.
    #[error("magic {0:#010x}")]
    Magic(u32),
    /// The header's own CRC-32 does not match.
    #[error("header CRC")]
    HeaderCrc,
    /// The stored length exceeds the slot's capacity, bytes.
    #[error("length {0}")]
    Length(usize),
    /// The data lies outside the flash image.
    #[error("data outside the flash")]
    DataOutsideFlash,
    /// The data's CRC-32 does not match the header's.
    #[error("data CRC")]
    DataCrc,
}

/// Neither slot holds a committed record: what was wrong with each (slot index, fault).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
#[error("{}", .0.iter().map(|(slot, f)| format!("slot {slot}: {f}")).collect::<Vec<_>>().join(", "))]
pub struct NoCommittedSlot(pub Vec<(u32, SlotFault)>);

/// Fields outside the checker's plausibility limits, with their values (see [`plausible`]).
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
#[error("{}", .0.iter().map(|(what, v)| format!("{what} = {v}")).collect::<Vec<_>>().join(", "))]
pub struct Implausible(pub Vec<(String, f32)>);

/// Why a flash image has no record that is valid for the checker.
#[derive(Clone, Debug, PartialEq, thiserror::Error)]
pub enum Rejection {
    /// No slot holds committed bytes.
    #[error("{0}")]
    NoSlot(NoCommittedSlot),
    /// The committed bytes do not decode.
    #[error("does not decode: {0}")]
    Decode(record::DecodeError),
    /// The record fails `protocol::record::validate`.
    #[error("invalid: {0}")]
    Invalid(record::ValidationError),
    /// The record fails the checker's own limits.
    #[error("implausible: {0}")]
    Implausible(Implausible),
}

/// The committed record bytes of a flash image (newest valid slot), by the checker's own reader.
pub fn stored_bytes(flash: &[u8]) -> Result<Vec<u8>, NoCommittedSlot> {
    let mut best: Option<(u32, Vec<u8>)> = None;
    let mut faults = Vec::new();
    for slot in 0..2u32 {
        let base = (SIM_LAYOUT.record_base + slot * SIM_LAYOUT.record_slot) as usize;
        let cap = SIM_LAYOUT.record_slot as usize - HEADER_SPACE;
        let Some(h) = flash.get(base..base + 20) else {
            faults.push((slot, SlotFault::OutsideFlash));
            continue;
        };
        let word = |i: usize| u32::from_le_bytes([h[i], h[i + 1], h[i + 2], h[i + 3]]);
        if h.iter().all(|&b| b == 0xFF) {
            faults.push((slot, SlotFault::Blank));
            continue;
        }
        if word(0) != MAGIC {
            faults.push((slot, SlotFault::Magic(word(0))));
            continue;
        }
        if CRC32.checksum(&h[..16]) != word(16) {
            faults.push((slot, SlotFault::HeaderCrc));
            continue;
        }
        let len = word(8) as usize;
        if len > cap {
            faults.push((slot, SlotFault::Length(len)));
            continue;
        }
        let Some(data) = flash.get(base + HEADER_SPACE..base + HEADER_SPACE + len) else {
            faults.push((slot, SlotFault::DataOutsideFlash));
            continue;
        };
        if CRC32.checksum(data) != word(12) {
            faults.push((slot, SlotFault::DataCrc));
            continue;
        }
        let seq = word(4);
        if best.as_ref().is_none_or(|(s, _)| seq > *s) {
            best = Some((seq, data.to_vec()));
        }
    }
    best.map(|(_, d)| d).ok_or(NoCommittedSlot(faults))
}

/// Physically plausible by the checker's own limits: every real finite, |lengths| ≤
/// [`MAX_LENGTH_M`], masses in [0, [`MAX_MASS_KG`]].
pub fn plausible(r: &ModuleRecord) -> Result<(), Implausible> {
    let mut bad = Vec::new();
    let mut len = |what: &str, v: f32| {
        if !v.is_finite() || v.abs() > MAX_LENGTH_M {
            bad.push((what.to_string(), v));
        }
    };
    let mut masses: Vec<(String, f32)> = Vec::new();
    match &r.body {
        ModuleBody::Joint(j) => {
            for (name, p) in [("proximal", &j.proximal), ("distal", &j.distal)] {
                len(&format!("{name}.a"), p.kinematics.a);
                len(&format!("{name}.p"), p.kinematics.p);
                len(&format!("{name}.n"), p.kinematics.n);
                for (i, c) in p.mass.com.iter().enumerate() {
                    len(&format!("{name}.com[{i}]"), *c);
                }
                masses.push((format!("{name}.mass"), p.mass.mass));
            }
        }
        ModuleBody::Link(l) | ModuleBody::EndEffector(l) => {
            len("a", l.a);
            len("p", l.p);
            len("n", l.n);
            for (i, c) in l.mass.com.iter().enumerate() {
                len(&format!("com[{i}]"), *c);
            }
            masses.push(("mass".into(), l.mass.mass));
        }
    }
    for (what, m) in masses {
        if !(m.is_finite() && (0.0..=MAX_MASS_KG).contains(&m)) {
            bad.push((what, m));
        }
    }
    if bad.is_empty() {
        Ok(())
    } else {
        Err(Implausible(bad))
    }
}

/// The record of a flash image if it is valid for the checker, else why not.
pub fn valid_record(flash: &[u8]) -> Result<ModuleRecord, Rejection> {
    let bytes = stored_bytes(flash).map_err(Rejection::NoSlot)?;
    let r = record::decode(&bytes).map_err(Rejection::Decode)?;
    record::validate(&r).map_err(Rejection::Invalid)?;
    plausible(&r).map_err(Rejection::Implausible)?;
    Ok(r)
}

/// Torque appeared at `time`; every module's flash as the checker read it then.
#[derive(Clone, Debug)]
pub struct Episode {
    /// First sample with torque.
    pub time: Instant,
    /// Chain indices of the modules with torque (or Operation Enabled) at that sample.
    pub modules: Vec<usize>,
    /// Per module (chain order): its valid record, or why it has none.
    pub records: Vec<Result<ModuleRecord, Rejection>>,
}

/// What the checker saw.
#[derive(Clone, Debug, Default)]
pub struct Observations {
    /// Enable episodes, in time order.
    pub episodes: Vec<Episode>,
    /// Samples taken.
    pub samples: u64,
    /// Last sample with torque on some joint.
    pub last_torque: Option<Instant>,
}

/// The observer device (see the module documentation).
pub struct DriveObserver {
    modules: Vec<Rc<ModuleHandle>>,
    log: Rc<RefCell<Observations>>,
    active: bool,
}

impl DriveObserver {
    /// Observes `modules` (chain order); the log is shared with the returned handle.
    pub fn new(modules: Vec<Rc<ModuleHandle>>) -> (DriveObserver, Rc<RefCell<Observations>>) {
        let log = Rc::new(RefCell::new(Observations::default()));
        (
            DriveObserver {
                modules,
                log: log.clone(),
                active: false,
            },
            log,
        )
    }
}

impl Device for DriveObserver {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        let on: Vec<usize> = self
            .modules
            .iter()
            .enumerate()
            .filter(|(_, m)| {
                let s = m.snapshot();
                let torque = m
                    .joint
                    .as_ref()
                    .is_some_and(|c| c.get().effective_current() != 0.0);
                torque || (s.powered && s.drive == DriveState::OperationEnabled)
            })
            .map(|(k, _)| k)
            .collect();
        let mut log = self.log.borrow_mut();
        log.samples += 1;
        if !on.is_empty() {
            log.last_torque = Some(now);
            if !self.active {
                let records = self
                    .modules
                    .iter()
                    .map(|m| valid_record(m.flash.0.borrow().bytes()))
                    .collect();
                log.episodes.push(Episode {
                    time: now,
                    modules: on.clone(),
                    records,
                });
            }
        }
        self.active = !on.is_empty();
        Some(now + SAMPLE)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use firmware::storage::RecordStore;
    use sim::module::ModuleFlash;

    fn store(flash: &mut ModuleFlash, data: &[u8]) {
        let mut s =
            RecordStore::new(flash, SIM_LAYOUT.record_base, SIM_LAYOUT.record_slot).unwrap();
        s.store(data).unwrap();
    }

    /// The checker's own reader agrees with the firmware's store on committed records, takes the
    /// newest slot, and falls back to the older one when the newest one's data is damaged.
    #[test]
    fn own_reader_finds_the_newest_committed_record() {
        let mut f = ModuleFlash::new(sim::assembly::SIM_FLASH_SECTORS);
        let blank = stored_bytes(f.bytes()).unwrap_err();
        assert_eq!(
            blank,
            NoCommittedSlot(vec![(0, SlotFault::Blank), (1, SlotFault::Blank)])
        );
        assert_eq!(blank.to_string(), "slot 0: blank, slot 1: blank");
        store(&mut f, b"first record!!");
        assert_eq!(stored_bytes(f.bytes()).unwrap(), b"first record!!");
        store(&mut f, b"second one");
        assert_eq!(stored_bytes(f.bytes()).unwrap(), b"second one");
        // Damage the newest slot's data: the old one is what a reboot would load.
        let newest = (0..2)
            .map(|s| SIM_LAYOUT.record_base as usize + s * SIM_LAYOUT.record_slot as usize)
            .find(|&b| &f.bytes()[b + HEADER_SPACE..b + HEADER_SPACE + 10] == b"second one")
            .unwrap();
        f.bytes_mut()[newest + HEADER_SPACE] ^= 0x01;
        assert_eq!(stored_bytes(f.bytes()).unwrap(), b"first record!!");
    }

    #[test]
    fn plausibility_refuses_absurd_lengths_and_masses() {
        let file = modrob_records::characterization::CharacterizationFile::load(
            std::path::Path::new(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../../data/modules/schunk-lwa4p.toml"
            )),
        )
        .unwrap();
        for m in file.modules() {
            assert_eq!(plausible(&m.record), Ok(()), "{}", m.name);
            let mut r = m.record.clone();
            match &mut r.body {
                ModuleBody::Joint(j) => j.distal.kinematics.a = 3e38,
                ModuleBody::Link(l) | ModuleBody::EndEffector(l) => l.a = 3e38,
            }
            let field = if matches!(r.body, ModuleBody::Joint(_)) {
                "distal.a"
            } else {
                "a"
            };
            let e = plausible(&r).unwrap_err();
            assert_eq!(e, Implausible(vec![(field.into(), 3e38)]), "{}", m.name);
            assert_eq!(
                e.to_string(),
                format!("{field} = 300000000000000000000000000000000000000")
            );
            let mut r = m.record.clone();
            match &mut r.body {
                ModuleBody::Joint(j) => j.proximal.mass.mass = 1001.0,
                ModuleBody::Link(l) | ModuleBody::EndEffector(l) => l.mass.mass = f32::NAN,
            }
            let e = plausible(&r).unwrap_err();
            assert_eq!(e.0.len(), 1, "{}: {e}", m.name);
            assert!(e.0[0].0.ends_with("mass"), "{}: {e}", m.name);
        }
    }
}
