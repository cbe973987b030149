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

//!
//! # Where what is
//! * this module: [`Module`] — construction (power-on), the poll loop, frame dispatch, the
//!   transmit queue, and acting on what a dictionary write changed ([`crate::od::Dict`]'s data,
//!   reported as a typed change);
//! * [`node`]: the CANopen node — NMT, LSS chain addressing (and its stored node-ID), heartbeat
//!   producer and the host's heartbeat as consumer;
//! * [`pdo`]: the PDO exchange — RPDO1 (torque, controlword) in, TPDO1 (position, velocity) out
//!   on SYNC, the encoder sample;
//! * [`safety`]: the safety reactions — fault, safe stop, EMCY, the power stage following the CiA
//!   402 state ([`crate::drive::Cia402`]), the torque command path.

use embedded_can::Error as _;
use heapless::Deque;
use protocol::cia402;
use protocol::cob::{self, NodeId};
use protocol::emcy::{self, Emcy};
use protocol::heartbeat::{HeartbeatConsumer, HeartbeatEvent, HeartbeatProducer};
use protocol::lss::{LssMode, LssSlave};
use protocol::nmt::{NmtSlave, NmtState};
use protocol::pdo::{PdoMapping, RpdoLatch, TpdoTrigger};
use protocol::record::{self, Identity, MAX_ENCODED_LEN, ModuleRecord};
use protocol::sdo::server::{SdoServer, ServerConfig};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::lss::LssAddress;

use crate::boot::{RecordStatus, load_record};
use crate::drive::{Cia402, Drive, DriveState};
use crate::hal::{Actuator, CanPort, Encoder, InputPin, NorFlash, OutputPin};
use crate::od::{self, Change, Dict, status};
use crate::storage::RecordStore;
use crate::update::{self, DfuWriter, Mark, UpdateLayout};

mod node;
mod pdo;
mod safety;

pub use node::write_stored_node_id;
use node::{PLACEHOLDER_NODE, load_node_id};
use pdo::round_i32;
pub use safety::{EMCY_RPDO_TIMEOUT, EMCY_STATE};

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

/// Delay between the SDO answer to a program start/reset (0x1F51) and the reset itself, so the
/// answer is on the wire first.
pub const PROGRAM_RESET_DELAY: Duration = Duration::from_millis(5);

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
        let max_torque = od::limit_permille(f64::from(torque_limit), f64::from(rated_torque));
        let dict = Dict {
            // A module without a valid record is a drive if it has drive hardware (it refuses
            // torque until a joint record is there), else generic.
            profile: match rec.map(ModuleRecord::kind) {
                None if drive.is_some() || hw_fault => od::DeviceProfile::Drive,
                kind => od::DeviceProfile::of(kind),
            },
            node: None,
            sync_cob: od::SYNC_COB_ID_VALUE,
            emcy_valid: true,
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
            rpdo_cob: od::PDO_DISABLED,
            rpdo_type: 1,
            rpdo_map: [0; 4],
            rpdo_count: 0,
            tpdo_cob: od::PDO_DISABLED,
            tpdo_type: 1,
            tpdo_map: [0; 4],
            tpdo_count: 0,
            unlocked: false,
            nmt: NmtState::Initialising,
            cia: Cia402::new(),
            torque_allowed,
            target_torque: 0,
            max_torque,
            rated_mnm: (rated_torque * 1000.0).clamp(0.0, u32::MAX as f32) as u32,
            torque_actual: 0,
            position: 0,
            velocity: 0,
            counts_per_rev,
            position_limits,
            max_velocity,
            rx_overruns: 0,
            host_lost: false,
            change: None,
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
        let e = Emcy {
            error_code,
            error_register: self.dict.error_register,
            vendor: [vendor0, 0, 0, 0, 0],
        };
        self.send_emcy(e);
    }

    /// Queue an EMCY — unless there is no node-ID yet or 0x1014 marks the EMCY not valid.
    fn send_emcy(&mut self, e: Emcy) {
        if let Some(n) = self.node
            && self.dict.emcy_valid
        {
            let f = e.to_frame(n);
            self.queue(f);
        }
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
                if let Some(change) = self.dict.change.take() {
                    self.apply(change, now);
                }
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

    /// Act on what a committed write changed ([`Change`]).
    fn apply(&mut self, change: Change, now: Instant) {
        let Some(node) = self.node else { return };
        match change {
            Change::ProducerHeartbeat => self.configure_producer(node, now),
            Change::ConsumerHeartbeat => self.configure_consumer(),
            Change::Pdo => self.rebuild_pdos(),
            Change::ProgramStopped => self.stop_drive(),
            Change::Reset => {
                if self.reset_at.is_none() {
                    self.reset_at = Some(now + PROGRAM_RESET_DELAY);
                }
            }
            Change::Controlword => self.sync_drive(now),
            Change::TargetTorque => self.command(now),
        }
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
                self.host_lost(h);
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
