//! A simulated assembly: N modules of the unchanged firmware on one bus, wired in chain order, with
//! their records in their flash images, joint modules connected to a physics plant, and the host's
//! endpoint ([`SimBusClient`]) on the same bus.
//!
//! Wiring (module k = records\[k\], base first):
//! * bus: one [`SimBus`](crate::bus::SimBus) node per module (named by serial), then the host node;
//! * chain: line 0 is driven by the *chain start* (the host side or a jumper, [`SimAssembly::set_chain_start`],
//!   high unless [`AssemblyOptions::chain_enabled`] is false), module k's output drives line k + 1
//!   into module k + 1's input ([`crate::gpio::daisy_chain`]);
//! * flash: a [`ModuleFlash`] per module with [`SIM_LAYOUT`] (or the board's geometry and layout,
//!   [`FlashGeometry::Board`]); the record region holds
//!   `protocol::record::encode(record)` stored through the firmware's own `RecordStore` (what
//!   `modrob record encode` + flashing leaves behind) unless overridden by [`FlashImage`]; with
//!   [`NodeIds::Stored`] the config region holds node-ID k + 1 (as after LSS store);
//! * plant ([`AssemblyOptions::plant`]): every joint module's [`SimActuator`]/[`SimEncoder`] share a
//!   [`JointCell`] with the plant device, which at every plant step (at most [`PLANT_PERIOD`])
//!   integrates up to the current time, writes q, q̇ of that time back, then converts the effective
//!   motor current to the joint torque `τ = k_τ k_r i` (record values) held until the next step.
//!   An engaged brake holds its joint (velocity zeroed, position kept). Without a plant the joints
//!   stay at rest at q = 0.
//!
//! Everything random derives from [`AssemblyOptions::seed`].

use std::cell::RefCell;
use std::rc::Rc;

use firmware::app::{FlashLayout, ModuleConfig};
use firmware::storage::{FlashOp, RecordStore, StorageError};
use firmware::update::{self, ImageHeader, Region, UpdateLayout};
use protocol::cob::NodeId;
use protocol::record::{self, EncodeError, MAX_ENCODED_LEN, ModuleRecord};
use protocol::time::{Duration, Instant};

use crate::bus::{BusConfig, NodeConfig};
use crate::flash::CutMode;
use crate::gpio::{ChainLine, ChainOutput, Stuck, daisy_chain};
use crate::hw::{JointCell, SimActuator, SimEncoder, joint_cell};
use crate::module::{ModuleFlash, ModuleHandle, SharedFlash, SimModule};
use crate::plant::{DEFAULT_COUNTS_PER_REV, Plant, PlantConfig, PlantError};
use crate::world::{Device, DeviceCtx, DeviceId, SimBusClient, World};

/// Flash layout of a simulated module (2 KiB sectors): record slots of 4 KiB at 0 and 4 KiB,
/// node configuration slots of 2 KiB at 8 KiB and 10 KiB, then the firmware update slots of
/// [`SIM_UPDATE_LAYOUT`] (the board's slot sizes, `firmware::layout::SLOT_LEN`).
pub const SIM_LAYOUT: FlashLayout = FlashLayout {
    record_base: 0,
    record_slot: 4096,
    config: Some((8192, 2048)),
    update: Some(SIM_UPDATE_LAYOUT),
};
/// Bytes of one firmware slot (active, dfu, backup): 152 KiB as on the board.
pub const SIM_SLOT_LEN: u32 = 152 * 1024;
/// The update slots of a simulated module: active at 16 KiB, dfu, backup, then two state sectors.
pub const SIM_UPDATE_LAYOUT: UpdateLayout = UpdateLayout {
    active: Region {
        base: 16 * 1024,
        len: SIM_SLOT_LEN,
    },
    dfu: Region {
        base: 16 * 1024 + SIM_SLOT_LEN,
        len: SIM_SLOT_LEN,
    },
    backup: Region {
        base: 16 * 1024 + 2 * SIM_SLOT_LEN,
        len: SIM_SLOT_LEN,
    },
    state: Region {
        base: 16 * 1024 + 3 * SIM_SLOT_LEN,
        len: 4096,
    },
};
/// Sectors of a simulated module's flash.
pub const SIM_FLASH_SECTORS: usize = (16 * 1024 + 3 * SIM_SLOT_LEN as usize + 4096) / 2048;
/// Software identification of the image a simulated module leaves the factory with (1.0.0).
pub const SIM_FACTORY_SOFTWARE_ID: u32 = 0x0100_0000;
/// Program bytes of the factory image (the simulator runs the same firmware code whatever the
/// bytes; they exist so the slot logic copies and checks a real image).
pub const SIM_FACTORY_PROGRAM_LEN: usize = 2048;

/// A deterministic stand-in program of `len` bytes for software id `software_id` (what the
/// simulated slots hold; a test makes its "new firmware" with another id).
pub fn sim_program(software_id: u32, len: usize) -> Vec<u8> {
    let mut rng = crate::rng::SimRng::new(u64::from(software_id) ^ 0x5EED_F1A5);
    (0..len).map(|_| rng.next_u64() as u8).collect()
}
/// The longest period of the plant device: it runs at the plant's integration step
/// (`PlantConfig::step`) but at most this; torque is held over one period, the state written
/// back at its start.
pub const PLANT_PERIOD: Duration = Duration::from_millis(1);

/// How the modules get their node-IDs.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum NodeIds {
    /// Unconfigured (0xFF): the host assigns them by LSS chain addressing.
    #[default]
    Unconfigured,
    /// Stored in flash by an earlier commissioning (LSS store): 1, 2, … in chain order.
    Stored,
}

/// What a module's record region holds at power-on.
#[derive(Clone, Debug, PartialEq, Eq)]
pub enum FlashImage {
    /// The encoded record (default).
    Record,
    /// These bytes, stored through the firmware's `RecordStore` (e.g. a corrupt record).
    Bytes(Vec<u8>),
    /// Erased: no record.
    Blank,
    /// A region image as a flasher writes it (e.g. the `.bin` of `modrob record image`): these
    /// bytes programmed from the start of the record region, after erasing the pages they cover
    /// (the pages past them stay erased). Not through `RecordStore`: the firmware must accept or
    /// refuse what is there at boot.
    Region(Vec<u8>),
}

/// The flash geometry and layout of the simulated modules.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum FlashGeometry {
    /// [`SIM_LAYOUT`] on a [`SIM_FLASH_SECTORS`]-sector flash (with a node configuration region).
    #[default]
    Sim,
    /// The STM32G474RE board: 512 KiB of 2 KiB pages, programmed in 8-byte words, with
    /// [`firmware::layout::BOARD_LAYOUT`] (update slots at 0x08008000.., record region at
    /// 0x0807C000, i.e. offset 0x7C000; no node configuration region, so [`NodeIds::Stored`] is
    /// refused).
    Board,
}

impl FlashGeometry {
    /// The firmware's flash layout for this geometry.
    pub fn layout(self) -> FlashLayout {
        match self {
            FlashGeometry::Sim => SIM_LAYOUT,
            FlashGeometry::Board => firmware::layout::BOARD_LAYOUT,
        }
    }

    /// Sectors (erase units) of the flash.
    pub fn sectors(self) -> usize {
        match self {
            FlashGeometry::Sim => SIM_FLASH_SECTORS,
            FlashGeometry::Board => {
                (firmware::layout::FLASH_SIZE / firmware::layout::FLASH_PAGE) as usize
            }
        }
    }

    /// Size of the record region (both slots), bytes.
    pub fn record_region_len(self) -> u32 {
        2 * self.layout().record_slot
    }
}

/// Options of [`SimAssembly::new`].
#[derive(Clone, Debug)]
pub struct AssemblyOptions {
    /// Seed of every random choice (bus faults, plant noise, flash garbage).
    pub seed: u64,
    /// Node-IDs at power-on.
    pub node_ids: NodeIds,
    /// Physics plant for the joint modules; `None`: joints at rest.
    pub plant: Option<PlantConfig>,
    /// Bus settings (bit rate).
    pub bus: BusConfig,
    /// RX FIFO depth of each module's controller (frames).
    pub rx_fifo_depth: usize,
    /// RX FIFO depth of the host's node (frames).
    pub host_rx_fifo_depth: usize,
    /// Per-module flash image overrides (module index, image).
    pub images: Vec<(usize, FlashImage)>,
    /// Flash geometry and layout of every module.
    pub flash: FlashGeometry,
    /// Drive the chain start high at power-on.
    pub chain_enabled: bool,
    /// Torque command deadline of the firmware.
    pub command_deadline: Duration,
    /// Encoder counts per revolution when there is no plant config.
    pub counts_per_rev: u32,
}

impl Default for AssemblyOptions {
    fn default() -> Self {
        AssemblyOptions {
            seed: 0,
            node_ids: NodeIds::Unconfigured,
            plant: None,
            bus: BusConfig::default(),
            rx_fifo_depth: 16,
            host_rx_fifo_depth: 256,
            images: Vec::new(),
            flash: FlashGeometry::Sim,
            chain_enabled: true,
            command_deadline: Duration::from_millis(10),
            counts_per_rev: DEFAULT_COUNTS_PER_REV,
        }
    }
}

/// Why an assembly could not be built.
#[derive(Debug, thiserror::Error)]
pub enum AssemblyError {
    /// No modules.
    #[error("an assembly needs at least one module")]
    Empty,
    /// More modules than node-IDs.
    #[error("{0} modules: at most 127 fit on one CANopen bus")]
    TooMany(usize),
    /// A record does not encode.
    #[error("module {index} (serial {serial}): record does not encode: {source}")]
    Encode {
        /// Chain index.
        index: usize,
        /// Serial.
        serial: u32,
        /// Cause.
        source: EncodeError,
    },
    /// Writing the flash image failed.
    #[error("module {index} (serial {serial}): flash image: {error}")]
    Flash {
        /// Chain index.
        index: usize,
        /// Serial.
        serial: u32,
        /// Cause.
        error: StorageError,
    },
    /// A region image larger than the record region.
    #[error(
        "module {index} (serial {serial}): region image of {len} bytes exceeds the {capacity}-byte record region"
    )]
    RegionTooLarge {
        /// Chain index.
        index: usize,
        /// Serial.
        serial: u32,
        /// Image length.
        len: usize,
        /// Record region size.
        capacity: usize,
    },
    /// An image override names a module that does not exist.
    #[error("flash image override for module {0}, but the assembly has {1} modules")]
    NoSuchModule(usize, usize),
    /// The plant refused the records or its config.
    #[error("plant: {0}")]
    Plant(#[from] PlantError),
}

/// The plant as a world device.
struct PlantDevice {
    plant: Rc<RefCell<Plant>>,
    /// Per joint: its signals and `k_τ k_r`, N·m/A.
    joints: Vec<(JointCell, f64)>,
    held: Vec<Option<f64>>,
    tau: Vec<f64>,
    q: Vec<f64>,
    dq: Vec<f64>,
    /// Device period: the plant's integration step, at most [`PLANT_PERIOD`].
    period: Duration,
    /// The instant the plant state corresponds to.
    last: Instant,
    next: Instant,
    failed: bool,
}

impl PlantDevice {
    fn write_back(&mut self) {
        let p = self.plant.borrow();
        for (j, (cell, _)) in self.joints.iter().enumerate() {
            let mut v = cell.get();
            // What the joint's encoder sees: the link (rigid plant) or the motor shaft / k_r
            // (elastic plant).
            v.position = p.sensed_q()[j];
            v.velocity = p.sensed_dq()[j];
            cell.set(v);
        }
    }
}

impl Device for PlantDevice {
    /// At every device instant `now`: integrate from the previous instant to `now` with the
    /// torque held since then, write back q(now), q̇(now) (so an encoder read at `t` sees the state
    /// at the last device instant ≤ `t`, never a later one), then sample the motor currents as the
    /// torque held until the next instant (a current set at `s` acts from the first instant ≥ `s`,
    /// at most one plant step later).
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        if self.failed {
            return None;
        }
        if now < self.next {
            return Some(self.next);
        }
        let mut p = self.plant.borrow_mut();
        let r = p.advance(now - self.last);
        self.last = now;
        // Brakes: an engaged brake holds the joint where it engaged.
        let mut held_any = false;
        self.q.copy_from_slice(p.q());
        self.dq.copy_from_slice(p.dq());
        for (j, (cell, _)) in self.joints.iter().enumerate() {
            if cell.get().brake {
                let h = *self.held[j].get_or_insert(self.q[j]);
                self.q[j] = h;
                self.dq[j] = 0.0;
                held_any = true;
            } else {
                self.held[j] = None;
            }
        }
        let r = r.and_then(|_| {
            if held_any {
                p.set_state(&self.q, &self.dq)
            } else {
                Ok(())
            }
        });
        for (j, (cell, k)) in self.joints.iter().enumerate() {
            self.tau[j] = f64::from(cell.get().effective_current()) * k;
        }
        let r = r.and_then(|_| p.set_torque(&self.tau));
        drop(p);
        if let Err(e) = r {
            log::error!("plant stopped at {} us: {e}", now.as_micros());
            self.failed = true;
            return None;
        }
        self.write_back();
        self.next = now + self.period;
        Some(self.next)
    }
}

/// A fault that a [`SimAssembly::schedule`] applies at a given virtual time.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ScheduledFault {
    /// Switch module `module`'s supply (a reboot is `on: false` then later `on: true`).
    Power {
        /// Chain index.
        module: usize,
        /// Supply on.
        on: bool,
    },
    /// Set or clear a stuck-at fault on chain line `line` (line k feeds module k).
    Stuck {
        /// Line index, 0..=modules.
        line: usize,
        /// The fault; `None` clears it.
        stuck: Option<Stuck>,
    },
    /// Arm a flash power cut on module `module`: `after_ops` more operations complete, the next
    /// is interrupted ([`crate::flash::SimFlash::cut_power_after`]); the module reboots (its
    /// supply fails) when the cut happens, see [`SimAssembly::schedule`].
    FlashCut {
        /// Chain index.
        module: usize,
        /// Operations that still complete.
        after_ops: u64,
        /// What the interrupted operation leaves.
        mode: CutMode,
    },
}

/// The device applying a [`SimAssembly::schedule`].
struct FaultSchedule {
    /// (time, fault), sorted by time; `next` is the first not yet applied.
    plan: Vec<(Instant, ScheduledFault)>,
    next: usize,
    modules: Vec<Rc<ModuleHandle>>,
    devices: Vec<DeviceId>,
    lines: Vec<ChainLine>,
    /// Modules with an armed flash cut: power off when the flash died, on again 1 ms later.
    cuts: Vec<(usize, Option<Instant>)>,
}

/// How long a module whose flash lost power stays off before its supply returns.
pub const FLASH_CUT_OFF_TIME: Duration = Duration::from_millis(1);
/// Period at which a schedule with an armed flash cut checks whether the cut happened.
const CUT_WATCH: Duration = Duration::from_micros(100);

impl Device for FaultSchedule {
    fn poll(&mut self, now: Instant, ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        while let Some(&(t, f)) = self.plan.get(self.next) {
            if t > now {
                break;
            }
            self.next += 1;
            match f {
                ScheduledFault::Power { module, on } => {
                    if let (Some(m), Some(d)) = (self.modules.get(module), self.devices.get(module))
                    {
                        m.set_power(on);
                        ctx.wake(*d, now);
                    }
                }
                ScheduledFault::Stuck { line, stuck } => {
                    if let Some(l) = self.lines.get(line) {
                        l.set_stuck(stuck);
                        for d in &self.devices {
                            ctx.wake(*d, now);
                        }
                    }
                }
                ScheduledFault::FlashCut {
                    module,
                    after_ops,
                    mode,
                } => {
                    if let Some(m) = self.modules.get(module) {
                        m.flash.0.borrow_mut().cut_power_after(after_ops, mode);
                        self.cuts.push((module, None));
                    }
                }
            }
        }
        // A flash that lost its supply: the module's supply is gone too — off now, back on
        // after FLASH_CUT_OFF_TIME (a brown-out reboot).
        let mut i = 0;
        while i < self.cuts.len() {
            let (k, off_since) = self.cuts[i];
            let (Some(m), Some(d)) = (self.modules.get(k), self.devices.get(k)) else {
                self.cuts.swap_remove(i);
                continue;
            };
            match off_since {
                None if m.flash.0.borrow().is_dead() => {
                    m.set_power(false);
                    ctx.wake(*d, now);
                    self.cuts[i].1 = Some(now);
                }
                Some(t) if now >= t + FLASH_CUT_OFF_TIME => {
                    m.set_power(true);
                    ctx.wake(*d, now);
                    self.cuts.swap_remove(i);
                    continue;
                }
                _ => {}
            }
            i += 1;
        }
        let next_plan = self.plan.get(self.next).map(|(t, _)| *t);
        let watch = (!self.cuts.is_empty()).then_some(now + CUT_WATCH);
        match (next_plan, watch) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        }
    }
}

/// A simulated assembly with its host endpoint. See the module documentation.
pub struct SimAssembly {
    client: SimBusClient,
    modules: Vec<Rc<ModuleHandle>>,
    devices: Vec<DeviceId>,
    chain_start: ChainOutput,
    lines: Vec<ChainLine>,
    plant: Option<Rc<RefCell<Plant>>>,
    records: Vec<ModuleRecord>,
    seed: u64,
}

impl SimAssembly {
    /// Builds the world at t = 0 (see the module documentation). Modules power up at their first
    /// poll, i.e. as soon as the host endpoint advances time.
    pub fn new(
        records: &[ModuleRecord],
        opts: AssemblyOptions,
    ) -> Result<SimAssembly, AssemblyError> {
        if records.is_empty() {
            return Err(AssemblyError::Empty);
        }
        if records.len() > 127 {
            return Err(AssemblyError::TooMany(records.len()));
        }
        for (i, _) in &opts.images {
            if *i >= records.len() {
                return Err(AssemblyError::NoSuchModule(*i, records.len()));
            }
        }
        let mut world = World::new(opts.seed, opts.bus);
        let mut chain = daisy_chain(records.len());
        let counts_per_rev = opts
            .plant
            .as_ref()
            .map_or(opts.counts_per_rev, |p| p.encoder_counts_per_rev);
        let mut plant_joints = Vec::new();
        let mut modules = Vec::with_capacity(records.len());
        let mut devices = Vec::with_capacity(records.len());
        for (k, (rec, pins)) in records.iter().zip(chain.modules.drain(..)).enumerate() {
            let flash = flash_image(k, rec, &opts)?;
            let port = world.attach_port(NodeConfig {
                rx_fifo_depth: opts.rx_fifo_depth,
                name: format!("module {} (serial {})", k + 1, rec.identity.serial),
            });
            let node = port.node();
            let joint = rec.joint().map(|j| {
                let cell = joint_cell();
                let k_tau = f64::from(j.joint.torque_constant) * f64::from(j.joint.gear_ratio);
                plant_joints.push((cell.clone(), k_tau));
                (
                    SimActuator::new(cell.clone()),
                    SimEncoder::new(cell.clone(), counts_per_rev, true),
                    cell,
                )
            });
            let mut cfg = ModuleConfig::new(opts.flash.layout(), rec.identity);
            cfg.command_deadline = opts.command_deadline;
            let (dev, handle) = SimModule::new(port, pins.input, pins.output, flash, joint, cfg);
            devices.push(world.add_device(Box::new(dev), Some(node)));
            modules.push(handle);
        }
        let plant = match &opts.plant {
            Some(cfg) => {
                let p = Rc::new(RefCell::new(Plant::new(
                    records,
                    cfg.clone(),
                    opts.seed ^ 0x9_1A47,
                )?));
                let n = plant_joints.len();
                let dev = PlantDevice {
                    plant: p.clone(),
                    joints: plant_joints,
                    held: vec![None; n],
                    tau: vec![0.0; n],
                    q: vec![0.0; n],
                    dq: vec![0.0; n],
                    period: cfg.step.min(PLANT_PERIOD),
                    last: Instant::ZERO,
                    next: Instant::ZERO,
                    failed: false,
                };
                world.add_device(Box::new(dev), None);
                Some(p)
            }
            None => None,
        };
        let mut start = chain.start;
        if opts.chain_enabled {
            let _ = embedded_hal::digital::OutputPin::set_high(&mut start);
        }
        let client = SimBusClient::attach(
            world,
            NodeConfig {
                rx_fifo_depth: opts.host_rx_fifo_depth,
                name: "host".into(),
            },
        );
        Ok(SimAssembly {
            client,
            modules,
            devices,
            chain_start: start,
            lines: chain.lines,
            plant,
            records: records.to_vec(),
            seed: opts.seed,
        })
    }

    /// The host endpoint (send, recv in virtual time; the world behind it).
    pub fn client(&mut self) -> &mut SimBusClient {
        &mut self.client
    }

    /// The host endpoint, read-only.
    pub fn client_ref(&self) -> &SimBusClient {
        &self.client
    }

    /// Gives the host endpoint back.
    pub fn into_client(self) -> SimBusClient {
        self.client
    }

    /// Virtual time.
    pub fn now(&self) -> Instant {
        self.client.now()
    }

    /// The seed the assembly was built with.
    pub fn seed(&self) -> u64 {
        self.seed
    }

    /// Number of modules.
    pub fn len(&self) -> usize {
        self.modules.len()
    }

    /// Whether there are no modules (never, by construction).
    pub fn is_empty(&self) -> bool {
        self.modules.is_empty()
    }

    /// The records the assembly was built from, chain order.
    pub fn records(&self) -> &[ModuleRecord] {
        &self.records
    }

    /// Module `k` (chain index, 0 = base).
    pub fn module(&self, k: usize) -> &ModuleHandle {
        &self.modules[k]
    }

    /// Module `k` as a shared handle (for a device that acts on it), `None` if out of range.
    pub fn module_shared(&self, k: usize) -> Option<Rc<ModuleHandle>> {
        self.modules.get(k).cloned()
    }

    /// The chain lines: line k feeds module k, line n leaves the last one (stuck-at faults).
    pub fn chain_lines(&self) -> &[ChainLine] {
        &self.lines
    }

    /// Drives the chain start (module 0's enable input).
    pub fn set_chain_start(&mut self, high: bool) {
        let _ = if high {
            embedded_hal::digital::OutputPin::set_high(&mut self.chain_start)
        } else {
            embedded_hal::digital::OutputPin::set_low(&mut self.chain_start)
        };
        let now = self.now();
        for d in &self.devices {
            self.client.world_mut().wake(*d, now);
        }
    }

    /// Switches module `k`'s supply (effective now).
    pub fn set_power(&mut self, k: usize, on: bool) {
        self.modules[k].set_power(on);
        let now = self.now();
        self.client.world_mut().wake(self.devices[k], now);
    }

    /// The plant, if any.
    pub fn plant(&self) -> Option<&Rc<RefCell<Plant>>> {
        self.plant.as_ref()
    }

    /// Module `k`'s shared handle (for an observer device that outlives borrows of the assembly).
    pub fn module_handle(&self, k: usize) -> Rc<ModuleHandle> {
        self.modules[k].clone()
    }

    /// The world device of module `k`.
    pub fn module_device(&self, k: usize) -> DeviceId {
        self.devices[k]
    }

    /// Puts a foreign CANopen node on the bus ([`crate::foreign_node`]: fixed node-ID, boot-up
    /// and heartbeats, no LSS, no record), named `foreign N` on the bus.
    pub fn add_foreign_node(&mut self, cfg: crate::foreign_node::ForeignConfig) -> DeviceId {
        let world = self.client.world_mut();
        let port = world.attach_port(NodeConfig::named(format!("foreign {}", cfg.node.get())));
        let node = port.node();
        let dev = crate::foreign_node::ForeignNode::new(port, cfg);
        world.add_device(Box::new(dev), Some(node))
    }

    /// Applies each fault at its virtual time (a device of the world: exact to the µs, whatever
    /// the host is doing). An armed [`ScheduledFault::FlashCut`] also cuts the module's supply
    /// when the flash dies (within 100 µs) and restores it [`FLASH_CUT_OFF_TIME`] later, so the
    /// module reboots from what the flash holds. Faults naming a module or line that does not
    /// exist are ignored. Call once per assembly (a second call adds a second schedule).
    pub fn schedule(&mut self, mut plan: Vec<(Instant, ScheduledFault)>) {
        plan.sort_by_key(|(t, _)| *t);
        let dev = FaultSchedule {
            plan,
            next: 0,
            modules: self.modules.clone(),
            devices: self.devices.clone(),
            lines: self.lines.clone(),
            cuts: Vec::new(),
        };
        self.client.world_mut().add_device(Box::new(dev), None);
    }
}

fn flash_image(
    k: usize,
    rec: &ModuleRecord,
    opts: &AssemblyOptions,
) -> Result<SharedFlash, AssemblyError> {
    let serial = rec.identity.serial;
    let layout = opts.flash.layout();
    let image = opts
        .images
        .iter()
        .rev()
        .find(|(i, _)| *i == k)
        .map_or(&FlashImage::Record, |(_, im)| im);
    let mut buf = [0u8; MAX_ENCODED_LEN];
    let flash_err = |error| AssemblyError::Flash {
        index: k,
        serial,
        error,
    };
    let mut flash = ModuleFlash::new(opts.flash.sectors());
    let stored: Option<&[u8]> = match image {
        FlashImage::Record => {
            let n = record::encode(rec, &mut buf).map_err(|source| AssemblyError::Encode {
                index: k,
                serial,
                source,
            })?;
            Some(&buf[..n])
        }
        FlashImage::Bytes(b) => Some(b),
        FlashImage::Blank => None,
        FlashImage::Region(bytes) => {
            let region_len = opts.flash.record_region_len();
            program_region(&mut flash, layout.record_base, region_len, bytes).map_err(
                |e| match e {
                    RegionError::TooLarge => AssemblyError::RegionTooLarge {
                        index: k,
                        serial,
                        len: bytes.len(),
                        capacity: opts.flash.record_region_len() as usize,
                    },
                    RegionError::Flash(error) => flash_err(error),
                },
            )?;
            None
        }
    };
    if let Some(bytes) = stored {
        let mut store = RecordStore::new(&mut flash, layout.record_base, layout.record_slot)
            .map_err(flash_err)?;
        store.store(bytes).map_err(flash_err)?;
    }
    // The factory image in the active slot (what the board's programmer flashes: `modrob
    // firmware pack` output at 0x08008000), where the layout has update slots.
    if let Some(slots) = layout.update {
        let program = sim_program(SIM_FACTORY_SOFTWARE_ID, SIM_FACTORY_PROGRAM_LEN);
        let header = ImageHeader::for_program(
            rec.identity.vendor_id,
            rec.identity.product_code,
            SIM_FACTORY_SOFTWARE_ID,
            &program,
        );
        if update::write_image(&mut flash, slots.active, &header, &program).is_err() {
            return Err(flash_err(StorageError::Geometry("update slots")));
        }
    }
    if opts.node_ids == NodeIds::Stored
        && let Some(node) = NodeId::new(k as u8 + 1)
        && !firmware::app::write_stored_node_id(&mut flash, &layout, node)
    {
        return Err(flash_err(StorageError::Geometry("config region")));
    }
    Ok(SharedFlash::new(flash))
}

enum RegionError {
    TooLarge,
    Flash(StorageError),
}

/// Programs `bytes` at `base` (a region of `region_len` bytes) as a flasher does: erase the pages
/// the bytes cover, then program them in words (the last one padded with 0xFF).
fn program_region(
    flash: &mut ModuleFlash,
    base: u32,
    region_len: u32,
    bytes: &[u8],
) -> Result<(), RegionError> {
    use embedded_storage::nor_flash::{NorFlash, NorFlashError};
    let err = |op, offset, e: crate::flash::SimFlashError| {
        RegionError::Flash(StorageError::Flash {
            op,
            offset,
            kind: e.kind(),
        })
    };
    if bytes.len() > region_len as usize {
        return Err(RegionError::TooLarge);
    }
    if bytes.is_empty() {
        return Ok(());
    }
    let page = ModuleFlash::ERASE_SIZE;
    let word = ModuleFlash::WRITE_SIZE;
    let erase_end = base + bytes.len().div_ceil(page) as u32 * page as u32;
    flash
        .erase(base, erase_end)
        .map_err(|e| err(FlashOp::Erase, base, e))?;
    let mut padded = bytes.to_vec();
    padded.resize(bytes.len().div_ceil(word) * word, 0xFF);
    flash
        .write(base, &padded)
        .map_err(|e| err(FlashOp::Write, base, e))
}
