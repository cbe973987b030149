//! One simulated module: the unchanged [`firmware::app::Module`] on a [`SimCanPort`], a
//! [`SimFlash`], the sim GPIO chain lines and — for joint modules — the [`crate::hw`] actuator and
//! encoder, as a [`Device`] of the [`crate::world::World`].
//!
//! Every peripheral is held through a shared handle ([`SharedFlash`], [`SharedPin`], the `Rc`
//! inside `SimCanPort`/`SimActuator`/`SimEncoder`), so the device can *power-cycle* the firmware:
//! power off drops the `Module` (chain output undriven → low, power stage off, brake engaged — a
//! fail-safe brake — and the node unplugged from the bus); power on builds a fresh `Module` from
//! the same flash, exactly as a real module reboots. Control and inspection go through a
//! [`ModuleHandle`] (`Rc`, single-threaded) kept by the assembly.

use std::cell::{Cell, RefCell};
use std::convert::Infallible;
use std::rc::Rc;

use embedded_hal::digital::{ErrorType as PinErrorType, InputPin, OutputPin};
use embedded_storage::nor_flash::{ErrorType, NorFlash, ReadNorFlash};
use firmware::app::{Module, ModuleConfig, NoJoint};
use firmware::update::BootOutcome;
use protocol::cia402::DriveState;
use protocol::cob::NodeId;
use protocol::nmt::NmtState;
use protocol::time::{Duration, Instant};

use crate::flash::{SimFlash, SimFlashError};
use crate::gpio::{ChainInput, ChainOutput};
use crate::hw::{JointCell, JointIo, SimActuator, SimEncoder};
use crate::port::SimCanPort;
use crate::world::{Device, DeviceCtx};

/// The flash type of a simulated module: STM32G4 geometry (8-byte words, 2 KiB sectors).
pub type ModuleFlash = SimFlash<8, 2048>;

/// A [`SimFlash`] shared between the firmware (which owns a `NorFlash`) and the simulation (which
/// keeps it across power cycles and injects faults).
#[derive(Clone, Debug)]
pub struct SharedFlash(pub Rc<RefCell<ModuleFlash>>);

impl SharedFlash {
    /// Wraps `flash`.
    pub fn new(flash: ModuleFlash) -> Self {
        SharedFlash(Rc::new(RefCell::new(flash)))
    }
}

impl ErrorType for SharedFlash {
    type Error = SimFlashError;
}

impl ReadNorFlash for SharedFlash {
    const READ_SIZE: usize = <ModuleFlash as ReadNorFlash>::READ_SIZE;
    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), SimFlashError> {
        self.0.borrow_mut().read(offset, bytes)
    }
    fn capacity(&self) -> usize {
        self.0.borrow().capacity()
    }
}

impl NorFlash for SharedFlash {
    const WRITE_SIZE: usize = <ModuleFlash as NorFlash>::WRITE_SIZE;
    const ERASE_SIZE: usize = <ModuleFlash as NorFlash>::ERASE_SIZE;
    fn erase(&mut self, from: u32, to: u32) -> Result<(), SimFlashError> {
        self.0.borrow_mut().erase(from, to)
    }
    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), SimFlashError> {
        self.0.borrow_mut().write(offset, bytes)
    }
}

/// A chain pin shared between firmware instances across power cycles.
#[derive(Debug)]
pub struct SharedPin<P>(pub Rc<RefCell<P>>);

impl<P> Clone for SharedPin<P> {
    fn clone(&self) -> Self {
        SharedPin(self.0.clone())
    }
}

impl<P> PinErrorType for SharedPin<P> {
    type Error = Infallible;
}

impl InputPin for SharedPin<ChainInput> {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        self.0.borrow_mut().is_high()
    }
    fn is_low(&mut self) -> Result<bool, Infallible> {
        self.0.borrow_mut().is_low()
    }
}

impl OutputPin for SharedPin<ChainOutput> {
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.0.borrow_mut().set_low()
    }
    fn set_high(&mut self) -> Result<(), Infallible> {
        self.0.borrow_mut().set_high()
    }
}

/// Firmware of a joint module in the simulation.
pub type JointFirmware = Module<
    SimCanPort,
    SharedPin<ChainInput>,
    SharedPin<ChainOutput>,
    SharedFlash,
    SimActuator,
    SimEncoder,
>;
/// Firmware of a link module in the simulation.
pub type LinkFirmware = Module<
    SimCanPort,
    SharedPin<ChainInput>,
    SharedPin<ChainOutput>,
    SharedFlash,
    NoJoint,
    NoJoint,
>;

enum Firmware {
    Joint(Box<JointFirmware>),
    Link(Box<LinkFirmware>),
}

/// What the simulation can see of a running module (updated after every poll).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ModuleSnapshot {
    /// Powered and running.
    pub powered: bool,
    /// Times the firmware was started (1 after the first boot).
    pub boots: u32,
    /// Active node-ID.
    pub node_id: Option<u8>,
    /// NMT state.
    pub nmt: NmtState,
    /// Status bits (object 0x2004).
    pub status: u32,
    /// Error register (0x1001).
    pub error_register: u8,
    /// RX FIFO overruns seen by the firmware (0x2005).
    pub rx_overruns: u32,
    /// CiA 402 state.
    pub drive: DriveState,
    /// Software identification (0x1F56) of the image the boot decision started (0: none).
    pub software_id: u32,
    /// What the last boot decision did (`None` before the first boot or without update slots).
    pub boot: Option<BootOutcome>,
    /// Powered, but the boot decision found no valid image: nothing runs (never seen in a
    /// correct update; tests check it).
    pub no_image: bool,
    /// Times the boot decision ran into a flash error (power cut during the install).
    pub boot_errors: u32,
    /// Warm resets by a program start/reset (0x1F51).
    pub warm_resets: u32,
    /// Boots of an image that crashed before confirming ([`ModuleHandle::crash_on_boot`]).
    pub crashed_boots: u32,
}

impl Default for ModuleSnapshot {
    fn default() -> Self {
        ModuleSnapshot {
            powered: false,
            boots: 0,
            node_id: None,
            nmt: NmtState::Initialising,
            status: 0,
            error_register: 0,
            rx_overruns: 0,
            drive: DriveState::NotReadyToSwitchOn,
            software_id: 0,
            boot: None,
            no_image: false,
            boot_errors: 0,
            warm_resets: 0,
            crashed_boots: 0,
        }
    }
}

/// How long an image that crashes at boot runs before the watchdog resets the module.
pub const CRASH_WATCHDOG: Duration = Duration::from_millis(50);

/// Control and inspection of one simulated module, shared with its [`SimModule`] device.
#[derive(Debug)]
pub struct ModuleHandle {
    /// The module's flash (inspect it, corrupt it, arm a power cut with `cut_power_after`).
    pub flash: SharedFlash,
    /// The joint signals (joint modules).
    pub joint: Option<JointCell>,
    /// The bus port (its node, link state, statistics).
    pub port: SimCanPort,
    power: Cell<bool>,
    stall_until: Cell<Option<Instant>>,
    snapshot: Cell<ModuleSnapshot>,
    crash_ids: RefCell<Vec<u32>>,
}

impl ModuleHandle {
    /// Switches the supply on or off; takes effect at the module's next poll (wake it).
    pub fn set_power(&self, on: bool) {
        self.power.set(on);
    }

    /// Supply requested on.
    pub fn power(&self) -> bool {
        self.power.get()
    }

    /// Stalls the firmware's main loop until `until` (e.g. a blocking flash erase): the module
    /// is not polled, its RX FIFO fills and may overrun. Takes effect at its next poll.
    pub fn stall_until(&self, until: Instant) {
        self.stall_until.set(Some(until));
    }

    /// State after the module's last poll.
    pub fn snapshot(&self) -> ModuleSnapshot {
        self.snapshot.get()
    }

    /// Fault injection: an image with software identification `software_id` crashes at boot,
    /// before it confirms itself — the module resets after [`CRASH_WATCHDOG`] (the simulator runs
    /// the same firmware code whatever image bytes are booted; this models a bad image).
    pub fn crash_on_boot(&self, software_id: u32) {
        self.crash_ids.borrow_mut().push(software_id);
    }
}

/// A simulated module as a world device.
pub struct SimModule {
    handle: Rc<ModuleHandle>,
    chain_in: SharedPin<ChainInput>,
    chain_out: SharedPin<ChainOutput>,
    joint: Option<(SimActuator, SimEncoder)>,
    cfg: ModuleConfig,
    fw: Option<Firmware>,
    boots: u32,
    /// The module is up but runs no firmware (no image, crashed image, boot error).
    halted: bool,
    /// A crashed image's watchdog reset is due then.
    watchdog: Option<Instant>,
    info: ModuleSnapshot,
}

impl SimModule {
    /// A module over these peripherals (powered on at its first poll if the handle says so).
    /// `joint`: actuator and encoder for a joint module, `None` for a link module.
    pub fn new(
        port: SimCanPort,
        chain_in: ChainInput,
        chain_out: ChainOutput,
        flash: SharedFlash,
        joint: Option<(SimActuator, SimEncoder, JointCell)>,
        cfg: ModuleConfig,
    ) -> (SimModule, Rc<ModuleHandle>) {
        let handle = Rc::new(ModuleHandle {
            flash,
            joint: joint.as_ref().map(|(_, _, c)| c.clone()),
            port,
            power: Cell::new(true),
            stall_until: Cell::new(None),
            snapshot: Cell::new(ModuleSnapshot::default()),
            crash_ids: RefCell::new(Vec::new()),
        });
        let m = SimModule {
            handle: handle.clone(),
            chain_in: SharedPin(Rc::new(RefCell::new(chain_in))),
            chain_out: SharedPin(Rc::new(RefCell::new(chain_out))),
            joint: joint.map(|(a, e, _)| (a, e)),
            cfg,
            fw: None,
            boots: 0,
            halted: false,
            watchdog: None,
            info: ModuleSnapshot::default(),
        };
        (m, handle)
    }

    fn boot(&mut self, now: Instant, resume: Option<NodeId>) {
        let h = &self.handle;
        // Controller reset: nothing queued survives, stale RX frames are dropped.
        h.port.abort_pending();
        h.port.bus().borrow_mut().set_connected(h.port.node(), true);
        let mut p = h.port.clone();
        for _ in 0..4096 {
            match embedded_can::nb::Can::receive(&mut p) {
                Err(nb::Error::WouldBlock) => break,
                Ok(_) | Err(nb::Error::Other(_)) => {}
            }
        }
        h.flash.0.borrow_mut().power_on();
        self.boots += 1;
        self.halted = false;
        self.watchdog = None;
        let mut cfg = self.cfg;
        cfg.resume_node_id = resume;
        // The bootloader: the same boot decision as on the board (firmware::update::boot).
        if let Some(l) = cfg.layout.update {
            let r = firmware::update::boot(&mut *h.flash.0.borrow_mut(), &l);
            match r {
                Ok(Some(b)) => {
                    self.info.software_id = b.image.software_id;
                    self.info.boot = Some(b.outcome);
                    self.info.no_image = false;
                    if h.crash_ids.borrow().contains(&b.image.software_id) {
                        log::warn!(
                            "image {:#x} crashes at boot (injected)",
                            b.image.software_id
                        );
                        self.info.crashed_boots += 1;
                        self.halted = true;
                        self.watchdog = Some(now + CRASH_WATCHDOG);
                        return;
                    }
                }
                Ok(None) => {
                    self.info.software_id = 0;
                    self.info.no_image = true;
                    self.halted = true;
                    return;
                }
                Err(e) => {
                    // A flash failure (e.g. the supply failing mid-install): the MCU stops; the
                    // next power-on runs the boot decision again.
                    log::warn!("boot decision failed: {e}");
                    self.info.boot_errors += 1;
                    self.halted = true;
                    return;
                }
            }
        }
        let fw = match &self.joint {
            Some((a, e)) => Firmware::Joint(Box::new(Module::new(
                h.port.clone(),
                self.chain_in.clone(),
                self.chain_out.clone(),
                h.flash.clone(),
                Some((a.clone(), e.clone())),
                cfg,
                now,
            ))),
            None => Firmware::Link(Box::new(Module::new(
                h.port.clone(),
                self.chain_in.clone(),
                self.chain_out.clone(),
                h.flash.clone(),
                None,
                cfg,
                now,
            ))),
        };
        self.fw = Some(fw);
    }

    fn power_off(&mut self) {
        self.fw = None;
        self.halted = false;
        self.watchdog = None;
        let h = &self.handle;
        h.port.abort_pending();
        h.port
            .bus()
            .borrow_mut()
            .set_connected(h.port.node(), false);
        let _ = self.chain_out.set_low();
        if let Some(c) = &h.joint {
            // No supply: no current; the holding brake is fail-safe (engages without power).
            let v = c.get();
            c.set(JointIo {
                current: 0.0,
                enabled: false,
                brake: true,
                ..v
            });
        }
    }
}

impl Device for SimModule {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        if let Some(t) = self.handle.stall_until.get() {
            if now < t {
                return Some(t);
            }
            self.handle.stall_until.set(None);
        }
        let on = self.handle.power.get();
        let up = self.fw.is_some() || self.halted;
        match (on, up) {
            (true, false) => self.boot(now, None),
            (false, true) => self.power_off(),
            _ => {}
        }
        if let Some(t) = self.watchdog
            && now >= t
        {
            // The crashed image's watchdog: a reset without retained state.
            self.power_off();
            self.boot(now, None);
        }
        let (mut next, snap, reset) = match &mut self.fw {
            None => (
                self.watchdog,
                ModuleSnapshot {
                    powered: on && self.halted,
                    boots: self.boots,
                    ..self.info_snapshot()
                },
                None,
            ),
            Some(Firmware::Joint(m)) => {
                let next = m.poll(now);
                let reset = m.reset_requested().then(|| m.node_id());
                (next, snapshot(m, self.boots), reset)
            }
            Some(Firmware::Link(m)) => {
                let next = m.poll(now);
                let reset = m.reset_requested().then(|| m.node_id());
                (next, snapshot(m, self.boots), reset)
            }
        };
        let mut snap = ModuleSnapshot {
            software_id: self.info.software_id,
            boot: self.info.boot,
            no_image: self.info.no_image,
            boot_errors: self.info.boot_errors,
            warm_resets: self.info.warm_resets,
            crashed_boots: self.info.crashed_boots,
            ..snap
        };
        if let Some(node) = reset {
            // Program start/reset (0x1F51): a warm reset keeping the node-ID in retained RAM.
            self.info.warm_resets += 1;
            self.power_off();
            self.boot(now, node);
            snap.warm_resets = self.info.warm_resets;
            next = Some(now);
        }
        self.handle.snapshot.set(snap);
        next
    }
}

impl SimModule {
    fn info_snapshot(&self) -> ModuleSnapshot {
        ModuleSnapshot { ..self.info }
    }
}

fn snapshot<A: firmware::hal::Actuator, E: firmware::hal::Encoder>(
    m: &Module<SimCanPort, SharedPin<ChainInput>, SharedPin<ChainOutput>, SharedFlash, A, E>,
    boots: u32,
) -> ModuleSnapshot {
    ModuleSnapshot {
        powered: true,
        boots,
        node_id: m.node_id().map(|n| n.get()),
        nmt: m.nmt_state(),
        status: m.status(),
        error_register: m.error_register(),
        rx_overruns: m.rx_overruns(),
        drive: m.drive_state(),
        ..ModuleSnapshot::default()
    }
}
