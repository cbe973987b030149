//! The module application: one CANopen node (NMT, LSS chain addressing, heartbeat, SDO server over
//! [`crate::od::OBJECTS`], EMCY, PDO, CiA 402 cyclic synchronous torque) over the [`crate::hal`]
//! traits, driven by [`Module::poll`].
//!
//! # Life cycle
//! 1. [`Module::new`] (power-on): load, decode and validate the stored record
//!    ([`crate::boot::load_record`]). Without a valid record the module still runs — it serves SDO,
//!    reports the problem by EMCY 0x6300 (data set), error register 0x1001 bit 7 and the status
//!    object 0x2004 — but refuses every controlword that would switch the drive on. Its LSS address
//!    and 0x1018 then come from the *factory identity* of [`ModuleConfig`] (on a board: the
//!    serial burnt into OTP / the MCU unique ID).
//! 2. Node-ID: the one stored by an earlier LSS "store configuration" (config region of
//!    [`FlashLayout`]), else none. A module without node-ID takes part in LSS only while its chain
//!    input is asserted and asserts its chain output once it has one (`protocol::lss`).
//! 3. With a node-ID: NMT boot-up, pre-operational; heartbeat producer (0x1017) and consumer of the
//!    host (0x1016); SDO server.
//! 4. Operational: on SYNC the encoder is sampled and TPDO1 (default: 0x6064 position, 0x606C
//!    velocity) is sent; a received RPDO1 (default: the torque group frame of `protocol::pdo`) is
//!    latched and applied at the next SYNC: ‰ of 0x6076 → N·m → clamp to 0x6072 → the record's torque
//!    and current limits → `i = τ / (k_τ k_r)` → actuator ([`crate::drive::Drive`]).
//! 5. Safety: host heartbeat lost (0x1016), or no torque command within
//!    [`ModuleConfig::command_deadline`] while enabled → zero current, brake, CiA 402 fault, EMCY
//!    (0x8130 heartbeat, 0x8250 RPDO timeout). Leaving operational while enabled is a fault too.
//!    Joint limits ([`crate::drive`] module docs): beyond the record's position or velocity limit
//!    outward torque is refused; beyond limit + margin → CiA 402 fault, EMCY 0x8612 (position,
//!    CiA 402 "reference limit") or 0x8400 (velocity, CiA 402 "velocity speed controller") with
//!    manufacturer bytes `[limit, measured value f32 LE]` (`protocol::emcy::JointLimit`), status
//!    bit [`crate::od::status::JOINT_LIMIT`]; only the fault reset (controlword 0x80) recovers. The
//!    limits are readable at 0x607D (counts) and 0x607F (counts/s).
//!
//! # Writing a record over CAN (characterization state)
//! In pre-operational, write [`crate::od::UNLOCK_KEY`] ("char") to 0x2003: the module is in the
//! characterization state (status bit [`crate::od::status::UNLOCKED`]). An SDO download (any
//! protocol) to 0x2000 is staged in RAM; at its end the bytes are decoded and validated *as a
//! whole* — an invalid record is refused with abort 0x0609_0030 and nothing is staged. Writing
//! "save" (0x6576_6173) to 0x1010:1 commits the staged record to flash through the double-buffered
//! [`crate::storage::RecordStore`] (a power loss mid-write leaves the previous record loadable); a
//! failed store answers 0x0606_0000 (hardware error) and keeps the previous record. A committed
//! record is served at 0x2000–0x2002 at once; identity and drive limits take effect at the next
//! reset (NMT reset node or power cycle). Leaving pre-operational or any reset locks again and drops
//! a staged record.
//!
//! 0x2000 always serves the bytes stored in flash, even when they do not decode or validate, so
//! the host can report exactly what is wrong (module serial, field); without stored bytes an
//! upload aborts with 0x0800_0024 (no data).
//!
//! # Firmware update (CiA 302-3 program download)
//! With update slots in the [`FlashLayout`] ([`crate::update`]): in pre-operational with the
//! drive disabled, 0x1F51:1 ← 0 stops the program (torque refused from then on), ← 3 clears the
//! download slot, an SDO download to 0x1F50:1 streams the image into it (64 bytes of RAM) and
//! verifies its CRC-32 read back from flash, ← 1 writes the install mark and resets the module
//! ([`Module::reset_requested`], node-ID kept) so the boot decision installs it. The running
//! image's software id is 0x1F56:1; 0x1F57:1 reports progress, errors and rollbacks. A trial image
//! confirms itself at its first poll.
//!
//! Nothing here allocates; every buffer is sized at compile time (two record buffers of
//! [`protocol::record::MAX_ENCODED_LEN`] bytes, a 32-frame transmit queue).

use embedded_can::Error as _;
use heapless::Deque;
use protocol::cia402::{self, Command, ModeOfOperation};
use protocol::cob::{self, NodeId};
use protocol::emcy::{self, Emcy};
use protocol::heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use protocol::lss::{LssEvent, LssMode, LssSlave};
use protocol::nmt::{NmtEvent, NmtSlave, NmtState};
use protocol::od::{self as pod, AbortCode, ObjectDictionary};
use protocol::pdo::{
    self, MappingEntry, PdoMapping, RpdoLatch, TorqueGroup, TpdoTrigger, TransmissionType,
};
use protocol::record::{self, Identity, MAX_ENCODED_LEN, ModuleName, ModuleRecord};
use protocol::sdo::server::{SdoServer, ServerConfig};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::LssAddress;

use crate::boot::{RecordStatus, load_record};
use crate::drive::{Drive, DriveFault, DriveState};
use crate::hal::{Actuator, CanPort, Encoder, InputPin, NorFlash, OutputPin};
use crate::od::{self, status};
use crate::storage::RecordStore;
use crate::update::{self, DfuWriter, DownloadError, ImageError, ImageHeader, Mark, UpdateLayout};

/// EMCY error code "RPDO timeout" (CiA 301 table 21).
pub const EMCY_RPDO_TIMEOUT: u16 = 0x8250;
/// EMCY error code "device state" used when leaving operational with the drive enabled.
pub const EMCY_STATE: u16 = 0x8100;

/// Where the record and the node configuration live in the module's flash (offsets in bytes).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct FlashLayout {
    /// Start of the record region (two slots).
    pub record_base: u32,
    /// Size of one record slot; a multiple of the erase size.
    pub record_slot: u32,
    /// Node configuration region (two slots: base, slot size) for LSS "store configuration";
    /// `None`: LSS store is refused.
    pub config: Option<(u32, u32)>,
    /// Firmware update slots (CiA 302-3 program download, [`crate::update`]); `None`: 0x1F50
    /// downloads are refused.
    pub update: Option<UpdateLayout>,
}

/// Settings fixed at build/assembly time.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ModuleConfig {
    /// Flash regions.
    pub layout: FlashLayout,
    /// LSS address / 0x1018 used while the stored record is not valid (factory identity).
    pub factory_identity: Identity,
    /// A torque command older than this stops an enabled drive (CiA 402 fault, EMCY 0x8250).
    pub command_deadline: Duration,
    /// SDO server transfer timeout.
    pub sdo_timeout: Duration,
    /// Node-ID kept across a warm reset (a program start or reset by 0x1F51: the board keeps it
    /// in RAM that survives the reset, the simulator in the module device); a power cycle loses
    /// it. Takes precedence over a node-ID stored by LSS.
    pub resume_node_id: Option<NodeId>,
}

impl ModuleConfig {
    /// Defaults: 10 ms command deadline, 1 s SDO timeout.
    pub fn new(layout: FlashLayout, factory_identity: Identity) -> Self {
        ModuleConfig {
            layout,
            factory_identity,
            command_deadline: Duration::from_millis(10),
            sdo_timeout: Duration::from_millis(1000),
            resume_node_id: None,
        }
    }
}

/// The joint hardware of a link module: none. Implements [`Actuator`] and [`Encoder`] so that a
/// link module is `Module<…, NoJoint, NoJoint>` built with `joint = None`.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct NoJoint;

impl Actuator for NoJoint {
    type Error = core::convert::Infallible;
    fn set_current(&mut self, _amps: f32) -> Result<(), Self::Error> {
        Ok(())
    }
    fn set_brake(&mut self, _engaged: bool) -> Result<(), Self::Error> {
        Ok(())
    }
    fn set_enabled(&mut self, _enabled: bool) -> Result<(), Self::Error> {
        Ok(())
    }
}

impl Encoder for NoJoint {
    type Error = core::convert::Infallible;
    fn position_counts(&mut self) -> Result<i32, Self::Error> {
        Ok(0)
    }
    fn counts_per_rev(&self) -> u32 {
        1
    }
    fn velocity_counts_per_s(&mut self) -> Result<Option<f32>, Self::Error> {
        Ok(None)
    }
}

/// The 0x2004 record status code of a boot result.
pub fn record_status_code(s: &RecordStatus) -> u32 {
    match s {
        RecordStatus::Valid(_) => status::RECORD_VALID,
        RecordStatus::Missing => status::RECORD_MISSING,
        RecordStatus::Unreadable(_) => status::RECORD_UNREADABLE,
        RecordStatus::Undecodable(_) => status::RECORD_UNDECODABLE,
        RecordStatus::Invalid(_) => status::RECORD_INVALID,
    }
}

// Change flags raised by dictionary writes, consumed by the module after each SDO frame.
const CH_PRODUCER: u8 = 1 << 0;
const CH_CONSUMER: u8 = 1 << 1;
const CH_CONTROLWORD: u8 = 1 << 2;
const CH_TORQUE: u8 = 1 << 3;
const CH_PDO: u8 = 1 << 4;
const CH_RESET: u8 = 1 << 5;
const CH_STOPPED: u8 = 1 << 6;

/// Delay between the SDO answer to a program start/reset (0x1F51) and the reset itself, so the
/// answer is on the wire first.
pub const PROGRAM_RESET_DELAY: Duration = Duration::from_millis(5);

/// Config blob version stored in the config region: `[CONFIG_VERSION, node_id]`.
const CONFIG_VERSION: u8 = 1;

/// The object dictionary's data (see [`crate::od`] for the table and meaning).
struct Dict<F: NorFlash> {
    store: Option<RecordStore<F>>,
    record: [u8; MAX_ENCODED_LEN],
    record_len: usize,
    staged: [u8; MAX_ENCODED_LEN],
    staged_len: usize,
    staged_ok: bool,
    small: [u8; 8],
    small_len: usize,
    identity: Identity,
    name: ModuleName,
    status: u32,
    error_register: u8,
    producer_ms: u16,
    consumer: u32,
    rpdo_cob: u32,
    rpdo_type: u8,
    rpdo_map: [u32; 4],
    rpdo_count: u8,
    tpdo_cob: u32,
    tpdo_type: u8,
    tpdo_map: [u32; 4],
    tpdo_count: u8,
    unlocked: bool,
    nmt: NmtState,
    cia: cia402::Drive,
    torque_allowed: bool,
    target_torque: i16,
    max_torque: u16,
    rated_mnm: u32,
    torque_actual: i16,
    controlword: u16,
    position: i32,
    velocity: i32,
    counts_per_rev: u32,
    /// 0x607D:1, :2 — the record's position limits in encoder counts.
    position_limits: [i32; 2],
    /// 0x607F — the record's velocity limit in counts/s.
    max_velocity: u32,
    rx_overruns: u32,
    /// The host heartbeat is lost: a fault reset cannot succeed until it is back.
    host_lost: bool,
    changes: u8,
    /// Update slots ([`FlashLayout::update`]).
    update: Option<UpdateLayout>,
    /// 0x1F51: the application program runs (1) or is stopped for a download (0).
    program_running: bool,
    /// The 0x1F50 download in progress.
    dfu: DfuWriter,
    dfu_active: bool,
    /// A downloaded and verified image waiting for "start".
    dfu_ready: Option<ImageHeader>,
    /// 0x1F56:1 — software identification of the running image (0: none known).
    software_id: u32,
    /// 0x1F57:1 — flash status ([`od::flash_status`]).
    flash_status: u32,
}

fn le_value(b: &[u8]) -> u32 {
    let mut w = [0u8; 4];
    let n = b.len().min(4);
    w[..n].copy_from_slice(&b[..n]);
    u32::from_le_bytes(w)
}

impl<F: NorFlash> Dict<F> {
    /// Bytes of a readable value; `scratch` holds scalars.
    fn bytes<'a>(
        &'a self,
        index: u16,
        sub: u8,
        scratch: &'a mut [u8; 4],
    ) -> Result<&'a [u8], AbortCode> {
        let info = pod::find(od::OBJECTS, index, sub)?;
        if !info.access.readable() {
            return Err(AbortCode::WriteOnly);
        }
        let v: u32 = match (index, sub) {
            (od::DEVICE_NAME, 0) => return Ok(self.name.as_bytes()),
            (od::RECORD, 0) => {
                if self.record_len == 0 {
                    return Err(AbortCode::NoData);
                }
                return Ok(&self.record[..self.record_len]);
            }
            (od::DEVICE_TYPE, 0) => od::DEVICE_TYPE_VALUE,
            (od::ERROR_REGISTER, 0) => u32::from(self.error_register),
            (od::STORE, 0) | (od::CONSUMER_HEARTBEAT, 0) => 1,
            (od::STORE, 1) => 1, // saves on command
            (od::CONSUMER_HEARTBEAT, 1) => self.consumer,
            (od::PRODUCER_HEARTBEAT, 0) => u32::from(self.producer_ms),
            (od::IDENTITY, 0) => 4,
            (od::IDENTITY, 1) => self.identity.vendor_id,
            (od::IDENTITY, 2) => self.identity.product_code,
            (od::IDENTITY, 3) => self.identity.revision,
            (od::IDENTITY, 4) => self.identity.serial,
            (od::RPDO1_COMM, 0) | (od::TPDO1_COMM, 0) => 2,
            (od::RPDO1_COMM, 1) => self.rpdo_cob,
            (od::RPDO1_COMM, 2) => u32::from(self.rpdo_type),
            (od::RPDO1_MAP, 0) => u32::from(self.rpdo_count),
            (od::RPDO1_MAP, s @ 1..=4) => self.rpdo_map[usize::from(s - 1)],
            (od::TPDO1_COMM, 1) => self.tpdo_cob,
            (od::TPDO1_COMM, 2) => u32::from(self.tpdo_type),
            (od::TPDO1_MAP, 0) => u32::from(self.tpdo_count),
            (od::TPDO1_MAP, s @ 1..=4) => self.tpdo_map[usize::from(s - 1)],
            (od::RECORD_CRC, 0) => {
                if self.record_len >= record::CRC_LEN {
                    le_value(&self.record[self.record_len - record::CRC_LEN..self.record_len])
                } else {
                    0
                }
            }
            (od::RECORD_VERSION, 0) => {
                if self.record_len > 0 {
                    u32::from(self.record[0])
                } else {
                    0
                }
            }
            (od::UNLOCK, 0) => u32::from(self.unlocked),
            (od::PROGRAM_DATA, 0)
            | (od::PROGRAM_CONTROL, 0)
            | (od::PROGRAM_SOFTWARE_ID, 0)
            | (od::FLASH_STATUS, 0) => 1,
            (od::PROGRAM_CONTROL, 1) => u32::from(self.program_running),
            (od::PROGRAM_SOFTWARE_ID, 1) => self.software_id,
            (od::FLASH_STATUS, 1) => self.flash_status(),
            (od::STATUS, 0) => self.status,
            (od::RX_OVERRUNS, 0) => self.rx_overruns,
            (od::COUNTS_PER_REV, 0) => self.counts_per_rev,
            (0x6040, 0) => u32::from(self.controlword),
            (0x6041, 0) => u32::from(self.statusword()),
            (0x6060, 0) | (0x6061, 0) => self.cia.mode().to_i8() as u8 as u32,
            (0x6064, 0) => self.position as u32,
            (0x606C, 0) => self.velocity as u32,
            (0x6071, 0) => self.target_torque as u16 as u32,
            (0x6072, 0) => u32::from(self.max_torque),
            (0x6076, 0) => self.rated_mnm,
            (0x6077, 0) => self.torque_actual as u16 as u32,
            (0x607D, 0) => 2,
            (0x607D, 1) => self.position_limits[0] as u32,
            (0x607D, 2) => self.position_limits[1] as u32,
            (0x607F, 0) => self.max_velocity,
            _ => return Err(AbortCode::NoObject),
        };
        let n = info.data_type.size().unwrap_or(4).min(4);
        *scratch = v.to_le_bytes();
        Ok(&scratch[..n])
    }

    fn statusword(&self) -> u16 {
        let warning = self.status & (status::HEARTBEAT_LOST | status::COMMAND_TIMEOUT) != 0;
        self.cia.statusword(self.cia.power_enabled(), warning)
    }

    /// Value of a mapped object as a PDO value (low bits).
    fn pdo_value(&self, e: MappingEntry) -> u64 {
        let mut s = [0u8; 4];
        match self.bytes(e.index, e.sub, &mut s) {
            Ok(b) => u64::from(le_value(b)),
            Err(_) => 0,
        }
    }

    fn mapping(map: &[u32; 4], count: u8) -> Result<PdoMapping, AbortCode> {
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
    fn check_mapping(m: &PdoMapping, rx: bool) -> Result<(), AbortCode> {
        for e in m.entries() {
            if e.is_dummy() {
                if !rx {
                    return Err(AbortCode::NotMappable);
                }
                continue;
            }
            let info = pod::find(od::OBJECTS, e.index, e.sub)?;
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

    /// Commit a finished scalar download.
    fn write_scalar(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), AbortCode> {
        let info = pod::find(od::OBJECTS, index, sub)?;
        let size = info.data_type.size().unwrap_or(0);
        if data.len() > size {
            return Err(AbortCode::LengthTooHigh);
        }
        if data.len() < size {
            return Err(AbortCode::LengthTooLow);
        }
        let v = le_value(data);
        match (index, sub) {
            (od::STORE, 1) => {
                if v != od::SAVE_SIGNATURE {
                    return Err(AbortCode::CannotStore);
                }
                self.save()
            }
            (od::CONSUMER_HEARTBEAT, 1) => {
                let node = (v >> 16) as u8;
                if v & 0xFF00_0000 != 0 || (v & 0xFFFF != 0 && NodeId::new(node).is_none()) {
                    return Err(AbortCode::InvalidValue);
                }
                self.consumer = v;
                self.changes |= CH_CONSUMER;
                Ok(())
            }
            (od::PRODUCER_HEARTBEAT, 0) => {
                self.producer_ms = v as u16;
                self.changes |= CH_PRODUCER;
                Ok(())
            }
            (od::RPDO1_COMM, 1) => {
                self.rpdo_cob = v;
                self.changes |= CH_PDO;
                Ok(())
            }
            (od::RPDO1_COMM, 2) => {
                self.rpdo_type = v as u8;
                self.changes |= CH_PDO;
                Ok(())
            }
            (od::TPDO1_COMM, 1) => {
                self.tpdo_cob = v;
                self.changes |= CH_PDO;
                Ok(())
            }
            (od::TPDO1_COMM, 2) => {
                self.tpdo_type = v as u8;
                self.changes |= CH_PDO;
                Ok(())
            }
            (od::RPDO1_MAP, 0) => {
                let m = Self::mapping(&self.rpdo_map, v as u8)?;
                Self::check_mapping(&m, true)?;
                self.rpdo_count = v as u8;
                self.changes |= CH_PDO;
                Ok(())
            }
            (od::TPDO1_MAP, 0) => {
                let m = Self::mapping(&self.tpdo_map, v as u8)?;
                Self::check_mapping(&m, false)?;
                self.tpdo_count = v as u8;
                self.changes |= CH_PDO;
                Ok(())
            }
            (od::RPDO1_MAP, s @ 1..=4) | (od::TPDO1_MAP, s @ 1..=4) => {
                let count = if index == od::RPDO1_MAP {
                    self.rpdo_count
                } else {
                    self.tpdo_count
                };
                if count != 0 {
                    // CiA 301: entries change only while sub 0 is 0.
                    return Err(AbortCode::UnsupportedAccess);
                }
                let map = if index == od::RPDO1_MAP {
                    &mut self.rpdo_map
                } else {
                    &mut self.tpdo_map
                };
                map[usize::from(s - 1)] = v;
                Ok(())
            }
            (od::UNLOCK, 0) => {
                if self.nmt != NmtState::PreOperational {
                    return Err(AbortCode::CannotStoreDeviceState);
                }
                self.unlocked = v == od::UNLOCK_KEY;
                if !self.unlocked {
                    self.staged_ok = false;
                }
                Ok(())
            }
            (0x6040, 0) => {
                let cw = v as u16;
                let cmd = Command::decode(cw);
                if (!self.torque_allowed || !self.program_running)
                    && matches!(cmd, Command::SwitchOn | Command::EnableOperation)
                {
                    return Err(AbortCode::CannotStoreDeviceState);
                }
                self.controlword = cw;
                if !self.host_lost {
                    // Heartbeat back (or never lost); a command timeout is gone once noticed.
                    self.cia.clear_fault_condition();
                }
                self.cia.handle_controlword(cw);
                self.changes |= CH_CONTROLWORD;
                Ok(())
            }
            (0x6060, 0) => {
                let mode = ModeOfOperation::from_i8(v as u8 as i8);
                if !matches!(
                    mode,
                    ModeOfOperation::CyclicSyncTorque | ModeOfOperation::None
                ) {
                    return Err(AbortCode::InvalidValue);
                }
                self.cia.set_mode(mode);
                Ok(())
            }
            (0x6071, 0) => {
                self.target_torque = v as u16 as i16;
                self.changes |= CH_TORQUE;
                Ok(())
            }
            (0x6072, 0) => {
                self.max_torque = v as u16;
                Ok(())
            }
            (od::PROGRAM_CONTROL, 1) => self.program_control(v),
            _ => Err(AbortCode::ReadOnly),
        }
    }

    /// 0x1F57:1: the stored status plus the live bits.
    fn flash_status(&self) -> u32 {
        let mut v = self.flash_status;
        if self.dfu_active {
            v |= od::flash_status::IN_PROGRESS;
        }
        if self.dfu_ready.is_some() {
            v |= od::flash_status::READY;
        }
        v
    }

    fn set_flash_error(&mut self, code: u32) {
        self.flash_status = (self.flash_status & !od::flash_status::ERROR_MASK)
            | ((code << 1) & od::flash_status::ERROR_MASK);
    }

    /// May the program be stopped, cleared or downloaded now? Pre-operational, drive disabled.
    fn program_access(&self) -> Result<(), AbortCode> {
        if self.update.is_none() || self.store.is_none() {
            return Err(AbortCode::UnsupportedAccess);
        }
        if self.nmt != NmtState::PreOperational || self.cia.power_enabled() {
            return Err(AbortCode::CannotStoreDeviceState);
        }
        Ok(())
    }

    /// A write to 0x1F51:1 (CiA 302-3 program control).
    fn program_control(&mut self, v: u32) -> Result<(), AbortCode> {
        self.program_access()?;
        let (Some(l), Some(store)) = (self.update, self.store.as_mut()) else {
            return Err(AbortCode::UnsupportedAccess);
        };
        match v {
            od::PROGRAM_STOP => {
                self.program_running = false;
                self.changes |= CH_STOPPED;
                info!("program stopped for download");
                Ok(())
            }
            od::PROGRAM_START => {
                let Some(expected) = self.dfu_ready else {
                    // Nothing downloaded since the stop: the program resumes.
                    self.program_running = true;
                    return Ok(());
                };
                match update::request_install(store.flash_mut(), &l) {
                    Ok(Ok(h)) if h == expected => {
                        info!(
                            "program start: image {:#x} installs at reset",
                            h.software_id
                        );
                        self.changes |= CH_RESET;
                        Ok(())
                    }
                    Ok(_) => {
                        // The slot changed since it verified: refuse, keep the old program.
                        self.dfu_ready = None;
                        self.set_flash_error(od::flash_status::ERR_NO_PROGRAM);
                        Err(AbortCode::CannotStore)
                    }
                    Err(_) => {
                        self.set_flash_error(od::flash_status::ERR_WRITE);
                        Err(AbortCode::HardwareError)
                    }
                }
            }
            od::PROGRAM_RESET => {
                self.changes |= CH_RESET;
                Ok(())
            }
            od::PROGRAM_CLEAR => {
                if self.program_running {
                    return Err(AbortCode::CannotStoreDeviceState);
                }
                match update::clear(store.flash_mut(), &l) {
                    Ok(true) => {
                        self.dfu_ready = None;
                        self.flash_status = 0;
                        Ok(())
                    }
                    Ok(false) => Err(AbortCode::CannotStoreDeviceState),
                    Err(_) => {
                        self.set_flash_error(od::flash_status::ERR_WRITE);
                        Err(AbortCode::HardwareError)
                    }
                }
            }
            _ => Err(AbortCode::InvalidValue),
        }
    }

    /// The SDO abort and the 0x1F57 error code of a refused download.
    fn download_failed(&mut self, e: DownloadError) -> AbortCode {
        use od::flash_status as fs;
        self.dfu_active = false;
        self.dfu_ready = None;
        let (code, abort) = match e {
            DownloadError::Header(ImageError::BadMagic { .. } | ImageError::Format { .. }) => {
                (fs::ERR_FORMAT_UNKNOWN, AbortCode::InvalidValue)
            }
            DownloadError::Header(ImageError::TooLong { .. }) => {
                (fs::ERR_ADDRESS, AbortCode::LengthTooHigh)
            }
            DownloadError::Header(_) | DownloadError::Verify(_) => {
                (fs::ERR_FORMAT, AbortCode::CannotStore)
            }
            DownloadError::Size { expected, got } => (
                fs::ERR_ADDRESS,
                if got > expected {
                    AbortCode::LengthTooHigh
                } else {
                    AbortCode::LengthTooLow
                },
            ),
            DownloadError::Order { .. } => (fs::ERR_FORMAT, AbortCode::General),
            DownloadError::Flash(_) => (fs::ERR_WRITE, AbortCode::HardwareError),
        };
        warn!("program download refused: 0x1F57 error {}", code);
        self.set_flash_error(code);
        abort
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
        let info = pod::find(od::OBJECTS, index, sub)?;
        if !info.access.writable() {
            return Err(AbortCode::ReadOnly);
        }
        if index == od::PROGRAM_DATA {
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
            self.flash_status &= !od::flash_status::ERROR_MASK;
            return Ok(());
        }
        if index == od::RECORD {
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
        if index == od::PROGRAM_DATA {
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
        if index == od::RECORD {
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
            return self.write_scalar(index, sub, &buf[..self.small_len]);
        }
        Ok(())
    }

    fn abort_write(&mut self, index: u16, _sub: u8) {
        if index == od::PROGRAM_DATA {
            self.dfu_active = false;
            self.dfu_ready = None;
        }
        if index == od::RECORD {
            self.staged_len = 0;
            self.staged_ok = false;
            self.status &= !status::STAGED;
        }
        self.small_len = 0;
    }
}

/// Transmit queue depth (frames besides the SDO server's streamed segments).
const TXQ: usize = 32;
/// At most this many received frames are handled per poll (bounds the work of one call).
const RX_PER_POLL: usize = 64;

/// One module: a CANopen node over its peripherals. `A`/`E` are [`NoJoint`] for link modules.
pub struct Module<C, I, O, F, A, E>
where
    C: CanPort,
    I: InputPin,
    O: OutputPin,
    F: NorFlash,
    A: Actuator,
    E: Encoder,
{
    can: C,
    chain_in: I,
    chain_out: O,
    chain_out_level: Option<bool>,
    /// The chain input as read at the start of the current poll.
    chain_in_level: bool,
    drive: Option<Drive<A, E>>,
    dict: Dict<F>,
    cfg: ModuleConfig,
    rated_torque: f32,
    sdo: SdoServer,
    nmt: NmtSlave,
    lss: LssSlave,
    node: Option<NodeId>,
    hb: HeartbeatProducer,
    host_hb: HeartbeatConsumer<1>,
    host_node: Option<NodeId>,
    rpdo: Option<(u16, PdoMapping, RpdoLatch)>,
    tpdo: Option<(u16, PdoMapping, TpdoTrigger)>,
    last_command: Option<Instant>,
    txq: Deque<CanFrame, TXQ>,
    tx_dropped: u32,
    boot_emcy: Option<Emcy>,
    /// The running image booted on trial and confirms at the first poll.
    confirm_pending: bool,
    /// A program start/reset (0x1F51) resets the module at this instant.
    reset_at: Option<Instant>,
    reset_requested: bool,
}

impl<C, I, O, F, A, E> Module<C, I, O, F, A, E>
where
    C: CanPort,
    I: InputPin,
    O: OutputPin,
    F: NorFlash,
    A: Actuator,
    E: Encoder,
{
    /// Power-on: load the record from `flash`, build the drive over `joint` (joint modules), the
    /// LSS slave with the stored node-ID (if any), and — with a node-ID — boot NMT at `now`.
    pub fn new(
        can: C,
        chain_in: I,
        mut chain_out: O,
        flash: F,
        joint: Option<(A, E)>,
        cfg: ModuleConfig,
        now: Instant,
    ) -> Self {
        let _ = chain_out.set_low();
        let mut record_buf = [0u8; MAX_ENCODED_LEN];
        let (mut store, status, len) =
            match RecordStore::new(flash, cfg.layout.record_base, cfg.layout.record_slot) {
                Ok(mut s) => {
                    let (st, n) = load_record(&mut s, &mut record_buf);
                    (Some(s), st, n)
                }
                Err(e) => (None, RecordStatus::Unreadable(e), 0),
            };
        let stored_node = match (&mut store, cfg.layout.config) {
            (Some(s), Some((base, slot))) => load_node_id(s.flash_mut(), base, slot),
            _ => None,
        };
        let stored_node = cfg.resume_node_id.or(stored_node);
        // The running image (0x1F56) and what the last update did (0x1F57).
        let mut software_id = 0;
        let mut flash_status = 0;
        let mut confirm_pending = false;
        if let (Some(s), Some(l)) = (&mut store, cfg.layout.update) {
            match update::inspect(s.flash_mut(), &l) {
                Ok(u) => {
                    software_id = u.image.map_or(0, |h| h.software_id);
                    if u.image.is_none() {
                        flash_status |= od::flash_status::ERR_NO_PROGRAM << 1;
                    }
                    match u.last {
                        Some(Mark::Trial) => {
                            confirm_pending = true;
                            flash_status |= od::flash_status::TRIAL;
                        }
                        Some(Mark::Reverted) => flash_status |= od::flash_status::ROLLED_BACK,
                        Some(Mark::InstallFailed) => {
                            flash_status |= od::flash_status::INSTALL_FAILED
                        }
                        Some(Mark::Confirmed) => flash_status |= od::flash_status::UPDATED,
                        _ => {}
                    }
                }
                Err(_) => flash_status |= od::flash_status::ERR_WRITE << 1,
            }
        }
        let code = record_status_code(&status);
        let rec: Option<&ModuleRecord> = status.record();
        let identity = rec.map_or(cfg.factory_identity, |r| r.identity);
        let name = rec.map(|r| r.name.clone()).unwrap_or_default();
        let limits = status.drive_limits();
        let jd = rec.and_then(|r| r.joint()).map(|j| j.joint);
        let rated_torque = jd.map_or(0.0, |j| j.rated_torque);
        let torque_limit = jd.map_or(0.0, |j| j.torque_limit);
        let mut hw_fault = false;
        let drive = match joint {
            Some((a, e)) => match Drive::new(a, e, limits, cfg.command_deadline) {
                Ok(d) => Some(d),
                Err(_) => {
                    hw_fault = true;
                    None
                }
            },
            None => None,
        };
        let torque_allowed = limits.is_some() && drive.is_some();
        let counts_per_rev = drive.as_ref().map_or(0, |d| d.encoder().counts_per_rev());
        // Record units → encoder counts (revolute: counts per 2π rad; prismatic: per m).
        let to_counts = |x: f32| {
            let per_unit = match limits.map(|l| l.joint_type) {
                Some(record::JointType::Prismatic) => f64::from(counts_per_rev),
                _ => f64::from(counts_per_rev) / core::f64::consts::TAU,
            };
            f64::from(x) * per_unit
        };
        let position_limits = limits.map_or([0, 0], |l| {
            [round_i32(to_counts(l.lower)), round_i32(to_counts(l.upper))]
        });
        let max_velocity = limits.map_or(0, |l| {
            to_counts(l.velocity).clamp(0.0, f64::from(u32::MAX)) as u32
        });
        let mut st = code;
        if !torque_allowed {
            st |= status::TORQUE_REFUSED;
        }
        if hw_fault {
            st |= status::HARDWARE;
        }
        let mut error_register = 0;
        let boot_emcy = if code != status::RECORD_VALID {
            error_register = emcy::register::GENERIC | emcy::register::MANUFACTURER;
            Some(Emcy {
                error_code: emcy::code::DATA_SET,
                error_register,
                vendor: [code as u8, 0, 0, 0, 0],
            })
        } else {
            None
        };
        let max_torque = if rated_torque > 0.0 {
            (torque_limit / rated_torque * 1000.0).clamp(0.0, f32::from(u16::MAX)) as u16
        } else {
            0
        };
        let mut cia = cia402::Drive::new();
        cia.power_up_done();
        let dict = Dict {
            store,
            record: record_buf,
            record_len: len,
            staged: [0; MAX_ENCODED_LEN],
            staged_len: 0,
            staged_ok: false,
            small: [0; 8],
            small_len: 0,
            identity,
            name,
            status: st,
            error_register,
            producer_ms: 0,
            consumer: 0,
            rpdo_cob: 0x8000_0000,
            rpdo_type: 1,
            rpdo_map: [0; 4],
            rpdo_count: 0,
            tpdo_cob: 0x8000_0000,
            tpdo_type: 1,
            tpdo_map: [0; 4],
            tpdo_count: 0,
            unlocked: false,
            nmt: NmtState::Initialising,
            cia,
            torque_allowed,
            target_torque: 0,
            max_torque,
            rated_mnm: (rated_torque * 1000.0).clamp(0.0, u32::MAX as f32) as u32,
            torque_actual: 0,
            controlword: 0,
            position: 0,
            velocity: 0,
            counts_per_rev,
            position_limits,
            max_velocity,
            rx_overruns: 0,
            host_lost: false,
            changes: 0,
            update: cfg.layout.update,
            program_running: true,
            dfu: DfuWriter::default(),
            dfu_active: false,
            dfu_ready: None,
            software_id,
            flash_status,
        };
        let address = LssAddress {
            vendor: identity.vendor_id,
            product: identity.product_code,
            revision: identity.revision,
            serial: identity.serial,
        };
        let placeholder = PLACEHOLDER_NODE;
        let mut m = Module {
            can,
            chain_in,
            chain_out,
            chain_out_level: Some(false),
            chain_in_level: false,
            drive,
            dict,
            cfg,
            rated_torque,
            sdo: SdoServer::new(
                placeholder,
                ServerConfig {
                    timeout: cfg.sdo_timeout,
                    ..ServerConfig::default()
                },
            ),
            nmt: NmtSlave::new(placeholder),
            lss: LssSlave::new(address, stored_node, cfg.layout.config.is_some()),
            node: None,
            hb: HeartbeatProducer::new(placeholder, None, now),
            host_hb: HeartbeatConsumer::new(),
            host_node: None,
            rpdo: None,
            tpdo: None,
            last_command: None,
            txq: Deque::new(),
            tx_dropped: 0,
            boot_emcy,
            confirm_pending,
            reset_at: None,
            reset_requested: false,
        };
        info!(
            "module serial {} boots, record status {}",
            identity.serial, code
        );
        if let Some(n) = stored_node {
            m.start_node(n, now);
        }
        m
    }

    /// The active node-ID.
    pub fn node_id(&self) -> Option<NodeId> {
        self.node
    }

    /// NMT state (Initialising while no node-ID).
    pub fn nmt_state(&self) -> NmtState {
        if self.node.is_some() {
            self.nmt.state()
        } else {
            NmtState::Initialising
        }
    }

    /// A program start or reset (0x1F51) asks the board to reset the MCU now (its answer is on
    /// the wire); keep the node-ID across the reset ([`ModuleConfig::resume_node_id`]).
    pub fn reset_requested(&self) -> bool {
        self.reset_requested
    }

    /// 0x1F56:1, the software identification of the running image (0 if unknown).
    pub fn software_id(&self) -> u32 {
        self.dict.software_id
    }

    /// 0x1F51:1: the application program runs (false: stopped for a download, torque refused).
    pub fn program_running(&self) -> bool {
        self.dict.program_running
    }

    /// 0x1F57:1, flash status.
    pub fn flash_status(&self) -> u32 {
        self.dict.flash_status()
    }

    /// The status bits of 0x2004.
    pub fn status(&self) -> u32 {
        self.dict.status
    }

    /// The error register 0x1001.
    pub fn error_register(&self) -> u8 {
        self.dict.error_register
    }

    /// RX FIFO overruns seen (0x2005).
    pub fn rx_overruns(&self) -> u32 {
        self.dict.rx_overruns
    }

    /// CiA 402 state.
    pub fn drive_state(&self) -> cia402::DriveState {
        self.dict.cia.state()
    }

    /// The joint drive (joint modules).
    pub fn drive(&self) -> Option<&Drive<A, E>> {
        self.drive.as_ref()
    }

    /// Frames dropped because the transmit queue was full or the controller refused them.
    pub fn tx_dropped(&self) -> u32 {
        self.tx_dropped
    }

    /// The module's record bytes as served at 0x2000 (empty without a valid record).
    pub fn record_bytes(&self) -> &[u8] {
        &self.dict.record[..self.dict.record_len]
    }

    /// The flash (e.g. for a simulation to inspect or inject faults).
    pub fn flash_mut(&mut self) -> Option<&mut F> {
        self.dict.store.as_mut().map(RecordStore::flash_mut)
    }

    fn queue(&mut self, f: Option<CanFrame>) {
        if let Some(f) = f
            && self.txq.push_back(f).is_err()
        {
            self.tx_dropped = self.tx_dropped.wrapping_add(1);
        }
    }

    fn emcy(&mut self, error_code: u16, reg_bits: u8, vendor0: u8) {
        self.dict.error_register |= reg_bits | emcy::register::GENERIC;
        if let Some(n) = self.node {
            let e = Emcy {
                error_code,
                error_register: self.dict.error_register,
                vendor: [vendor0, 0, 0, 0, 0],
            };
            let f = e.to_frame(n);
            self.queue(f);
        }
    }

    /// Reset communication with node-ID `n`: PDO defaults, heartbeat off, SDO idle, boot-up.
    fn start_node(&mut self, n: NodeId, now: Instant) {
        self.node = Some(n);
        self.sdo.set_node(n, &mut self.dict);
        self.dict.producer_ms = 0;
        self.dict.consumer = 0;
        self.host_hb = HeartbeatConsumer::new();
        self.host_node = None;
        self.dict.host_lost = false;
        self.hb.configure(n, None, now);
        let joint = self.drive.is_some();
        let g = TorqueGroup::of(n);
        let rmap = pdo::torque_rpdo_mapping(g.slot);
        self.dict.rpdo_map = [0; 4];
        for (d, e) in self.dict.rpdo_map.iter_mut().zip(rmap.entries()) {
            *d = e.to_u32();
        }
        self.dict.rpdo_count = rmap.entries().len() as u8;
        self.dict.rpdo_type = 1;
        self.dict.tpdo_map = [0x6064_0020, 0x606C_0020, 0, 0];
        self.dict.tpdo_count = 2;
        self.dict.tpdo_type = 1;
        let disabled = if joint { 0 } else { 0x8000_0000 };
        self.dict.rpdo_cob = u32::from(g.cob_id) | disabled;
        self.dict.tpdo_cob = u32::from(cob::tpdo(1, n).unwrap_or(0x180)) | disabled;
        self.rebuild_pdos();
        self.dict.unlocked = false;
        self.dict.staged_ok = false;
        self.dict.status &= !(status::UNLOCKED | status::STAGED);
        self.nmt.boot(n);
        let f = self.nmt.poll_transmit();
        self.queue(f);
        let _ = self.nmt.poll_event();
        self.dict.nmt = self.nmt.state();
        if let Some(e) = self.boot_emcy.take() {
            let f = e.to_frame(n);
            self.queue(f);
        }
        info!("node {} boot-up", n.get());
    }

    fn rebuild_pdos(&mut self) {
        let d = &self.dict;
        self.rpdo = (d.rpdo_cob & 0x8000_0000 == 0)
            .then(|| Dict::<F>::mapping(&d.rpdo_map, d.rpdo_count).ok())
            .flatten()
            .map(|m| {
                let t = TransmissionType::from_u8(d.rpdo_type);
                ((d.rpdo_cob & 0x7FF) as u16, m, RpdoLatch::new(t))
            });
        self.tpdo = (d.tpdo_cob & 0x8000_0000 == 0)
            .then(|| Dict::<F>::mapping(&d.tpdo_map, d.tpdo_count).ok())
            .flatten()
            .map(|m| {
                let t = TransmissionType::from_u8(d.tpdo_type);
                ((d.tpdo_cob & 0x7FF) as u16, m, TpdoTrigger::new(t))
            });
    }

    /// Run the module at `now`: read the chain input, handle every received frame, run timers,
    /// send what is due. Returns when it next needs to run even if no frame arrives.
    pub fn poll(&mut self, now: Instant) -> Option<Instant> {
        if self.confirm_pending {
            // The image runs its main loop: it confirms itself (else the next boot rolls back).
            self.confirm_pending = false;
            if let (Some(s), Some(l)) = (self.dict.store.as_mut(), self.dict.update) {
                match update::confirm(s.flash_mut(), &l) {
                    Ok(()) => {
                        self.dict.flash_status &= !od::flash_status::TRIAL;
                        self.dict.flash_status |= od::flash_status::UPDATED;
                    }
                    Err(_) => {
                        warn!("confirming the new image failed: the next boot rolls back");
                        self.dict.set_flash_error(od::flash_status::ERR_WRITE);
                    }
                }
            }
        }
        let chain = self.chain_in.is_high().unwrap_or(false);
        self.chain_in_level = chain;
        self.lss.set_chain_input(chain);
        for _ in 0..RX_PER_POLL {
            match self.can.receive() {
                Ok(f) => self.handle_frame(now, &f),
                Err(nb::Error::WouldBlock) => break,
                Err(nb::Error::Other(e)) => {
                    if e.kind() == embedded_can::ErrorKind::Overrun {
                        self.dict.rx_overruns = self.dict.rx_overruns.wrapping_add(1);
                        self.dict.status |= status::RX_OVERRUN;
                        warn!("CAN RX FIFO overrun");
                        self.emcy(emcy::code::CAN_OVERRUN, emcy::register::COMMUNICATION, 0);
                    } else {
                        break;
                    }
                }
            }
        }
        self.timers(now);
        self.update_chain_output();
        self.flush();
        if let Some(t) = self.reset_at
            && now >= t
            && self.txq.is_empty()
        {
            self.reset_requested = true;
        }
        self.next_wakeup()
    }

    fn update_chain_output(&mut self) {
        let want = self.lss.chain_output();
        if self.chain_out_level != Some(want) {
            let r = if want {
                self.chain_out.set_high()
            } else {
                self.chain_out.set_low()
            };
            self.chain_out_level = r.ok().map(|_| want);
        }
    }

    fn next_wakeup(&self) -> Option<Instant> {
        let mut t: Option<Instant> = None;
        let mut take = |x: Option<Instant>| {
            if let Some(x) = x {
                t = Some(t.map_or(x, |t| t.min(x)));
            }
        };
        take(self.reset_at);
        if self.node.is_some() {
            take(self.sdo.poll_timeout());
            take(self.hb.poll_timeout());
            take(self.host_hb.poll_timeout());
        }
        if let (Some(d), Some(last)) = (&self.drive, self.last_command)
            && d.state() == DriveState::Enabled
        {
            take(Some(
                last + self.cfg.command_deadline + Duration::from_micros(1),
            ));
        }
        t
    }

    fn handle_frame(&mut self, now: Instant, f: &CanFrame) {
        let Some(id) = f.cob_id() else { return };
        if id == cob::LSS_MASTER_TO_SLAVE {
            // A slave in LSS configuration state entered it while enabled and stays reachable
            // for LSS until it leaves it: the switch to waiting of a global un-configure must
            // reach module k+1 although module k, acting on the same frame, has just dropped
            // its enable output (the line is read once per poll). The enable output still
            // follows the real input.
            let latched = self.lss.mode() == LssMode::Configuration;
            self.lss.set_chain_input(self.chain_in_level || latched);
            self.lss.handle_frame(f);
            self.lss.set_chain_input(self.chain_in_level);
            let r = self.lss.poll_transmit();
            self.queue(r);
            if let Some(ev) = self.lss.poll_event() {
                self.lss_event(ev, now);
            }
            self.update_chain_output();
            return;
        }
        let Some(node) = self.node else { return };
        let state = self.nmt.state();
        if id == cob::NMT {
            self.nmt.handle_frame(f);
            while let Some(ev) = self.nmt.poll_event() {
                self.nmt_event(ev, now);
            }
            return;
        }
        if id == cob::SYNC {
            if state == NmtState::Operational {
                self.on_sync(now);
            }
            return;
        }
        if id == cob::sdo_rx(node) {
            if state.sdo_allowed() {
                self.sdo.handle_frame(now, f, &mut self.dict);
                self.apply_changes(now);
            }
            return;
        }
        if let Some(h) = self.host_node
            && id == cob::heartbeat(h)
        {
            self.host_hb.handle_frame(now, f);
            if self.dict.host_lost {
                self.dict.host_lost = false;
            }
            return;
        }
        if state == NmtState::Operational
            && let Some((cob_id, _, latch)) = self.rpdo.as_mut()
            && id == *cob_id
            && let Some((data, len)) = latch.on_frame(f.payload())
        {
            self.apply_rpdo(now, &data[..usize::from(len)]);
        }
    }

    fn lss_event(&mut self, ev: LssEvent, now: Instant) {
        match ev {
            LssEvent::NodeIdActivated(n) => self.start_node(n, now),
            LssEvent::Unconfigured => {
                self.stop_drive();
                self.node = None;
                self.dict.nmt = NmtState::Initialising;
            }
            LssEvent::Store { node_id } => {
                let ok = match (self.dict.store.as_mut(), self.cfg.layout.config) {
                    (Some(s), Some((base, slot))) => {
                        store_node_id(s.flash_mut(), base, slot, node_id)
                    }
                    _ => false,
                };
                if !ok {
                    warn!("LSS store of node-ID {} failed", node_id);
                }
            }
            LssEvent::BitTimingConfigured(_) | LssEvent::ActivateBitTiming(_) => {
                // The bit rate is fixed at 1 Mbit/s on this hardware.
            }
        }
    }

    fn nmt_event(&mut self, ev: NmtEvent, now: Instant) {
        match ev {
            NmtEvent::StateChanged { from, to } => {
                self.dict.nmt = to;
                if to != NmtState::PreOperational {
                    self.dict.unlocked = false;
                    self.dict.staged_ok = false;
                    self.dict.status &= !(status::UNLOCKED | status::STAGED);
                }
                if from == NmtState::Operational && self.drive_enabled() {
                    self.fault(
                        DriveFault::External,
                        EMCY_STATE,
                        emcy::register::COMMUNICATION,
                    );
                }
                if to == NmtState::Operational && self.drive.is_some() {
                    self.sample();
                }
            }
            NmtEvent::ResetNode | NmtEvent::ResetCommunication => {
                self.stop_drive();
                if ev == NmtEvent::ResetNode {
                    self.dict.cia = cia402::Drive::new();
                    self.dict.cia.power_up_done();
                    self.dict.controlword = 0;
                    self.dict.target_torque = 0;
                    self.dict.status &= !(status::HEARTBEAT_LOST | status::COMMAND_TIMEOUT);
                    self.dict.error_register &=
                        emcy::register::MANUFACTURER | emcy::register::GENERIC;
                    if self.dict.error_register == emcy::register::GENERIC {
                        self.dict.error_register = 0;
                    }
                }
                self.sdo.reset(&mut self.dict);
                // CiA 305: reset communication (part of reset node too) makes the pending
                // LSS node-ID the active one; pending 0xFF un-configures the node (silent, enable
                // output low). Reset node does *not* reload a stored node-ID (CiA 305 would):
                // a module addressed by its chain position keeps that node-ID, boots up with it,
                // and the host, seeing the boot-up, re-commissions.
                if let Some(ev @ LssEvent::Unconfigured) = self.lss.apply_pending() {
                    self.lss_event(ev, now);
                }
                if let Some(n) = self.lss.node_id() {
                    self.start_node(n, now);
                }
                self.update_chain_output();
            }
        }
    }

    fn drive_enabled(&self) -> bool {
        self.drive
            .as_ref()
            .is_some_and(|d| d.state() == DriveState::Enabled)
    }

    fn stop_drive(&mut self) {
        if let Some(d) = self.drive.as_mut() {
            let _ = d.stop();
        }
        self.last_command = None;
        self.dict.torque_actual = 0;
    }

    /// Safe stop with a CiA 402 fault and an EMCY.
    fn fault(&mut self, f: DriveFault, code: u16, reg: u8) {
        self.fault_vendor(f, code, reg, [0; 5]);
    }

    /// [`Self::fault`] with the EMCY's manufacturer bytes.
    fn fault_vendor(&mut self, f: DriveFault, code: u16, reg: u8, vendor: [u8; 5]) {
        if let Some(d) = self.drive.as_mut() {
            d.trip(f);
        }
        self.last_command = None;
        self.dict.torque_actual = 0;
        self.dict.cia.fault();
        self.dict.cia.fault_reaction_done();
        self.dict.error_register |= reg | emcy::register::PROFILE | emcy::register::GENERIC;
        if let Some(n) = self.node {
            let e = Emcy {
                error_code: code,
                error_register: self.dict.error_register,
                vendor,
            };
            let fr = e.to_frame(n);
            self.queue(fr);
        }
    }

    /// The CiA 402 fault and EMCY of a fault the drive latched by itself (limits, encoder).
    fn drive_fault(&mut self, f: DriveFault) {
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
                self.fault(f, EMCY_RPDO_TIMEOUT, emcy::register::COMMUNICATION);
            }
            DriveFault::Actuator | DriveFault::External => {
                self.dict.status |= status::HARDWARE;
                self.fault(f, emcy::code::CURRENT_OUTPUT, emcy::register::CURRENT);
            }
        }
    }

    /// Effects of dictionary writes.
    fn apply_changes(&mut self, now: Instant) {
        let ch = core::mem::take(&mut self.dict.changes);
        if ch == 0 {
            return;
        }
        let Some(node) = self.node else { return };
        if ch & CH_PRODUCER != 0 {
            let p = self.dict.producer_ms;
            let period = (p != 0).then(|| Duration::from_millis(u64::from(p)));
            self.hb.configure(node, period, now);
        }
        if ch & CH_CONSUMER != 0 {
            self.host_hb = HeartbeatConsumer::new();
            let v = self.dict.consumer;
            let ms = v & 0xFFFF;
            self.host_node = NodeId::new((v >> 16) as u8).filter(|_| ms != 0);
            self.dict.host_lost = false;
            if let Some(h) = self.host_node {
                let _ = self.host_hb.watch(h, Duration::from_millis(u64::from(ms)));
            }
        }
        if ch & CH_PDO != 0 {
            self.rebuild_pdos();
        }
        if ch & CH_STOPPED != 0 {
            self.stop_drive();
        }
        if ch & CH_RESET != 0 && self.reset_at.is_none() {
            self.reset_at = Some(now + PROGRAM_RESET_DELAY);
        }
        if ch & CH_CONTROLWORD != 0 {
            self.sync_drive(now);
        }
        if ch & CH_TORQUE != 0 {
            self.command(now);
        }
        if self.dict.unlocked {
            self.dict.status |= status::UNLOCKED;
        } else {
            self.dict.status &= !status::UNLOCKED;
        }
    }

    /// Follow the CiA 402 state with the power stage.
    fn sync_drive(&mut self, now: Instant) {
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
    fn command(&mut self, now: Instant) {
        if !self.dict.cia.follows_setpoint() || !self.drive_enabled() {
            return;
        }
        let rated = self.rated_torque;
        let max = f32::from(self.dict.max_torque) / 1000.0 * rated;
        let tau = (f32::from(self.dict.target_torque) / 1000.0 * rated).clamp(-max, max);
        let Some(d) = self.drive.as_mut() else { return };
        match d.command_torque(tau, now) {
            Ok(a) => {
                self.last_command = Some(now);
                self.dict.torque_actual = if rated > 0.0 {
                    (a.torque / rated * 1000.0).clamp(-32768.0, 32767.0) as i16
                } else {
                    0
                };
            }
            Err(_) => {
                let f = d.fault().unwrap_or(DriveFault::Actuator);
                self.drive_fault(f);
            }
        }
    }

    fn apply_rpdo(&mut self, now: Instant, data: &[u8]) {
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
        for (e, v) in entries[..n].iter().zip(values) {
            match (e.index, e.sub) {
                (0x6071, 0) => {
                    self.dict.target_torque = v as u16 as i16;
                    self.dict.changes |= CH_TORQUE;
                }
                (0x6040, 0) => {
                    let cw = v as u16;
                    let cmd = Command::decode(cw);
                    if (self.dict.torque_allowed && self.dict.program_running)
                        || !matches!(cmd, Command::SwitchOn | Command::EnableOperation)
                    {
                        self.dict.controlword = cw;
                        if !self.dict.host_lost {
                            self.dict.cia.clear_fault_condition();
                        }
                        self.dict.cia.handle_controlword(cw);
                        self.dict.changes |= CH_CONTROLWORD;
                    }
                }
                _ => {}
            }
        }
        self.apply_changes(now);
    }

    /// Encoder → 0x6064 / 0x606C.
    fn sample(&mut self) {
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

    fn on_sync(&mut self, now: Instant) {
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

    fn timers(&mut self, now: Instant) {
        if self.node.is_none() {
            return;
        }
        self.sdo.handle_timeout(now, &mut self.dict);
        self.hb.handle_timeout(now, self.nmt.state());
        let f = self.hb.poll_transmit();
        self.queue(f);
        self.host_hb.handle_timeout(now);
        while let Some(ev) = self.host_hb.poll_event() {
            if let HeartbeatEvent::Timeout(h) = ev {
                warn!("host heartbeat (node {}) lost", h.get());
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
        }
        if let Some(d) = self.drive.as_mut()
            && let Some(f) = d.poll(now)
        {
            self.drive_fault(f);
        }
    }

    fn flush(&mut self) {
        while let Some(f) = self.txq.front() {
            match self.can.transmit(f) {
                Ok(_) => {
                    self.txq.pop_front();
                }
                Err(nb::Error::WouldBlock) => return,
                Err(nb::Error::Other(_)) => {
                    self.txq.pop_front();
                    self.tx_dropped = self.tx_dropped.wrapping_add(1);
                }
            }
        }
        if self.node.is_none() {
            return;
        }
        // SDO frames last: a block upload streams as fast as mailboxes free.
        while let Some(f) = self.sdo.poll_transmit(&mut self.dict) {
            match self.can.transmit(&f) {
                Ok(_) => {}
                Err(nb::Error::WouldBlock) => {
                    self.queue(Some(f));
                    return;
                }
                Err(nb::Error::Other(_)) => {
                    self.tx_dropped = self.tx_dropped.wrapping_add(1);
                }
            }
        }
    }
}

/// Node-ID used by the protocol objects before LSS assigns one (never on the wire: nothing is
/// sent or served without an active node-ID).
const PLACEHOLDER_NODE: NodeId = match NodeId::new(1) {
    Some(n) => n,
    None => panic!("1 is a valid node-ID"),
};

fn round_i32(x: f64) -> i32 {
    let r = if x >= 0.0 { x + 0.5 } else { x - 0.5 };
    r.clamp(f64::from(i32::MIN), f64::from(i32::MAX)) as i32
}

/// Node-ID stored by LSS in the config region, if any and valid.
fn load_node_id<F: NorFlash>(flash: &mut F, base: u32, slot: u32) -> Option<NodeId> {
    let mut s = RecordStore::new(flash, base, slot).ok()?;
    let mut b = [0u8; 2];
    let n = s.load(&mut b).ok()?;
    (n == 2 && b[0] == CONFIG_VERSION)
        .then(|| NodeId::new(b[1]))
        .flatten()
}

/// Store the node-ID (0xFF = unconfigured) in the config region.
fn store_node_id<F: NorFlash>(flash: &mut F, base: u32, slot: u32, node_id: u8) -> bool {
    match RecordStore::new(flash, base, slot) {
        Ok(mut s) => s.store(&[CONFIG_VERSION, node_id]).is_ok(),
        Err(_) => false,
    }
}

/// Write the LSS node configuration into a flash image (what an earlier LSS "store
/// configuration" leaves behind), e.g. for a simulated assembly booting with stored node-IDs.
pub fn write_stored_node_id<F: NorFlash>(
    flash: &mut F,
    layout: &FlashLayout,
    node_id: NodeId,
) -> bool {
    match layout.config {
        Some((base, slot)) => store_node_id(flash, base, slot, node_id.get()),
        None => false,
    }
}
