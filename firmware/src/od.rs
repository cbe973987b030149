//! The module's object dictionary: the data behind every object of the device profile's table
//! [`OBJECTS`] (which the SDO server checks every access against), read and written through
//! [`ObjectDictionary`]. The numbers — indices, status bits, the table — are
//! [`protocol::profile`], re-exported here. A committed write that the application must act on
//! (heartbeat, PDO, drive, program) is reported as a typed [`Change`]; the CiA 402 state is the
//! drive's ([`crate::drive::Cia402`]); the CiA 302-3 program objects are in [`program`].

use protocol::cia402::ModeOfOperation;
use protocol::cob::{self, NodeId};
use protocol::nmt::NmtState;
use protocol::od::{self as pod, AbortCode, ObjectDictionary};
use protocol::pdo::{MappingEntry, PdoMapping};
use protocol::record::{self, Identity, MAX_ENCODED_LEN, ModuleName};

pub use protocol::profile::*;

use crate::drive::{Cia402, SwitchOnRefused};
use crate::hal::NorFlash;
use crate::storage::RecordStore;
use crate::update::{DfuWriter, ImageHeader, UpdateLayout};

mod program;

/// What a committed write changed that the application must act on.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub(crate) enum Change {
    /// 0x1017: the producer heartbeat period.
    ProducerHeartbeat,
    /// 0x1016:1: the consumer heartbeat entry (the host's node-ID and timeout).
    ConsumerHeartbeat,
    /// 0x1400/0x1600/0x1800/0x1A00: a PDO's COB-ID, transmission type or mapping.
    Pdo,
    /// 0x6040: a controlword was accepted; the power stage follows the CiA 402 state.
    Controlword,
    /// 0x6071: a new target torque.
    TargetTorque,
    /// 0x1F51:1 ← stop: the program stopped for a download (torque off).
    ProgramStopped,
    /// 0x1F51:1 ← start (an image installs) or reset: the module resets.
    Reset,
}

/// The object dictionary's data: what every object of [`OBJECTS`] reads and writes.
pub(crate) struct Dict<F: NorFlash> {
    /// The device profile the module claims (from its record's kind at boot): which table it
    /// serves and its device type.
    pub(crate) profile: DeviceProfile,
    /// The node-ID (`None` before LSS gave one): 0x1014 is 0x80 + node-ID.
    pub(crate) node: Option<NodeId>,
    /// 0x1005 as last written (bit 31 is "don't care" for a SYNC consumer and reads back).
    pub(crate) sync_cob: u32,
    /// 0x1014 bit 31 clear: EMCYs are sent.
    pub(crate) emcy_valid: bool,
    pub(crate) store: Option<RecordStore<F>>,
    pub(crate) record: [u8; MAX_ENCODED_LEN],
    pub(crate) record_len: usize,
    pub(crate) staged: [u8; MAX_ENCODED_LEN],
    pub(crate) staged_len: usize,
    pub(crate) staged_ok: bool,
    pub(crate) small: [u8; 8],
    pub(crate) small_len: usize,
    pub(crate) identity: Identity,
    pub(crate) name: ModuleName,
    pub(crate) status: u32,
    pub(crate) error_register: u8,
    pub(crate) producer_ms: u16,
    pub(crate) consumer: u32,
    pub(crate) rpdo_cob: u32,
    pub(crate) rpdo_type: u8,
    pub(crate) rpdo_map: [u32; 4],
    pub(crate) rpdo_count: u8,
    pub(crate) tpdo_cob: u32,
    pub(crate) tpdo_type: u8,
    pub(crate) tpdo_map: [u32; 4],
    pub(crate) tpdo_count: u8,
    pub(crate) unlocked: bool,
    pub(crate) nmt: NmtState,
    /// The CiA 402 state: 0x6040, 0x6041, 0x6060/0x6061.
    pub(crate) cia: Cia402,
    pub(crate) torque_allowed: bool,
    pub(crate) target_torque: i16,
    pub(crate) max_torque: u16,
    pub(crate) rated_mnm: u32,
    pub(crate) torque_actual: i16,
    pub(crate) position: i32,
    pub(crate) velocity: i32,
    pub(crate) counts_per_rev: u32,
    /// 0x607D:1, :2 — the record's position limits in encoder counts.
    pub(crate) position_limits: [i32; 2],
    /// 0x607F — the record's velocity limit in counts/s.
    pub(crate) max_velocity: u32,
    pub(crate) rx_overruns: u32,
    /// The host heartbeat is lost: a fault reset cannot succeed until it is back.
    pub(crate) host_lost: bool,
    /// What the last committed SDO download changed, for the application to act on (one SDO
    /// frame commits at most one download).
    pub(crate) change: Option<Change>,
    /// Update slots ([`FlashLayout::update`]).
    pub(crate) update: Option<UpdateLayout>,
    /// 0x1F51: the application program runs (1) or is stopped for a download (0).
    pub(crate) program_running: bool,
    /// The 0x1F50 download in progress.
    pub(crate) dfu: DfuWriter,
    pub(crate) dfu_active: bool,
    /// A downloaded and verified image waiting for "start".
    pub(crate) dfu_ready: Option<ImageHeader>,
    /// 0x1F56:1 — software identification of the running image (0: none known).
    pub(crate) software_id: u32,
    /// 0x1F57:1 — flash status ([`flash_status`]).
    pub(crate) flash_status: u32,
}

fn le_value(b: &[u8]) -> u32 {
    let mut w = [0u8; 4];
    let n = b.len().min(4);
    w[..n].copy_from_slice(&b[..n]);
    u32::from_le_bytes(w)
}

impl<F: NorFlash> Dict<F> {
    /// The object table the SDO server checks every access against.
    pub(crate) fn objects(&self) -> &'static [pod::ObjectInfo] {
        self.profile.objects()
    }

    /// The EMCY CAN-ID, 0x80 + node-ID (the SDO server that reads it runs only with a node-ID).
    fn emcy_id(&self) -> u32 {
        self.node.map_or(0, |n| u32::from(cob::emcy(n)))
    }

    /// 0x1014: 0x80 + node-ID, bit 31 set while the EMCY is not valid.
    fn emcy_cob(&self) -> u32 {
        let id = self.emcy_id();
        if self.emcy_valid {
            id
        } else {
            id | EMCY_NOT_VALID
        }
    }

    /// Bytes of a readable value; `scratch` holds scalars.
    fn bytes<'a>(
        &'a self,
        index: u16,
        sub: u8,
        scratch: &'a mut [u8; 4],
    ) -> Result<&'a [u8], AbortCode> {
        let info = pod::find(self.objects(), index, sub)?;
        if !info.access.readable() {
            return Err(AbortCode::WriteOnly);
        }
        let v: u32 = match (index, sub) {
            (DEVICE_NAME, 0) => return Ok(self.name.as_bytes()),
            (RECORD, 0) => {
                if self.record_len == 0 {
                    return Err(AbortCode::NoData);
                }
                return Ok(&self.record[..self.record_len]);
            }
            (DEVICE_TYPE, 0) => self.profile.device_type(),
            (SYNC_COB_ID, 0) => self.sync_cob,
            (EMCY_COB_ID, 0) => self.emcy_cob(),
            (SUPPORTED_DRIVE_MODES, 0) => SUPPORTED_DRIVE_MODES_VALUE,
            (ERROR_REGISTER, 0) => u32::from(self.error_register),
            (STORE, 0) | (CONSUMER_HEARTBEAT, 0) => 1,
            (STORE, 1) => 1, // saves on command
            (CONSUMER_HEARTBEAT, 1) => self.consumer,
            (PRODUCER_HEARTBEAT, 0) => u32::from(self.producer_ms),
            (IDENTITY, 0) => 4,
            (IDENTITY, 1) => self.identity.vendor_id,
            (IDENTITY, 2) => self.identity.product_code,
            (IDENTITY, 3) => self.identity.revision,
            (IDENTITY, 4) => self.identity.serial,
            (RPDO1_COMM, 0) | (TPDO1_COMM, 0) => 2,
            (RPDO1_COMM, 1) => self.rpdo_cob,
            (RPDO1_COMM, 2) => u32::from(self.rpdo_type),
            (RPDO1_MAP, 0) => u32::from(self.rpdo_count),
            (RPDO1_MAP, s @ 1..=4) => self.rpdo_map[usize::from(s - 1)],
            (TPDO1_COMM, 1) => self.tpdo_cob,
            (TPDO1_COMM, 2) => u32::from(self.tpdo_type),
            (TPDO1_MAP, 0) => u32::from(self.tpdo_count),
            (TPDO1_MAP, s @ 1..=4) => self.tpdo_map[usize::from(s - 1)],
            (RECORD_CRC, 0) => {
                if self.record_len >= record::CRC_LEN {
                    le_value(&self.record[self.record_len - record::CRC_LEN..self.record_len])
                } else {
                    0
                }
            }
            (RECORD_VERSION, 0) => {
                if self.record_len > 0 {
                    u32::from(self.record[0])
                } else {
                    0
                }
            }
            (UNLOCK, 0) => u32::from(self.unlocked),
            (PROGRAM_DATA, 0)
            | (PROGRAM_CONTROL, 0)
            | (PROGRAM_SOFTWARE_ID, 0)
            | (FLASH_STATUS, 0) => 1,
            (PROGRAM_CONTROL, 1) => u32::from(self.program_running),
            (PROGRAM_SOFTWARE_ID, 1) => self.software_id,
            (FLASH_STATUS, 1) => self.flash_status(),
            (STATUS, 0) => self.status,
            (RX_OVERRUNS, 0) => self.rx_overruns,
            (COUNTS_PER_REV, 0) => self.counts_per_rev,
            (CONTROLWORD, 0) => u32::from(self.cia.controlword()),
            (STATUSWORD, 0) => u32::from(self.statusword()),
            (MODES_OF_OPERATION, 0) | (MODES_OF_OPERATION_DISPLAY, 0) => {
                self.cia.mode().to_i8() as u8 as u32
            }
            (POSITION_ACTUAL, 0) => self.position as u32,
            (VELOCITY_ACTUAL, 0) => self.velocity as u32,
            (TARGET_TORQUE, 0) => self.target_torque as u16 as u32,
            (MAX_TORQUE, 0) => u32::from(self.max_torque),
            (MOTOR_RATED_TORQUE, 0) => self.rated_mnm,
            (TORQUE_ACTUAL, 0) => self.torque_actual as u16 as u32,
            (SOFTWARE_POSITION_LIMIT, 0) => 2,
            (SOFTWARE_POSITION_LIMIT, 1) => self.position_limits[0] as u32,
            (SOFTWARE_POSITION_LIMIT, 2) => self.position_limits[1] as u32,
            (MAX_PROFILE_VELOCITY, 0) => self.max_velocity,
            _ => return Err(AbortCode::NoObject),
        };
        let n = info.data_type.size().unwrap_or(4).min(4);
        *scratch = v.to_le_bytes();
        Ok(&scratch[..n])
    }

    pub(crate) fn statusword(&self) -> u16 {
        let warning = self.status & (status::HEARTBEAT_LOST | status::COMMAND_TIMEOUT) != 0;
        self.cia.statusword(warning)
    }

    /// Value of a mapped object as a PDO value (low bits).
    pub(crate) fn pdo_value(&self, e: MappingEntry) -> u64 {
        let mut s = [0u8; 4];
        match self.bytes(e.index, e.sub, &mut s) {
            Ok(b) => u64::from(le_value(b)),
            Err(_) => 0,
        }
    }

    pub(crate) fn mapping(map: &[u32; 4], count: u8) -> Result<PdoMapping, AbortCode> {
        let n = usize::from(count);
        if n > 4 {
            return Err(AbortCode::ValueTooHigh);
        }
        let mut e = [MappingEntry::from_u32(0); 4];
        for (d, s) in e.iter_mut().zip(map.iter()) {
            *d = MappingEntry::from_u32(*s);
        }
        PdoMapping::new(&e[..n]).map_err(|err| err.abort_code())
    }

    /// Check that `m` maps only PDO-mappable objects with matching lengths (`rx`: also writable).
    fn check_mapping(
        objects: &[pod::ObjectInfo],
        m: &PdoMapping,
        rx: bool,
    ) -> Result<(), AbortCode> {
        for e in m.entries() {
            if e.is_dummy() {
                if !rx {
                    return Err(AbortCode::NotMappable);
                }
                continue;
            }
            let info = pod::find(objects, e.index, e.sub)?;
            let ok_access = if rx {
                info.access.writable()
            } else {
                info.access.readable()
            };
            let bits = info.data_type.size().map(|s| s * 8);
            if !info.pdo_mappable || !ok_access || bits != Some(usize::from(e.bits)) {
                return Err(AbortCode::NotMappable);
            }
        }
        Ok(())
    }

    /// Commit a finished scalar download; returns what it changed for the application.
    fn write_scalar(
        &mut self,
        index: u16,
        sub: u8,
        data: &[u8],
    ) -> Result<Option<Change>, AbortCode> {
        let info = pod::find(self.objects(), index, sub)?;
        let size = info.data_type.size().unwrap_or(0);
        if data.len() > size {
            return Err(AbortCode::LengthTooHigh);
        }
        if data.len() < size {
            return Err(AbortCode::LengthTooLow);
        }
        let v = le_value(data);
        match (index, sub) {
            (STORE, 1) => {
                if v != SAVE_SIGNATURE {
                    return Err(AbortCode::CannotStore);
                }
                self.save().map(|()| None)
            }
            (CONSUMER_HEARTBEAT, 1) => {
                let node = (v >> 16) as u8;
                if v & 0xFF00_0000 != 0 || (v & 0xFFFF != 0 && NodeId::new(node).is_none()) {
                    return Err(AbortCode::InvalidValue);
                }
                self.consumer = v;
                Ok(Some(Change::ConsumerHeartbeat))
            }
            (SYNC_COB_ID, 0) => {
                // A SYNC consumer on the pre-defined CAN-ID only: no producing (bit 30), no
                // 29-bit ID, no other CAN-ID. Bit 31 is "don't care" and reads back.
                if v & !EMCY_NOT_VALID != SYNC_COB_ID_VALUE {
                    return Err(AbortCode::InvalidValue);
                }
                self.sync_cob = v;
                Ok(None)
            }
            (EMCY_COB_ID, 0) => {
                // The EMCY CAN-ID is fixed at 0x80 + node-ID; only bit 31 (valid) may change.
                if v & !EMCY_NOT_VALID != self.emcy_id() {
                    return Err(AbortCode::InvalidValue);
                }
                self.emcy_valid = v & EMCY_NOT_VALID == 0;
                Ok(None)
            }
            (PRODUCER_HEARTBEAT, 0) => {
                self.producer_ms = v as u16;
                Ok(Some(Change::ProducerHeartbeat))
            }
            (RPDO1_COMM, 1) => {
                self.rpdo_cob = v;
                Ok(Some(Change::Pdo))
            }
            (RPDO1_COMM, 2) => {
                self.rpdo_type = v as u8;
                Ok(Some(Change::Pdo))
            }
            (TPDO1_COMM, 1) => {
                self.tpdo_cob = v;
                Ok(Some(Change::Pdo))
            }
            (TPDO1_COMM, 2) => {
                self.tpdo_type = v as u8;
                Ok(Some(Change::Pdo))
            }
            (RPDO1_MAP, 0) => {
                let m = Self::mapping(&self.rpdo_map, v as u8)?;
                Self::check_mapping(self.objects(), &m, true)?;
                self.rpdo_count = v as u8;
                Ok(Some(Change::Pdo))
            }
            (TPDO1_MAP, 0) => {
                let m = Self::mapping(&self.tpdo_map, v as u8)?;
                Self::check_mapping(self.objects(), &m, false)?;
                self.tpdo_count = v as u8;
                Ok(Some(Change::Pdo))
            }
            (RPDO1_MAP, s @ 1..=4) | (TPDO1_MAP, s @ 1..=4) => {
                let count = if index == RPDO1_MAP {
                    self.rpdo_count
                } else {
                    self.tpdo_count
                };
                if count != 0 {
                    // CiA 301: entries change only while sub 0 is 0.
                    return Err(AbortCode::UnsupportedAccess);
                }
                let map = if index == RPDO1_MAP {
                    &mut self.rpdo_map
                } else {
                    &mut self.tpdo_map
                };
                map[usize::from(s - 1)] = v;
                Ok(None)
            }
            (UNLOCK, 0) => {
                if self.nmt != NmtState::PreOperational {
                    return Err(AbortCode::CannotStoreDeviceState);
                }
                self.unlocked = v == UNLOCK_KEY;
                if self.unlocked {
                    self.status |= status::UNLOCKED;
                } else {
                    self.staged_ok = false;
                    self.status &= !status::UNLOCKED;
                }
                Ok(None)
            }
            (CONTROLWORD, 0) => self
                .controlword(v as u16)
                .map(Some)
                .map_err(|SwitchOnRefused| AbortCode::CannotStoreDeviceState),
            (MODES_OF_OPERATION, 0) => {
                let mode = ModeOfOperation::from_i8(v as u8 as i8);
                self.cia
                    .set_mode(mode)
                    .map_err(|_| AbortCode::InvalidValue)?;
                Ok(None)
            }
            (TARGET_TORQUE, 0) => {
                self.target_torque = v as u16 as i16;
                Ok(Some(Change::TargetTorque))
            }
            (MAX_TORQUE, 0) => {
                self.max_torque = v as u16;
                Ok(None)
            }
            (PROGRAM_CONTROL, 1) => self.program_control(v),
            _ => Err(AbortCode::ReadOnly),
        }
    }

    /// A controlword 0x6040 from an SDO write or an RPDO, gated by the record and the program
    /// state ([`Cia402::handle_controlword`]).
    pub(crate) fn controlword(&mut self, cw: u16) -> Result<Change, SwitchOnRefused> {
        let allowed = self.torque_allowed && self.program_running;
        self.cia.handle_controlword(cw, allowed, self.host_lost)?;
        Ok(Change::Controlword)
    }

    /// "save" on 0x1010:1: commit the staged record (nothing staged: nothing to do).
    fn save(&mut self) -> Result<(), AbortCode> {
        if !self.staged_ok {
            return Ok(());
        }
        let Some(store) = self.store.as_mut() else {
            return Err(AbortCode::HardwareError);
        };
        match crate::boot::commit_record(store, &self.staged[..self.staged_len]) {
            Ok(_) => {
                self.record[..self.staged_len].copy_from_slice(&self.staged[..self.staged_len]);
                self.record_len = self.staged_len;
                self.staged_ok = false;
                self.status &= !(status::STAGED | status::STORE_FAILED);
                self.status |= status::COMMITTED;
                Ok(())
            }
            Err(crate::boot::CommitError::Storage(_)) => {
                warn!("record commit failed in flash; previous record kept");
                self.status |= status::STORE_FAILED;
                Err(AbortCode::HardwareError)
            }
            Err(_) => Err(AbortCode::InvalidValue),
        }
    }
}

impl<F: NorFlash> ObjectDictionary for Dict<F> {
    fn size(&self, index: u16, sub: u8) -> Result<usize, AbortCode> {
        let mut s = [0u8; 4];
        self.bytes(index, sub, &mut s).map(<[u8]>::len)
    }

    fn read(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        buf: &mut [u8],
    ) -> Result<usize, AbortCode> {
        let mut s = [0u8; 4];
        let b = self.bytes(index, sub, &mut s)?;
        let rest = b.get(offset..).unwrap_or(&[]);
        let n = rest.len().min(buf.len());
        buf[..n].copy_from_slice(&rest[..n]);
        Ok(n)
    }

    fn begin_write(&mut self, index: u16, sub: u8, size: Option<usize>) -> Result<(), AbortCode> {
        let info = pod::find(self.objects(), index, sub)?;
        if !info.access.writable() {
            return Err(AbortCode::ReadOnly);
        }
        if index == PROGRAM_DATA {
            self.program_access()?;
            if self.program_running {
                return Err(AbortCode::CannotStoreDeviceState);
            }
            let Some(l) = self.update else {
                return Err(AbortCode::UnsupportedAccess);
            };
            self.dfu_ready = None;
            if let Err(e) = self.dfu.begin(size, &l) {
                return Err(self.download_failed(e));
            }
            self.dfu_active = true;
            self.flash_status &= !flash_status::ERROR_MASK;
            return Ok(());
        }
        if index == RECORD {
            if !self.unlocked || self.nmt != NmtState::PreOperational {
                return Err(AbortCode::CannotStoreDeviceState);
            }
            if size.is_some_and(|s| s > MAX_ENCODED_LEN) {
                return Err(AbortCode::LengthTooHigh);
            }
            self.staged_len = 0;
            self.staged_ok = false;
            self.status &= !status::STAGED;
        } else {
            match (info.data_type.size(), size) {
                (Some(t), Some(s)) if s > t => return Err(AbortCode::LengthTooHigh),
                (Some(t), Some(s)) if s < t => return Err(AbortCode::LengthTooLow),
                _ => {}
            }
            self.small_len = 0;
        }
        Ok(())
    }

    fn write(
        &mut self,
        index: u16,
        sub: u8,
        offset: usize,
        data: &[u8],
        last: bool,
    ) -> Result<(), AbortCode> {
        if index == PROGRAM_DATA {
            if let Err(code) = self.program_access() {
                self.dfu_active = false;
                return Err(code);
            }
            let (Some(l), Some(store), true) = (self.update, self.store.as_mut(), self.dfu_active)
            else {
                return Err(AbortCode::General);
            };
            return match self.dfu.write(store.flash_mut(), &l, offset, data, last) {
                Ok(Some(h)) => {
                    info!("program downloaded and verified: {:#x}", h.software_id);
                    self.dfu_active = false;
                    self.dfu_ready = Some(h);
                    Ok(())
                }
                Ok(None) => Ok(()),
                Err(e) => Err(self.download_failed(e)),
            };
        }
        if index == RECORD {
            if !self.unlocked || self.nmt != NmtState::PreOperational {
                return Err(AbortCode::CannotStoreDeviceState);
            }
            let end = offset + data.len();
            if offset != self.staged_len || end > MAX_ENCODED_LEN {
                self.staged_len = 0;
                return Err(AbortCode::LengthTooHigh);
            }
            self.staged[offset..end].copy_from_slice(data);
            self.staged_len = end;
            if last {
                let bytes = &self.staged[..self.staged_len];
                let ok = record::decode(bytes)
                    .ok()
                    .is_some_and(|r| record::validate(&r).is_ok());
                if !ok {
                    self.staged_len = 0;
                    return Err(AbortCode::InvalidValue);
                }
                self.staged_ok = true;
                self.status |= status::STAGED;
            }
            return Ok(());
        }
        let end = offset + data.len();
        if end > self.small.len() || offset != self.small_len {
            return Err(AbortCode::LengthTooHigh);
        }
        self.small[offset..end].copy_from_slice(data);
        self.small_len = end;
        if last {
            let buf = self.small;
            self.change = self.write_scalar(index, sub, &buf[..self.small_len])?;
        }
        Ok(())
    }

    fn abort_write(&mut self, index: u16, _sub: u8) {
        if index == PROGRAM_DATA {
            self.dfu_active = false;
            self.dfu_ready = None;
        }
        if index == RECORD {
            self.staged_len = 0;
            self.staged_ok = false;
            self.status &= !status::STAGED;
        }
        self.small_len = 0;
    }
}
