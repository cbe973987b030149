//! Module records over the bus: find the modules that answer ([`scan`]), read one module's
//! record ([`read_record`]: upload 0x2000, decode, validate) and rewrite it ([`write_record`]).
//!
//! [`write_record`] drives the firmware's characterization path (`protocol::profile`, the
//! firmware's `app` module docs), each step a bounded SDO transfer of `commission::sdo` (the
//! sans-IO `protocol::sdo::client` with timeouts and retries):
//!
//! 1. the record is validated and encoded on the host — an invalid one is refused before a frame
//!    is sent;
//! 2. 0x1018:1..4 (identity) is read and compared with the record's identity; a record for
//!    another module (vendor, product, revision or serial) is refused unless
//!    [`RecordOptions::force_identity`];
//! 3. NMT *enter pre-operational* to the node (0x2000 is writable only there; a drive enabled in
//!    operational stops with its brake closed when its node leaves operational);
//! 4. 0x2003 ← [`UNLOCK_KEY`] (the characterization state);
//! 5. SDO block download (CRC on) to 0x2000: the module stages the bytes in RAM and decodes and
//!    validates them as a whole (an invalid record is aborted, nothing staged);
//! 6. 0x2004 must show [`status::STAGED`];
//! 7. 0x1010:1 ← "save": the module commits the staged record through its double-buffered
//!    record store (the inactive slot is erased, programmed, read back and CRC-checked, and only
//!    then marked committed: a power cut at any point leaves the complete old record loadable);
//! 8. 0x2000 is read back and compared byte for byte with what was sent, and 0x2001 with its
//!    CRC-32;
//! 9. 0x2003 ← 0: locked again.
//!
//! The module serves only its *committed* record at 0x2000 (a staged one cannot be read), so the
//! byte-for-byte comparison comes after the save; before it the module itself checked the staged
//! bytes (block CRC, decode, validation) and its store checks the flash CRC before the commit.
//! A failure at any step is a [`RecordBusError`] naming the node, the module's serial, the step
//! (object) and [`After`]: what the module serves now. A failure before the save re-locks the
//! module (discarding the staged bytes) and leaves the old record active.

use std::fmt;

use protocol::cob::NodeId;
use protocol::profile::{
    IDENTITY, RECORD, RECORD_CRC, SAVE_SIGNATURE, STATUS, STORE, UNLOCK, UNLOCK_KEY, status,
};
use protocol::record::{self, DecodeError, Identity, MAX_ENCODED_LEN, ModuleRecord, printable};
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, Mode};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::bus::{BusError, CanBus};
use crate::commission::blocking::BlockingBus;
use crate::commission::sdo::{self, SdoFailure};

/// Settings of [`scan`], [`read_record`] and [`write_record`].
#[derive(Clone, Copy, Debug)]
pub struct RecordOptions {
    /// SDO client settings (timeout per frame, retries).
    pub sdo: ClientConfig,
    /// Write a record whose identity differs from the module's 0x1018.
    pub force_identity: bool,
    /// How long [`scan`] listens for answers after its last request.
    pub scan_window: Duration,
}

impl RecordOptions {
    /// For a real bus or socketcand: 300 ms per SDO frame, 3 tries; scan answers within 200 ms.
    pub fn real_bus() -> Self {
        RecordOptions {
            sdo: ClientConfig::default(),
            force_identity: false,
            scan_window: Duration::from_millis(200),
        }
    }

    /// For the simulated bus in virtual time: 20 ms per SDO frame; scan answers within 20 ms.
    pub fn virtual_time() -> Self {
        RecordOptions {
            sdo: ClientConfig {
                timeout: Duration::from_millis(20),
                ..ClientConfig::default()
            },
            force_identity: false,
            scan_window: Duration::from_millis(20),
        }
    }
}

/// The step of a record transfer, named by the object it touches.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Step {
    /// Reading 0x1018:1..4.
    Identity,
    /// Reading 0x2001 before the write.
    OldCrc,
    /// Uploading 0x2000.
    Upload,
    /// NMT enter pre-operational.
    PreOperational,
    /// Writing the unlock key to 0x2003.
    Unlock,
    /// Downloading 0x2000.
    Download,
    /// Reading 0x2004 after the download.
    Staged,
    /// Writing "save" to 0x1010:1.
    Save,
    /// Reading 0x2000 and 0x2001 back after the save.
    ReadBack,
    /// Writing 0 to 0x2003.
    Lock,
}

impl fmt::Display for Step {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            Step::Identity => "reading the identity 0x1018",
            Step::OldCrc => "reading the record CRC 0x2001",
            Step::Upload => "uploading the record 0x2000",
            Step::PreOperational => "NMT enter pre-operational",
            Step::Unlock => "unlocking the characterization state (0x2003)",
            Step::Download => "downloading the record to 0x2000",
            Step::Staged => "checking the staged record (0x2004)",
            Step::Save => "saving the record (0x1010:1 = \"save\")",
            Step::ReadBack => "reading the record back (0x2000, 0x2001)",
            Step::Lock => "locking the characterization state (0x2003 = 0)",
        })
    }
}

/// What the module serves after a failed write.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum After {
    /// A read: the module is unchanged.
    Read,
    /// Nothing was written: the old record is active.
    Unchanged,
    /// The old record is active (the write failed before the save, or the save failed in flash).
    OldActive,
    /// The save was interrupted: the module serves either the complete old or the complete new
    /// record (never a mix) — read it back to know which.
    OldOrNew,
    /// The new record is committed; what failed came after.
    NewActive,
}

impl fmt::Display for After {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(match self {
            After::Read => "the module is unchanged",
            After::Unchanged => "nothing was written, the old record is active",
            After::OldActive => "the old record is active",
            After::OldOrNew => {
                "the save may or may not have completed: the module serves either the complete old or the complete new record (read it back: modrob record read)"
            }
            After::NewActive => "the new record is committed",
        })
    }
}

/// Why [`write_record`] refused a record before sending anything.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RefusedCause {
    /// The record fails validation (the error names the field).
    #[error("{0}")]
    Invalid(record::ValidationError),
    /// The record does not encode.
    #[error("encoding: {0}")]
    Encode(record::EncodeError),
}

/// Why reading or writing a record failed.
#[derive(Debug, thiserror::Error)]
pub enum RecordBusError {
    /// The record to write is not valid or does not encode: nothing was sent.
    #[error("module {name} (serial {serial}): {cause}; nothing was sent")]
    Refused {
        /// The record's name.
        name: String,
        /// The record's serial.
        serial: u32,
        /// The validation or encoding error (names the field).
        cause: RefusedCause,
    },
    /// The record is for another module.
    #[error(
        "node {node} (serial {serial}): the record is for {record} but the module's 0x1018 says {module} ({fields} differ{s}); refused, nothing was written (`modrob record write --force-identity` writes it anyway)",
        s = if differing(record, module).len() == 1 { "s" } else { "" },
        serial = module.serial,
        record = ident(record),
        module = ident(module),
        fields = differing(record, module).join(", ")
    )]
    Identity {
        /// The node.
        node: u8,
        /// The module's 0x1018.
        module: Identity,
        /// The record's identity.
        record: Identity,
    },
    /// An SDO transfer failed.
    #[error("node {node} (serial {}): {step}: {cause}{}; {after}", serial_text(*serial), hint(cause))]
    Sdo {
        /// The node.
        node: u8,
        /// The module's serial (0x1018:4), if it was read.
        serial: Option<u32>,
        /// What failed.
        step: Step,
        /// How.
        cause: SdoFailure,
        /// What the module serves now.
        after: After,
    },
    /// The module's 0x2000 does not decode (the error gives the byte offset).
    #[error("node {node} (serial {}): record 0x2000 ({len} bytes): {error}", serial_text(*serial))]
    Decode {
        /// The node.
        node: u8,
        /// The module's serial (0x1018:4), if it was read.
        serial: Option<u32>,
        /// Bytes uploaded.
        len: usize,
        /// The decoder's error (with the byte offset).
        error: DecodeError,
    },
    /// The module's record decodes but is not valid.
    #[error("node {node} (serial {}): record 0x2000 of module {name}: {error}", serial_text(*serial))]
    Invalid {
        /// The node.
        node: u8,
        /// The module's serial (0x1018:4), if it was read.
        serial: Option<u32>,
        /// The record's name.
        name: String,
        /// The validation error (names the field).
        error: record::ValidationError,
    },
    /// The module did not stage the downloaded record.
    #[error(
        "node {node} (serial {serial}): {}: 0x2004 = {status:#010x}, the record is not staged; {}",
        Step::Staged,
        After::OldActive
    )]
    NotStaged {
        /// The node.
        node: u8,
        /// The module's serial.
        serial: u32,
        /// 0x2004.
        status: u32,
    },
    /// What the module serves after the save differs from what was sent.
    #[error(
        "node {node} (serial {serial}): {}: the module serves {served_len} bytes (CRC 0x2001 = {served_crc:#010x}), {sent_len} were sent (CRC {sent_crc:#010x}); {}; {after}",
        Step::ReadBack,
        first_difference(*offset, *after)
    )]
    Mismatch {
        /// The node.
        node: u8,
        /// The module's serial.
        serial: u32,
        /// First differing byte offset, `None` if only the CRC object differs.
        offset: Option<usize>,
        /// Bytes served.
        served_len: usize,
        /// Bytes sent.
        sent_len: usize,
        /// 0x2001 served.
        served_crc: u32,
        /// CRC-32 trailer of the bytes sent.
        sent_crc: u32,
        /// [`After::OldActive`] when the module still serves its old record (it lost the staged
        /// one before the save: a reset or power cut), else [`After::NewActive`].
        after: After,
    },
    /// The bus failed.
    #[error("node {node}: {step}: {cause}; {after}")]
    Bus {
        /// The node.
        node: u8,
        /// What was going on.
        step: Step,
        /// The bus error.
        cause: BusError,
        /// What the module serves now.
        after: After,
    },
}

fn first_difference(offset: Option<usize>, after: After) -> String {
    let what = match after {
        After::OldActive => {
            "the save was acknowledged but the module still serves its old record: it lost the staged record before the save (a reset or power cut)"
        }
        _ => "the save was acknowledged",
    };
    match offset {
        Some(o) => format!("first difference at byte offset {o}; {what}"),
        None => format!("the bytes agree but the CRC object does not; {what}"),
    }
}

fn serial_text(s: Option<u32>) -> String {
    s.map_or_else(|| "unknown".into(), |s| s.to_string())
}

fn ident(i: &Identity) -> String {
    format!(
        "vendor {:#x}, product {}, revision {}, serial {}",
        i.vendor_id, i.product_code, i.revision, i.serial
    )
}

fn differing(a: &Identity, b: &Identity) -> Vec<&'static str> {
    let mut v = Vec::new();
    if a.vendor_id != b.vendor_id {
        v.push("vendor");
    }
    if a.product_code != b.product_code {
        v.push("product");
    }
    if a.revision != b.revision {
        v.push("revision");
    }
    if a.serial != b.serial {
        v.push("serial");
    }
    v
}

fn hint(e: &SdoFailure) -> &'static str {
    match e {
        SdoFailure::Server {
            code: AbortCode::CannotStoreDeviceState,
        } => " (the module is locked or not pre-operational)",
        SdoFailure::Server {
            code: AbortCode::InvalidValue,
        } => " (the module refused the record as a whole: it does not decode or validate)",
        SdoFailure::Server {
            code: AbortCode::HardwareError,
        } => " (flash error in the module)",
        SdoFailure::Local { .. } => " (no answer: is the module powered and at this node-ID?)",
        _ => "",
    }
}

impl RecordBusError {
    /// The step that failed, if the error came from one.
    pub fn step(&self) -> Option<Step> {
        match self {
            RecordBusError::Sdo { step, .. } | RecordBusError::Bus { step, .. } => Some(*step),
            RecordBusError::NotStaged { .. } => Some(Step::Staged),
            RecordBusError::Mismatch { .. } => Some(Step::ReadBack),
            RecordBusError::Decode { .. } | RecordBusError::Invalid { .. } => Some(Step::Upload),
            RecordBusError::Identity { .. } => Some(Step::Identity),
            RecordBusError::Refused { .. } => None,
        }
    }

    /// What the module serves after this error.
    pub fn after(&self) -> After {
        match self {
            RecordBusError::Sdo { after, .. } | RecordBusError::Bus { after, .. } => *after,
            RecordBusError::NotStaged { .. } => After::OldActive,
            RecordBusError::Mismatch { after, .. } => *after,
            RecordBusError::Refused { .. }
            | RecordBusError::Identity { .. }
            | RecordBusError::Decode { .. }
            | RecordBusError::Invalid { .. } => After::Unchanged,
        }
    }
}

/// A record as read from a module.
#[derive(Clone, Debug, PartialEq)]
pub struct ReadRecord {
    /// The node.
    pub node: u8,
    /// The module's 0x1018.
    pub identity: Identity,
    /// The bytes of 0x2000 (`protocol::record::encode` format).
    pub bytes: Vec<u8>,
    /// The decoded, validated record.
    pub record: ModuleRecord,
}

/// What a successful [`write_record`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct WriteReport {
    /// The node.
    pub node: u8,
    /// The module's serial (0x1018:4) before the write.
    pub serial: u32,
    /// 0x2001 before (0: the module had no record).
    pub old_crc: u32,
    /// 0x2001 after (the new record's CRC-32 trailer).
    pub new_crc: u32,
    /// Bytes written.
    pub bytes: usize,
    /// The record's identity differed from 0x1018 and was written anyway.
    pub identity_forced: bool,
    /// Bus time of the whole write.
    pub bus_time: Duration,
    /// Frames sent / received.
    pub frames: (u64, u64),
}

/// A module that answered [`scan`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Answer {
    /// Its node-ID.
    pub node: u8,
    /// Its 0x1018:4.
    pub serial: u32,
}

/// Frames from earlier exchanges (late answers, boot-ups) must not be taken for answers.
fn settle<B: CanBus + ?Sized>(link: &mut BlockingBus<'_, B>) -> Result<(), BusError> {
    let t = link.now() + Duration::from_millis(2);
    link.drain_until(t)?;
    link.take_unsolicited();
    Ok(())
}

/// The modules that answer an SDO upload of 0x1018:4 at node-IDs 1..=127, in node order: one
/// expedited request to each node (in bursts of 16 so that no queue on the way overflows),
/// then [`RecordOptions::scan_window`] of listening. Only modules with a node-ID answer
/// (after `modrob commission`, or a simulator started with `--node-ids stored`).
pub fn scan<B: CanBus + ?Sized>(
    bus: &mut B,
    opts: &RecordOptions,
) -> Result<Vec<Answer>, BusError> {
    let mut link = BlockingBus::new(bus);
    settle(&mut link)?;
    let mut found: Vec<Answer> = Vec::new();
    let [ilo, ihi] = IDENTITY.to_le_bytes();
    let req = [
        0x40,
        ilo,
        ihi,
        protocol::profile::IDENTITY_SERIAL,
        0,
        0,
        0,
        0,
    ];
    let note = |f: &CanFrame, found: &mut Vec<Answer>| {
        let Some(id) = f.cob_id() else { return };
        if !(0x581..=0x5FF).contains(&id) {
            return;
        }
        let p = f.payload();
        // Expedited upload response with 4 bytes (0x43) or size unspecified (0x42).
        if p.len() == 8
            && (p[0] == 0x43 || p[0] == 0x42)
            && p[1..4] == [ilo, ihi, protocol::profile::IDENTITY_SERIAL]
        {
            let node = (id - 0x580) as u8;
            if !found.iter().any(|a| a.node == node) {
                found.push(Answer {
                    node,
                    serial: u32::from_le_bytes([p[4], p[5], p[6], p[7]]),
                });
            }
        }
    };
    for first in (1u16..=127).step_by(16) {
        for n in first..(first + 16).min(128) {
            if let Some(f) = CanFrame::new_standard(0x600 + n, &req) {
                link.send(&f)?;
            }
        }
        // Let the burst go out (and its answers come back) before the next one.
        let until = link.tx_done() + Duration::from_millis(2);
        while let Some(f) = link.recv(until)? {
            note(&f, &mut found);
        }
    }
    let until: Instant = link.tx_done() + opts.scan_window;
    while let Some(f) = link.recv(until)? {
        note(&f, &mut found);
    }
    found.sort_by_key(|a| a.node);
    Ok(found)
}

fn read_u32<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
    index: u16,
    sub: u8,
) -> Result<u32, SdoFailure> {
    let mut b = [0u8; 4];
    let (n, _) = sdo::upload(link, node, cfg, index, sub, Mode::Segmented, &mut b)?;
    let mask = if n >= 4 {
        u32::MAX
    } else {
        (1u32 << (8 * n)) - 1
    };
    Ok(u32::from_le_bytes(b) & mask)
}

fn read_identity<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
) -> Result<Identity, SdoFailure> {
    Ok(Identity {
        vendor_id: read_u32(link, node, cfg, IDENTITY, 1)?,
        product_code: read_u32(link, node, cfg, IDENTITY, 2)?,
        revision: read_u32(link, node, cfg, IDENTITY, 3)?,
        serial: read_u32(link, node, cfg, IDENTITY, 4)?,
    })
}

fn upload_record<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
) -> Result<Vec<u8>, SdoFailure> {
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let (n, _) = sdo::upload(link, node, cfg, RECORD, 0, Mode::Block, &mut buf)?;
    Ok(buf[..n.min(MAX_ENCODED_LEN)].to_vec())
}

/// Reads `node`'s identity 0x1018:1..4.
pub fn identity<B: CanBus + ?Sized>(
    bus: &mut B,
    node: NodeId,
    opts: &RecordOptions,
) -> Result<Identity, RecordBusError> {
    let n = node.get();
    let mut link = BlockingBus::new(bus);
    settle(&mut link).map_err(|cause| RecordBusError::Bus {
        node: n,
        step: Step::Identity,
        cause,
        after: After::Read,
    })?;
    read_identity(&mut link, node, opts.sdo).map_err(|cause| RecordBusError::Sdo {
        node: n,
        serial: None,
        step: Step::Identity,
        cause,
        after: After::Read,
    })
}

/// Reads `node`'s identity (0x1018) and record (0x2000, block upload), decodes and validates it.
pub fn read_record<B: CanBus + ?Sized>(
    bus: &mut B,
    node: NodeId,
    opts: &RecordOptions,
) -> Result<ReadRecord, RecordBusError> {
    let n = node.get();
    let mut link = BlockingBus::new(bus);
    let bus_err = |step| {
        move |cause| RecordBusError::Bus {
            node: n,
            step,
            cause,
            after: After::Read,
        }
    };
    settle(&mut link).map_err(bus_err(Step::Identity))?;
    let sdo_err = |step, serial| {
        move |cause| RecordBusError::Sdo {
            node: n,
            serial,
            step,
            cause,
            after: After::Read,
        }
    };
    let identity =
        read_identity(&mut link, node, opts.sdo).map_err(sdo_err(Step::Identity, None))?;
    let serial = Some(identity.serial);
    let bytes = upload_record(&mut link, node, opts.sdo).map_err(sdo_err(Step::Upload, serial))?;
    let record = record::decode(&bytes).map_err(|error| RecordBusError::Decode {
        node: n,
        serial,
        len: bytes.len(),
        error,
    })?;
    record::validate(&record).map_err(|error| RecordBusError::Invalid {
        node: n,
        serial,
        name: printable(&record.name).to_string(),
        error,
    })?;
    Ok(ReadRecord {
        node: n,
        identity,
        bytes,
        record,
    })
}

/// Writes `rec` to `node` (module docs: validate, identity, pre-operational, unlock, download,
/// staged, save, read back, lock). On error the module is re-locked where that is still possible
/// and the error says what it serves now ([`RecordBusError::after`]).
pub fn write_record<B: CanBus + ?Sized>(
    bus: &mut B,
    node: NodeId,
    rec: &ModuleRecord,
    opts: &RecordOptions,
) -> Result<WriteReport, RecordBusError> {
    let name = printable(&rec.name).to_string();
    let refused = |cause: RefusedCause| RecordBusError::Refused {
        name: name.clone(),
        serial: rec.identity.serial,
        cause,
    };
    record::validate(rec).map_err(|e| refused(RefusedCause::Invalid(e)))?;
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let len = record::encode(rec, &mut buf).map_err(|e| refused(RefusedCause::Encode(e)))?;
    let bytes = &buf[..len];
    let sent_crc = crc_trailer(bytes);

    let n = node.get();
    let cfg = opts.sdo;
    let mut link = BlockingBus::new(bus);
    let t0 = link.now();
    let bus_err = |step, after| {
        move |cause| RecordBusError::Bus {
            node: n,
            step,
            cause,
            after,
        }
    };
    settle(&mut link).map_err(bus_err(Step::Identity, After::Unchanged))?;
    let module = read_identity(&mut link, node, cfg).map_err(|cause| RecordBusError::Sdo {
        node: n,
        serial: None,
        step: Step::Identity,
        cause,
        after: After::Unchanged,
    })?;
    let serial = module.serial;
    let identity_forced = module != rec.identity;
    if identity_forced && !opts.force_identity {
        return Err(RecordBusError::Identity {
            node: n,
            module,
            record: rec.identity,
        });
    }
    let sdo_err = |step, after| {
        move |cause| RecordBusError::Sdo {
            node: n,
            serial: Some(serial),
            step,
            cause,
            after,
        }
    };
    let old_crc = read_u32(&mut link, node, cfg, RECORD_CRC, 0)
        .map_err(sdo_err(Step::OldCrc, After::Unchanged))?;

    // Steps 3..6: a failure re-locks the module, which discards anything staged.
    let staged = (|| -> Result<(), RecordBusError> {
        link.nmt(0x80, Some(node))
            .map_err(bus_err(Step::PreOperational, After::OldActive))?;
        settle(&mut link).map_err(bus_err(Step::PreOperational, After::OldActive))?;
        sdo::download(&mut link, node, cfg, UNLOCK, 0, &UNLOCK_KEY.to_le_bytes())
            .map_err(sdo_err(Step::Unlock, After::OldActive))?;
        sdo::download_with(
            &mut link,
            node,
            cfg,
            RECORD,
            0,
            bytes,
            Mode::Block,
            &mut |_| {},
        )
        .map_err(sdo_err(Step::Download, After::OldActive))?;
        let st = read_u32(&mut link, node, cfg, STATUS, 0)
            .map_err(sdo_err(Step::Staged, After::OldActive))?;
        if st & status::STAGED == 0 {
            return Err(RecordBusError::NotStaged {
                node: n,
                serial,
                status: st,
            });
        }
        Ok(())
    })();
    if let Err(e) = staged {
        let _ = lock(&mut link, node, cfg);
        return Err(e);
    }

    // Step 7: the save. A server abort means the store failed and the old record stays; no
    // answer means the module may have lost power during the commit: old or new, never a mix.
    if let Err(cause) = sdo::download(
        &mut link,
        node,
        cfg,
        STORE,
        1,
        &SAVE_SIGNATURE.to_le_bytes(),
    ) {
        let after = match cause {
            SdoFailure::Server { .. } => After::OldActive,
            _ => After::OldOrNew,
        };
        let _ = lock(&mut link, node, cfg);
        return Err(sdo_err(Step::Save, after)(cause));
    }

    // Step 8: read back and compare.
    let served =
        upload_record(&mut link, node, cfg).map_err(sdo_err(Step::ReadBack, After::NewActive))?;
    let served_crc = read_u32(&mut link, node, cfg, RECORD_CRC, 0)
        .map_err(sdo_err(Step::ReadBack, After::NewActive))?;
    if served != bytes || served_crc != sent_crc {
        let offset = served
            .iter()
            .zip(bytes)
            .position(|(a, b)| a != b)
            .or_else(|| (served.len() != bytes.len()).then(|| served.len().min(bytes.len())));
        let _ = lock(&mut link, node, cfg);
        return Err(RecordBusError::Mismatch {
            node: n,
            serial,
            offset,
            served_len: served.len(),
            sent_len: bytes.len(),
            served_crc,
            sent_crc,
            after: if served_crc == old_crc && old_crc != sent_crc {
                After::OldActive
            } else {
                After::NewActive
            },
        });
    }

    // Step 9.
    lock(&mut link, node, cfg).map_err(sdo_err(Step::Lock, After::NewActive))?;
    Ok(WriteReport {
        node: n,
        serial,
        old_crc,
        new_crc: served_crc,
        bytes: len,
        identity_forced,
        bus_time: link.now() - t0,
        frames: (link.sent, link.received),
    })
}

fn lock<B: CanBus + ?Sized>(
    link: &mut BlockingBus<'_, B>,
    node: NodeId,
    cfg: ClientConfig,
) -> Result<(), SdoFailure> {
    sdo::download(link, node, cfg, UNLOCK, 0, &0u32.to_le_bytes()).map(|_| ())
}

/// The CRC-32 trailer of an encoded record (its last four bytes, little endian; what 0x2001
/// serves).
pub fn crc_trailer(bytes: &[u8]) -> u32 {
    match bytes.len().checked_sub(record::CRC_LEN) {
        Some(k) if bytes.len() >= 4 => {
            u32::from_le_bytes([bytes[k], bytes[k + 1], bytes[k + 2], bytes[k + 3]])
        }
        _ => 0,
    }
}
