//! The modrob device profile: the one contract between module firmware and host. Every object the
//! firmware serves and the host reads or writes (index, sub-index, meaning), the bits of the
//! module status 0x2004 and flash status 0x1F57, the EMCY codes modrob raises, the object table
//! [`OBJECTS`] (the one table the firmware's SDO server checks every access against and from which
//! `modrob eds` writes the EDS), and the torque scaling N·m ↔ ‰ of rated torque
//! ([`permille_from_nm`], [`nm_from_permille`], [`limit_permille`]).
//!
//! CiA 402 object indices are those of [`crate::cia402::obj`], re-exported here so that a user of
//! the profile finds every index in one place.
//!
//! Only a joint module is a CiA 402 drive: [`DeviceProfile::of`] picks the table a module serves
//! from its record's kind. A joint serves [`OBJECTS`] (all rows below); a link or end-effector
//! module serves [`GENERIC_OBJECTS`]: device type 0, no PDO objects (0x1400–0x1A00), no CiA 402
//! objects (0x6000–0x9FFF). Without a valid record the firmware decides by its hardware: drive
//! hardware serves the drive table (and refuses torque), none the generic one.
//!
//! | index | sub | name | type | access | notes |
//! |------:|----:|------|------|--------|-------|
//! | 0x1000 | 0 | Device type | U32 | ro | joint: 0x0002_0192 (CiA 402 servo drive); link, end effector, no record: 0 (no device profile) |
//! | 0x1001 | 0 | Error register | U8 | ro | bit 0 generic, 4 communication, 5 profile, 7 manufacturer (record) |
//! | 0x1005 | 0 | COB-ID SYNC | U32 | rw | 0x80; the module consumes SYNC only: a write is accepted only for CAN-ID 0x080, 11 bit, bit 30 (produce) clear, else abort 0x06090030 |
//! | 0x1008 | 0 | Manufacturer device name | VISIBLE_STRING | ro | the record's module name |
//! | 0x1014 | 0 | COB-ID EMCY | U32 | rw | 0x80 + node-ID, bit 31 set = EMCY off; only bit 31 may change (another CAN-ID aborts 0x06090030) |
//! | 0x1010 | 1 | Save all parameters | U32 | rw | write "save" (0x6576_6173) to commit a staged record |
//! | 0x1016 | 1 | Consumer heartbeat time | U32 | rw | `node << 16 \| ms`; the host's heartbeat |
//! | 0x1017 | 0 | Producer heartbeat time | U16 | rw | ms, 0 = off |
//! | 0x1018 | 1..4 | Identity | U32 | ro | vendor, product, revision, serial — from the record |
//! | 0x1400 | 1, 2 | RPDO1 communication | U32, U8 | rw | COB-ID (default: torque group, see `protocol::pdo`), type 1 (sync) |
//! | 0x1600 | 0..4 | RPDO1 mapping | U8, U32 | rw | default: slot dummies + 0x6071 |
//! | 0x1800 | 1, 2 | TPDO1 communication | U32, U8 | rw | COB-ID 0x180 + node, type 1 (every SYNC) |
//! | 0x1A00 | 0..2 | TPDO1 mapping | U8, U32 | rw | default: 0x6064 (32 bit), 0x606C (32 bit) |
//! | 0x2000 | 0 | Module record | DOMAIN | rw | `protocol::record::encode` bytes; writable only when unlocked |
//! | 0x2001 | 0 | Record CRC | U32 | ro | CRC-32 trailer of the served record (0 if none) |
//! | 0x2002 | 0 | Record version | U8 | ro | version byte of the served record (0 if none) |
//! | 0x2003 | 0 | Characterization unlock | U32 | rw | write [`UNLOCK_KEY`] in pre-operational to allow 0x2000 writes |
//! | 0x2004 | 0 | Module status | U32 | ro | see [`status`] |
//! | 0x2005 | 0 | CAN RX overruns | U32 | ro | times the RX FIFO overflowed |
//! | 0x6040 | 0 | Controlword | U16 | rw | CiA 402 |
//! | 0x6041 | 0 | Statusword | U16 | ro | CiA 402 |
//! | 0x6060 | 0 | Modes of operation | I8 | rw | only 10 (cyclic synchronous torque) accepted |
//! | 0x6061 | 0 | Modes of operation display | I8 | ro | |
//! | 0x6064 | 0 | Position actual value | I32 | ro | encoder counts (joint side, see 0x2006) |
//! | 0x606C | 0 | Velocity actual value | I32 | ro | counts/s |
//! | 0x6071 | 0 | Target torque | I16 | rw | ‰ of 0x6076 |
//! | 0x6072 | 0 | Max torque | U16 | rw | ‰ of 0x6076; default = record torque limit |
//! | 0x6076 | 0 | Motor rated torque | U32 | ro | mN·m (joint side; the record's rated torque) |
//! | 0x6077 | 0 | Torque actual value | I16 | ro | ‰ of 0x6076 (the torque the commanded current produces) |
//! | 0x607D | 1, 2 | Software position limit: min, max | I32 | ro | encoder counts: the record's `lower_limit`, `upper_limit` (enforced by the firmware's drive) |
//! | 0x607F | 0 | Max profile velocity | U32 | ro | counts/s: the record's `velocity_limit` (joint side, the units of 0x606C; 0x6080 would be motor rpm) |
//! | 0x2006 | 0 | Encoder counts per revolution | U32 | ro | joint side |
//! | 0x6502 | 0 | Supported drive modes | U32 | ro | bit 9: cyclic synchronous torque, the only mode ([`SUPPORTED_DRIVE_MODES_VALUE`]) |
//! | 0x1F50 | 1 | Program data | DOMAIN | wo | CiA 302-3: the update image (`modrob firmware pack`), streamed to the dfu slot; pre-operational, program stopped |
//! | 0x1F51 | 1 | Program control | U8 | rw | write 0 stop, 1 start, 2 reset, 3 clear; reads 1 running / 0 stopped |
//! | 0x1F56 | 1 | Program software identification | U32 | ro | of the running image (its header) |
//! | 0x1F57 | 1 | Flash status identification | U32 | ro | see [`flash_status`] |

use crate::od::{Access, DataType, DefaultValue, ObjectInfo};

pub use crate::cia402::obj::{
    CONTROLWORD, MAX_PROFILE_VELOCITY, MAX_TORQUE, MODES_OF_OPERATION, MODES_OF_OPERATION_DISPLAY,
    MOTOR_RATED_TORQUE, POSITION_ACTUAL, SOFTWARE_POSITION_LIMIT, STATUSWORD,
    SUPPORTED_DRIVE_MODES, TARGET_TORQUE, TORQUE_ACTUAL, VELOCITY_ACTUAL,
};
use crate::record::ModuleKind;

/// Device type.
pub const DEVICE_TYPE: u16 = 0x1000;
/// Error register.
pub const ERROR_REGISTER: u16 = 0x1001;
/// COB-ID SYNC (CiA 301 7.5.2.5).
pub const SYNC_COB_ID: u16 = 0x1005;
/// Manufacturer device name.
pub const DEVICE_NAME: u16 = 0x1008;
/// Store parameters.
pub const STORE: u16 = 0x1010;
/// COB-ID EMCY (CiA 301 7.5.2.17).
pub const EMCY_COB_ID: u16 = 0x1014;
/// Consumer heartbeat time.
pub const CONSUMER_HEARTBEAT: u16 = 0x1016;
/// Producer heartbeat time.
pub const PRODUCER_HEARTBEAT: u16 = 0x1017;
/// Identity.
pub const IDENTITY: u16 = 0x1018;
/// RPDO1 communication parameters.
pub const RPDO1_COMM: u16 = 0x1400;
/// RPDO1 mapping.
pub const RPDO1_MAP: u16 = 0x1600;
/// TPDO1 communication parameters.
pub const TPDO1_COMM: u16 = 0x1800;
/// TPDO1 mapping.
pub const TPDO1_MAP: u16 = 0x1A00;
/// The module record (DOMAIN).
pub const RECORD: u16 = 0x2000;
/// CRC-32 of the record.
pub const RECORD_CRC: u16 = 0x2001;
/// Record format version.
pub const RECORD_VERSION: u16 = 0x2002;
/// Characterization unlock.
pub const UNLOCK: u16 = 0x2003;
/// Module status bit field ([`status`]).
pub const STATUS: u16 = 0x2004;
/// RX FIFO overrun count.
pub const RX_OVERRUNS: u16 = 0x2005;
/// Encoder counts per joint revolution.
pub const COUNTS_PER_REV: u16 = 0x2006;
/// Sub-index of 0x1018 (identity): vendor-ID.
pub const IDENTITY_VENDOR: u8 = 1;
/// Sub-index of 0x1018 (identity): product code.
pub const IDENTITY_PRODUCT: u8 = 2;
/// Sub-index of 0x1018 (identity): revision number.
pub const IDENTITY_REVISION: u8 = 3;
/// Sub-index of 0x1018 (identity): serial number.
pub const IDENTITY_SERIAL: u8 = 4;
/// Sub-index of a PDO communication parameter (0x1400, 0x1800): COB-ID (bit 31 = disabled).
pub const PDO_COB_ID: u8 = 1;
/// Sub-index of a PDO communication parameter (0x1400, 0x1800): transmission type.
pub const PDO_TRANSMISSION_TYPE: u8 = 2;
/// Bit 31 of a PDO COB-ID (0x1400:1, 0x1800:1): the PDO is disabled.
pub const PDO_DISABLED: u32 = 0x8000_0000;
/// The sub-index 1 of the CiA 302-3 program objects 0x1F50..=0x1F57 (program number 1, the only one).
pub const PROGRAM_NUMBER: u8 = 1;
/// TPDO1 mapping entry: 0x6064 position actual value, 32 bit (the default first entry).
pub const MAP_POSITION: u32 = (POSITION_ACTUAL as u32) << 16 | 32;
/// TPDO1 mapping entry: 0x606C velocity actual value, 32 bit (the default second entry).
pub const MAP_VELOCITY: u32 = (VELOCITY_ACTUAL as u32) << 16 | 32;

/// EMCY codes modrob modules send (CiA 301 / CiA 402 codes; `crate::emcy::code` names them all),
/// with what each means on a modrob module.
pub mod emcy_code {
    pub use crate::emcy::code::{
        CAN_OVERRUN, CURRENT_OUTPUT, DATA_SET, HARDWARE, HEARTBEAT, PDO_LENGTH, POSITION_LIMIT,
        RPDO_TIMEOUT, SENSOR, VELOCITY_LIMIT,
    };
    /// Leaving operational while the drive is enabled (CiA 301 0x8100 "communication, generic").
    pub const STATE: u16 = crate::emcy::code::COMMUNICATION;
}

/// CiA 302-3 program data (DOMAIN, sub 1).
pub const PROGRAM_DATA: u16 = 0x1F50;
/// CiA 302-3 program control (U8, sub 1).
pub const PROGRAM_CONTROL: u16 = 0x1F51;
/// CiA 302-3 program software identification (U32, sub 1).
pub const PROGRAM_SOFTWARE_ID: u16 = 0x1F56;
/// CiA 302-3 flash status identification (U32, sub 1).
pub const FLASH_STATUS: u16 = 0x1F57;
/// 0x1F51 value: stop the program (required before a download; torque is refused while stopped).
pub const PROGRAM_STOP: u32 = 0;
/// 0x1F51 value: start the program — after a verified download: install it (reset, the boot
/// decision copies it to the active slot, it boots on trial and confirms itself).
pub const PROGRAM_START: u32 = 1;
/// 0x1F51 value: reset the program (a warm reset, no install).
pub const PROGRAM_RESET: u32 = 2;
/// 0x1F51 value: clear the program slot (invalidates the dfu slot, starts a new update log).
pub const PROGRAM_CLEAR: u32 = 3;

/// Bits of the flash status object 0x1F57:1 (U32; bit 0 and bits 1..=7 as CiA 302-3, bits 16..
/// manufacturer-specific).
pub mod flash_status {
    /// Bit 0: a download is in progress.
    pub const IN_PROGRESS: u32 = 1 << 0;
    /// Bits 1..=7: error code of the last program operation (the values below, shifted by 1).
    pub const ERROR_MASK: u32 = 0xFE;
    /// Error code: no valid program.
    pub const ERR_NO_PROGRAM: u32 = 1;
    /// Error code: data format unknown (magic or format version).
    pub const ERR_FORMAT_UNKNOWN: u32 = 2;
    /// Error code: data format error or data CRC error.
    pub const ERR_FORMAT: u32 = 3;
    /// Error code: flash write error.
    pub const ERR_WRITE: u32 = 5;
    /// Error code: general address error (image size does not fit or disagrees with its header).
    pub const ERR_ADDRESS: u32 = 6;
    /// Bit 16: a downloaded image verified (CRC read back from flash) and waits for "start".
    pub const READY: u32 = 1 << 16;
    /// Bit 17: the last update did not confirm and was rolled back to the previous image.
    pub const ROLLED_BACK: u32 = 1 << 17;
    /// Bit 18: the last install found no valid image in the dfu slot; nothing was installed.
    pub const INSTALL_FAILED: u32 = 1 << 18;
    /// Bit 19: the running image booted on trial and has not confirmed yet.
    pub const TRIAL: u32 = 1 << 19;
    /// Bit 20: the running image was installed by the last update and confirmed.
    pub const UPDATED: u32 = 1 << 20;
}

/// Value of 0x1000 of a joint module: CiA 402 (0x192) servo drive (additional information 0x0002).
pub const DEVICE_TYPE_VALUE: u32 = 0x0002_0192;
/// Value of 0x1000 of a link or end-effector module: no standardized device profile (CiA 301).
pub const DEVICE_TYPE_GENERIC: u32 = 0;
/// Value of 0x6502 (supported drive modes) of a joint module: cyclic synchronous torque only.
pub const SUPPORTED_DRIVE_MODES_VALUE: u32 = crate::cia402::supported_modes::CST;
/// Value of 0x1005 (COB-ID SYNC): the SYNC COB-ID 0x080, consumer only (bit 30 clear).
pub const SYNC_COB_ID_VALUE: u32 = crate::cob::SYNC as u32;
/// Bit 31 of 0x1014 (COB-ID EMCY): set = the EMCY is not valid (the module sends none).
pub const EMCY_NOT_VALID: u32 = 0x8000_0000;
/// Bit 30 of 0x1005 (COB-ID SYNC): set = the device generates SYNC (a module never does).
pub const SYNC_GENERATE: u32 = 0x4000_0000;
/// Bit 29 of a COB-ID object (0x1005, 0x1014): set = 29-bit CAN-ID (modules use 11-bit only).
pub const COB_ID_EXTENDED: u32 = 0x2000_0000;

/// Which device profile a module claims: the object table it serves and its device type 0x1000.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum DeviceProfile {
    /// A joint module: a CiA 402 servo drive in cyclic synchronous torque mode ([`OBJECTS`]).
    Drive,
    /// A link or end-effector module: CiA 301 only, no PDOs
    /// ([`GENERIC_OBJECTS`]).
    Generic,
}

impl DeviceProfile {
    /// The profile of a module whose record has `kind`; `None` (no valid record) is generic
    /// here (the firmware makes a module with drive hardware a drive then).
    pub const fn of(kind: Option<ModuleKind>) -> Self {
        match kind {
            Some(ModuleKind::Joint) => DeviceProfile::Drive,
            _ => DeviceProfile::Generic,
        }
    }
    /// The object table the module serves (sorted by index, sub).
    pub const fn objects(self) -> &'static [ObjectInfo] {
        match self {
            DeviceProfile::Drive => DRIVE_TABLE,
            DeviceProfile::Generic => &GENERIC_TABLE,
        }
    }
    /// The value of device type 0x1000.
    pub const fn device_type(self) -> u32 {
        match self {
            DeviceProfile::Drive => DEVICE_TYPE_VALUE,
            DeviceProfile::Generic => DEVICE_TYPE_GENERIC,
        }
    }
    /// Does the table hold PDO parameters (a joint's RPDO1 / TPDO1)?
    pub const fn has_pdos(self) -> bool {
        matches!(self, DeviceProfile::Drive)
    }
}
/// The "save" signature (ASCII `s a v e`, little endian) written to 0x1010 sub 1.
pub const SAVE_SIGNATURE: u32 = 0x6576_6173;
/// The key (ASCII `c h a r`, little endian) written to 0x2003 to enter the characterization state.
pub const UNLOCK_KEY: u32 = 0x7261_6863;

/// Bits of the module status object 0x2004 (U32).
pub mod status {
    /// Bits 0..=3: record status code, see [`RECORD_VALID`] … [`RECORD_INVALID`].
    pub const RECORD_MASK: u32 = 0xF;
    /// The stored record decoded and validated.
    pub const RECORD_VALID: u32 = 0;
    /// No record stored (both flash slots blank).
    pub const RECORD_MISSING: u32 = 1;
    /// The record storage is unreadable (both slots corrupt, flash error).
    pub const RECORD_UNREADABLE: u32 = 2;
    /// The stored bytes do not decode (version, CRC, layout).
    pub const RECORD_UNDECODABLE: u32 = 3;
    /// The record decodes but a field is out of range.
    pub const RECORD_INVALID: u32 = 4;
    /// Torque can never be enabled (no valid joint record, or a link module).
    pub const TORQUE_REFUSED: u32 = 1 << 4;
    /// The characterization state is unlocked (0x2003).
    pub const UNLOCKED: u32 = 1 << 5;
    /// A downloaded record is staged and waits for "save" on 0x1010.
    pub const STAGED: u32 = 1 << 6;
    /// The last "save" failed in flash (the previous record stays in force).
    pub const STORE_FAILED: u32 = 1 << 7;
    /// The RX FIFO overflowed at least once since boot.
    pub const RX_OVERRUN: u32 = 1 << 8;
    /// The host heartbeat (0x1016) was lost.
    pub const HEARTBEAT_LOST: u32 = 1 << 9;
    /// A torque command missed its deadline.
    pub const COMMAND_TIMEOUT: u32 = 1 << 10;
    /// The actuator or encoder reported an error.
    pub const HARDWARE: u32 = 1 << 11;
    /// A staged record was committed since boot; it is served after the next reset.
    pub const COMMITTED: u32 = 1 << 12;
    /// The joint went beyond a record limit plus the drive's margin (EMCY 0x8612 / 0x8400);
    /// cleared by the fault reset.
    pub const JOINT_LIMIT: u32 = 1 << 13;
}

// ---------------------------------------------------------------------------------------------
// Torque scaling: target torque 0x6071, max torque 0x6072 and torque actual value 0x6077 are in
// per mille (‰) of the motor rated torque 0x6076 (CiA 402). Rated torque and torques here are
// joint side, N·m for a revolute joint (N for a prismatic one).
// ---------------------------------------------------------------------------------------------

/// `tau_nm` (N·m) as ‰ of `rated_nm` (N·m): `1000 · τ / τ_rated`, rounded to the nearest integer
/// (halves away from zero), saturated at `i16::MIN..=i16::MAX`. A rated torque that is not
/// positive (or not a number), or a torque that is not a number, gives 0 — a module without a
/// rated torque is never commanded.
pub fn permille_from_nm(tau_nm: f64, rated_nm: f64) -> i16 {
    if rated_nm.is_nan() || rated_nm <= 0.0 {
        return 0;
    }
    let x = 1000.0 * tau_nm / rated_nm;
    if x.is_nan() {
        return 0;
    }
    // Saturate first: the rounding below then works on i32 exactly.
    let x = x.clamp(f64::from(i16::MIN), f64::from(i16::MAX));
    let t = x as i32; // toward zero
    let frac = x - f64::from(t); // exact: |x| < 2^15
    let r = if frac >= 0.5 {
        t + 1
    } else if frac <= -0.5 {
        t - 1
    } else {
        t
    };
    r.clamp(i32::from(i16::MIN), i32::from(i16::MAX)) as i16
}

/// `permille` ‰ of `rated_nm` (N·m) in N·m: `permille / 1000 · τ_rated`. Takes an `i32` so that
/// both the signed commands (0x6071, 0x6077: `i16`) and the unsigned limit (0x6072: `u16`) fit.
pub fn nm_from_permille(permille: i32, rated_nm: f64) -> f64 {
    f64::from(permille) / 1000.0 * rated_nm
}

/// The torque limit `limit_nm` (N·m) as ‰ of `rated_nm` (N·m), the value of max torque 0x6072:
/// `⌊1000 · limit / τ_rated⌋` (rounded down, so that the limit in ‰ never exceeds the record's
/// limit), saturated at `0..=u16::MAX`. A rated torque that is not positive (or not a number)
/// gives 0. The host's largest command is this value saturated at `i16::MAX`
/// ([`max_command_permille`]).
pub fn limit_permille(limit_nm: f64, rated_nm: f64) -> u16 {
    if rated_nm.is_nan() || rated_nm <= 0.0 {
        return 0;
    }
    let x = 1000.0 * limit_nm / rated_nm;
    if x.is_nan() {
        return 0;
    }
    // Non-negative after the clamp: truncation is the floor.
    x.clamp(0.0, f64::from(u16::MAX)) as u16
}

/// The largest target torque 0x6071 (`i16`, ‰) a host sends for a joint whose torque limit is
/// `limit_nm` and rated torque `rated_nm` (N·m): [`limit_permille`] saturated at `i16::MAX`.
pub fn max_command_permille(limit_nm: f64, rated_nm: f64) -> i16 {
    i16::try_from(limit_permille(limit_nm, rated_nm)).unwrap_or(i16::MAX)
}

const fn var(
    index: u16,
    sub: u8,
    name: &'static str,
    data_type: DataType,
    access: Access,
    default: DefaultValue,
) -> ObjectInfo {
    ObjectInfo {
        index,
        sub,
        name,
        data_type,
        access,
        pdo_mappable: false,
        default,
    }
}

const fn mappable(
    index: u16,
    name: &'static str,
    data_type: DataType,
    access: Access,
    default: DefaultValue,
) -> ObjectInfo {
    ObjectInfo {
        index,
        sub: 0,
        name,
        data_type,
        access,
        pdo_mappable: true,
        default,
    }
}

use Access::{Const, Ro, Rw, Wo};
use DataType::{Domain, I8, I16, I32, U8, U16, U32, VisibleString};
use DefaultValue::{NodeIdPlus, None as NoDefault, Unsigned};

/// The module's object dictionary, sorted by (index, sub). Every RECORD lists its sub-index 0
/// ("highest sub-index supported", or the number of mapped objects), and that entry carries the
/// RECORD's name: `host::eds` names a RECORD after its first entry, so `[1018]` is "Identity" and
/// tools find `node.sdo["Identity"]["Serial number"]`.
pub static OBJECTS: &[ObjectInfo] = DRIVE_TABLE;

/// The generic module's object dictionary (link, end effector): [`OBJECTS`] without the PDO
/// parameters 0x1400..=0x1BFF and without the device profile area 0x6000..=0x9FFF, device type 0.
pub static GENERIC_OBJECTS: &[ObjectInfo] = &GENERIC_TABLE;

/// Is `index` in the generic table (communication and manufacturer objects, no PDOs)?
const fn generic_index(index: u16) -> bool {
    index < 0x6000 && !(index >= 0x1400 && index <= 0x1BFF)
}

const fn generic_len(t: &[ObjectInfo]) -> usize {
    let mut n = 0;
    let mut i = 0;
    while i < t.len() {
        if generic_index(t[i].index) {
            n += 1;
        }
        i += 1;
    }
    n
}

const GENERIC_LEN: usize = generic_len(DRIVE_TABLE);

const GENERIC_TABLE: [ObjectInfo; GENERIC_LEN] = {
    let mut out = [DRIVE_TABLE[0]; GENERIC_LEN];
    let mut n = 0;
    let mut i = 0;
    while i < DRIVE_TABLE.len() {
        let o = DRIVE_TABLE[i];
        if generic_index(o.index) {
            out[n] = if o.index == DEVICE_TYPE {
                ObjectInfo {
                    default: Unsigned(DEVICE_TYPE_GENERIC as u64),
                    ..o
                }
            } else {
                o
            };
            n += 1;
        }
        i += 1;
    }
    out
};

const DRIVE_TABLE: &[ObjectInfo] = &[
    var(
        DEVICE_TYPE,
        0,
        "Device type",
        U32,
        Ro,
        Unsigned(DEVICE_TYPE_VALUE as u64),
    ),
    var(ERROR_REGISTER, 0, "Error register", U8, Ro, Unsigned(0)),
    var(
        SYNC_COB_ID,
        0,
        "COB-ID SYNC",
        U32,
        Rw,
        Unsigned(SYNC_COB_ID_VALUE as u64),
    ),
    var(
        DEVICE_NAME,
        0,
        "Manufacturer device name",
        VisibleString,
        Ro,
        NoDefault,
    ),
    var(STORE, 0, "Store parameters", U8, Const, Unsigned(1)),
    var(STORE, 1, "Save all parameters", U32, Rw, Unsigned(1)),
    var(EMCY_COB_ID, 0, "COB-ID EMCY", U32, Rw, NodeIdPlus(0x80)),
    var(
        CONSUMER_HEARTBEAT,
        0,
        "Consumer heartbeat time",
        U8,
        Const,
        Unsigned(1),
    ),
    var(
        CONSUMER_HEARTBEAT,
        1,
        "Consumer heartbeat time",
        U32,
        Rw,
        Unsigned(0),
    ),
    var(
        PRODUCER_HEARTBEAT,
        0,
        "Producer heartbeat time",
        U16,
        Rw,
        Unsigned(0),
    ),
    var(IDENTITY, 0, "Identity", U8, Const, Unsigned(4)),
    var(IDENTITY, 1, "Vendor-ID", U32, Ro, NoDefault),
    var(IDENTITY, 2, "Product code", U32, Ro, NoDefault),
    var(IDENTITY, 3, "Revision number", U32, Ro, NoDefault),
    var(IDENTITY, 4, "Serial number", U32, Ro, NoDefault),
    var(
        RPDO1_COMM,
        0,
        "RPDO1 communication parameter",
        U8,
        Const,
        Unsigned(2),
    ),
    var(RPDO1_COMM, 1, "COB-ID used by RPDO", U32, Rw, NoDefault),
    var(RPDO1_COMM, 2, "Transmission type", U8, Rw, Unsigned(1)),
    var(RPDO1_MAP, 0, "RPDO1 mapping parameter", U8, Rw, NoDefault),
    var(RPDO1_MAP, 1, "Application object 1", U32, Rw, NoDefault),
    var(RPDO1_MAP, 2, "Application object 2", U32, Rw, NoDefault),
    var(RPDO1_MAP, 3, "Application object 3", U32, Rw, NoDefault),
    var(RPDO1_MAP, 4, "Application object 4", U32, Rw, NoDefault),
    var(
        TPDO1_COMM,
        0,
        "TPDO1 communication parameter",
        U8,
        Const,
        Unsigned(2),
    ),
    var(
        TPDO1_COMM,
        1,
        "COB-ID used by TPDO",
        U32,
        Rw,
        NodeIdPlus(0x180),
    ),
    var(TPDO1_COMM, 2, "Transmission type", U8, Rw, Unsigned(1)),
    var(TPDO1_MAP, 0, "TPDO1 mapping parameter", U8, Rw, Unsigned(2)),
    var(
        TPDO1_MAP,
        1,
        "Application object 1",
        U32,
        Rw,
        Unsigned(MAP_POSITION as u64),
    ),
    var(
        TPDO1_MAP,
        2,
        "Application object 2",
        U32,
        Rw,
        Unsigned(MAP_VELOCITY as u64),
    ),
    var(PROGRAM_DATA, 0, "Program data", U8, Const, Unsigned(1)),
    var(PROGRAM_DATA, 1, "Program number 1", Domain, Wo, NoDefault),
    var(
        PROGRAM_CONTROL,
        0,
        "Program control",
        U8,
        Const,
        Unsigned(1),
    ),
    var(PROGRAM_CONTROL, 1, "Program number 1", U8, Rw, NoDefault),
    var(
        PROGRAM_SOFTWARE_ID,
        0,
        "Program software identification",
        U8,
        Const,
        Unsigned(1),
    ),
    var(
        PROGRAM_SOFTWARE_ID,
        1,
        "Program number 1",
        U32,
        Ro,
        NoDefault,
    ),
    var(
        FLASH_STATUS,
        0,
        "Flash status identification",
        U8,
        Const,
        Unsigned(1),
    ),
    var(FLASH_STATUS, 1, "Program number 1", U32, Ro, NoDefault),
    var(RECORD, 0, "Module record", Domain, Rw, NoDefault),
    var(RECORD_CRC, 0, "Module record CRC", U32, Ro, NoDefault),
    var(
        RECORD_VERSION,
        0,
        "Module record version",
        U8,
        Ro,
        NoDefault,
    ),
    var(UNLOCK, 0, "Characterization unlock", U32, Rw, Unsigned(0)),
    var(STATUS, 0, "Module status", U32, Ro, NoDefault),
    var(RX_OVERRUNS, 0, "CAN RX overruns", U32, Ro, Unsigned(0)),
    var(
        COUNTS_PER_REV,
        0,
        "Encoder counts per revolution",
        U32,
        Ro,
        NoDefault,
    ),
    mappable(CONTROLWORD, "Controlword", U16, Rw, Unsigned(0)),
    mappable(STATUSWORD, "Statusword", U16, Ro, NoDefault),
    var(
        MODES_OF_OPERATION,
        0,
        "Modes of operation",
        I8,
        Rw,
        DefaultValue::Signed(0),
    ),
    mappable(
        MODES_OF_OPERATION_DISPLAY,
        "Modes of operation display",
        I8,
        Ro,
        NoDefault,
    ),
    mappable(POSITION_ACTUAL, "Position actual value", I32, Ro, NoDefault),
    mappable(VELOCITY_ACTUAL, "Velocity actual value", I32, Ro, NoDefault),
    mappable(
        TARGET_TORQUE,
        "Target torque",
        I16,
        Rw,
        DefaultValue::Signed(0),
    ),
    var(MAX_TORQUE, 0, "Max torque", U16, Rw, NoDefault),
    var(
        MOTOR_RATED_TORQUE,
        0,
        "Motor rated torque",
        U32,
        Ro,
        NoDefault,
    ),
    mappable(TORQUE_ACTUAL, "Torque actual value", I16, Ro, NoDefault),
    var(
        SOFTWARE_POSITION_LIMIT,
        0,
        "Software position limit",
        U8,
        Const,
        Unsigned(2),
    ),
    var(
        SOFTWARE_POSITION_LIMIT,
        1,
        "Min position limit",
        I32,
        Ro,
        NoDefault,
    ),
    var(
        SOFTWARE_POSITION_LIMIT,
        2,
        "Max position limit",
        I32,
        Ro,
        NoDefault,
    ),
    var(
        MAX_PROFILE_VELOCITY,
        0,
        "Max profile velocity",
        U32,
        Ro,
        NoDefault,
    ),
    var(
        SUPPORTED_DRIVE_MODES,
        0,
        "Supported drive modes",
        U32,
        Ro,
        Unsigned(SUPPORTED_DRIVE_MODES_VALUE as u64),
    ),
];

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn table_is_sorted_and_unique() {
        for w in OBJECTS.windows(2) {
            assert!(
                (w[0].index, w[0].sub) < (w[1].index, w[1].sub),
                "{:#06x}:{} before {:#06x}:{}",
                w[0].index,
                w[0].sub,
                w[1].index,
                w[1].sub
            );
        }
    }

    #[test]
    fn save_and_unlock_signatures_are_ascii() {
        assert_eq!(&SAVE_SIGNATURE.to_le_bytes(), b"save");
        assert_eq!(&UNLOCK_KEY.to_le_bytes(), b"char");
    }

    // Expected values below are worked by hand: 1000 · τ / τ_rated, then the rounding rule.

    #[test]
    fn permille_rounds_halves_away_from_zero() {
        assert_eq!(permille_from_nm(1.0, 2.0), 500);
        assert_eq!(permille_from_nm(-3.0, 2.0), -1500);
        // 1000 · 0.5 / 200 = 2.5 → 3; −2.5 → −3; 1.5 → 2 (exact binary fractions).
        assert_eq!(permille_from_nm(0.5, 200.0), 3);
        assert_eq!(permille_from_nm(-0.5, 200.0), -3);
        assert_eq!(permille_from_nm(0.75, 500.0), 2);
        assert_eq!(permille_from_nm(-0.75, 500.0), -2);
        // 0.3 ‰ → 0, 0.7 ‰ → 1, −0.7 ‰ → −1.
        assert_eq!(permille_from_nm(0.3, 1000.0), 0);
        assert_eq!(permille_from_nm(0.7, 1000.0), 1);
        assert_eq!(permille_from_nm(-0.7, 1000.0), -1);
        assert_eq!(permille_from_nm(0.0, 5.0), 0);
    }

    #[test]
    fn permille_saturates_at_i16() {
        // 1000 · 100 / 1 = 100 000 ‰.
        assert_eq!(permille_from_nm(100.0, 1.0), i16::MAX);
        assert_eq!(permille_from_nm(-100.0, 1.0), i16::MIN);
        // 32 767.4 → 32 767; 32 767.6 saturates, not wraps.
        assert_eq!(permille_from_nm(32.7674, 1.0), 32767);
        assert_eq!(permille_from_nm(32.7676, 1.0), 32767);
        assert_eq!(permille_from_nm(f64::INFINITY, 1.0), i16::MAX);
        assert_eq!(permille_from_nm(f64::NEG_INFINITY, 1.0), i16::MIN);
    }

    #[test]
    fn permille_without_rated_torque_is_zero() {
        assert_eq!(permille_from_nm(1.0, 0.0), 0);
        assert_eq!(permille_from_nm(1.0, -2.0), 0);
        assert_eq!(permille_from_nm(1.0, f64::NAN), 0);
        assert_eq!(permille_from_nm(f64::NAN, 2.0), 0);
    }

    #[test]
    fn nm_from_permille_scales_by_rated_torque() {
        assert_eq!(nm_from_permille(500, 2.0), 1.0);
        assert_eq!(nm_from_permille(-1000, 3.0), -3.0);
        assert_eq!(nm_from_permille(0, 7.0), 0.0);
        assert_eq!(nm_from_permille(65535, 2.0), 131.07);
    }

    #[test]
    fn limit_permille_rounds_down_and_saturates() {
        assert_eq!(limit_permille(3.0, 2.0), 1500);
        // 333.3… → 333, 666.6… → 666 (down, not nearest).
        assert_eq!(limit_permille(1.0, 3.0), 333);
        assert_eq!(limit_permille(2.0, 3.0), 666);
        assert_eq!(limit_permille(100.0, 1.0), 65535);
        assert_eq!(limit_permille(-1.0, 1.0), 0);
        assert_eq!(limit_permille(1.0, 0.0), 0);
        assert_eq!(limit_permille(1.0, f64::NAN), 0);
        assert_eq!(max_command_permille(2.0, 3.0), 666);
        assert_eq!(max_command_permille(40.0, 1.0), i16::MAX);
        assert_eq!(max_command_permille(1.0, 0.0), 0);
    }

    #[test]
    fn mapping_entries_name_the_tpdo_defaults() {
        assert_eq!(MAP_POSITION, 0x6064_0020);
        assert_eq!(MAP_VELOCITY, 0x606C_0020);
    }
}
