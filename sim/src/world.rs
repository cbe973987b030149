//! The discrete-event scheduler: virtual time, devices, the bus, and an in-process host endpoint.
//!
//! A [`World`] owns a [`SimBus`] (shared with the devices' [`SimCanPort`]s through
//! `Rc<RefCell<…>>`; single-threaded) and a set of [`Device`]s. Events are ordered by
//! (time, sequence number), so a run is a pure function of the seed and the inputs.
//!
//! * A device is polled at the wake-up time it last returned, and additionally (spuriously, from
//!   its point of view) whenever its bus node received a frame or had a transmit mailbox freed.
//!   Devices must therefore tolerate extra polls.
//! * At equal times, device polls come before bus events, so a reply queued by a device woken by
//!   a delivery at `t` takes part in the arbitration at `t`.
//! * A wake-up request at or before `now` is treated as `now + 1 µs`: a device cannot stall
//!   virtual time by polling itself at one instant forever.
//!
//! [`SimBusClient`] is the host-side participant (the CANopen master running in the same
//! process): it owns the world and advances it while the host waits for frames.

use std::cell::RefCell;
use std::cmp::Reverse;
use std::collections::{BinaryHeap, VecDeque};
use std::rc::Rc;

use embedded_can::nb::Can;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::bus::{BusConfig, LinkState, NodeConfig, NodeHandle, SimBus};
use crate::port::{PortError, SimCanPort};
use crate::rng::SimRng;

/// A simulated participant: a firmware instance with its peripherals, a plant, a test stub.
pub trait Device {
    /// Runs the device at virtual time `now`; returns when it next wants to run (`None`: only when
    /// its bus node has news).
    fn poll(&mut self, now: Instant, ctx: &mut DeviceCtx<'_>) -> Option<Instant>;
}

/// What a device gets besides the time.
pub struct DeviceCtx<'a> {
    /// This device.
    pub id: DeviceId,
    /// The bus node this device was registered with, if any.
    pub node: Option<NodeHandle>,
    /// This device's own random stream (forked from the world seed by device index).
    pub rng: &'a mut SimRng,
    wakes: &'a mut Vec<(DeviceId, Instant)>,
}

impl DeviceCtx<'_> {
    /// Wakes device `id` at `at` (or now, if earlier), in addition to its own schedule — e.g. a
    /// fault schedule that switched a module's supply.
    pub fn wake(&mut self, id: DeviceId, at: Instant) {
        self.wakes.push((id, at));
    }
}

/// A device of one world, by registration order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub struct DeviceId(usize);

impl DeviceId {
    /// Registration index, 0-based.
    pub fn index(self) -> usize {
        self.0
    }
}

/// Marks a queue entry that wakes its device regardless of later re-scheduling.
const NOTIFY: u64 = u64::MAX;

#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
struct Entry {
    time: Instant,
    seq: u64,
    dev: usize,
    /// Timer generation, or [`NOTIFY`].
    generation: u64,
}

struct Slot {
    dev: Box<dyn Device>,
    node: Option<NodeHandle>,
    rng: SimRng,
    generation: u64,
}

/// The simulation. See the module documentation.
pub struct World {
    bus: Rc<RefCell<SimBus>>,
    now: Instant,
    queue: BinaryHeap<Reverse<Entry>>,
    seq: u64,
    devices: Vec<Slot>,
    /// Device registered for each bus node (index = node index).
    node_device: Vec<Option<usize>>,
    rng: SimRng,
    scratch: Vec<NodeHandle>,
    wakes: Vec<(DeviceId, Instant)>,
    polls: u64,
}

impl World {
    /// An empty world at time zero; every random choice derives from `seed`.
    pub fn new(seed: u64, bus: BusConfig) -> Self {
        let mut rng = SimRng::new(seed);
        let bus_seed = rng.fork(0xB05).next_u64();
        World {
            bus: Rc::new(RefCell::new(SimBus::new(bus, bus_seed))),
            now: Instant::ZERO,
            queue: BinaryHeap::new(),
            seq: 0,
            devices: Vec::new(),
            node_device: Vec::new(),
            rng,
            scratch: Vec::new(),
            wakes: Vec::new(),
            polls: 0,
        }
    }

    /// Current virtual time.
    pub fn now(&self) -> Instant {
        self.now
    }

    /// The shared bus (statistics, faults, traces). Do not hold the borrow across [`World::step`].
    pub fn bus(&self) -> &Rc<RefCell<SimBus>> {
        &self.bus
    }

    /// Device polls performed so far (a cost measure for benchmarks).
    pub fn polls(&self) -> u64 {
        self.polls
    }

    /// Attaches a new bus node and returns its controller.
    pub fn attach_port(&mut self, cfg: NodeConfig) -> SimCanPort {
        let node = self.bus.borrow_mut().attach(cfg);
        SimCanPort::new(self.bus.clone(), node)
    }

    /// Registers `dev`, first polled at the current time. With `node`, it is also woken whenever
    /// that node receives a frame or frees a mailbox.
    ///
    /// # Panics
    /// If `node` already has a device (a wiring error of the simulation setup).
    pub fn add_device(&mut self, dev: Box<dyn Device>, node: Option<NodeHandle>) -> DeviceId {
        let i = self.devices.len();
        if let Some(n) = node {
            if self.node_device.len() <= n.index() {
                self.node_device.resize(n.index() + 1, None);
            }
            assert!(
                self.node_device[n.index()].is_none(),
                "bus node {} already has a device",
                n.index()
            );
            self.node_device[n.index()] = Some(i);
        }
        let rng = self.rng.fork(i as u64);
        self.devices.push(Slot {
            dev,
            node,
            rng,
            generation: 0,
        });
        self.push(self.now, i, 0);
        DeviceId(i)
    }

    /// Swaps in a new device for `id` (e.g. a firmware instance after a power cycle); the old
    /// one's pending wake-ups are cancelled and the new one is polled now. Returns the old device.
    pub fn replace_device(&mut self, id: DeviceId, dev: Box<dyn Device>) -> Box<dyn Device> {
        let slot = &mut self.devices[id.0];
        slot.generation += 1;
        let g = slot.generation;
        let old = std::mem::replace(&mut slot.dev, dev);
        self.push(self.now, id.0, g);
        old
    }

    /// The device `id` (to inspect or reconfigure it between steps).
    pub fn device_mut(&mut self, id: DeviceId) -> &mut dyn Device {
        self.devices[id.0].dev.as_mut()
    }

    /// Wakes `id` at `at` (or now, if earlier), in addition to its own schedule.
    pub fn wake(&mut self, id: DeviceId, at: Instant) {
        self.push(at.max(self.now), id.0, NOTIFY);
    }

    fn push(&mut self, time: Instant, dev: usize, generation: u64) {
        self.seq += 1;
        self.queue.push(Reverse(Entry {
            time,
            seq: self.seq,
            dev,
            generation,
        }));
    }

    fn drop_stale(&mut self) {
        while let Some(Reverse(e)) = self.queue.peek() {
            if e.generation != NOTIFY && e.generation != self.devices[e.dev].generation {
                self.queue.pop();
            } else {
                break;
            }
        }
    }

    /// Time of the next event (device wake-up or bus event), `None` if nothing will ever happen.
    pub fn next_event_time(&mut self) -> Option<Instant> {
        self.drop_stale();
        let dev = self.queue.peek().map(|Reverse(e)| e.time);
        let bus = self.bus.borrow().next_event(self.now);
        match (dev, bus) {
            (Some(d), Some(b)) => Some(d.min(b)),
            (d, b) => d.or(b),
        }
    }

    /// Processes the single next event (one device poll or one bus step) and returns its time;
    /// `None` (time unchanged) if nothing is scheduled.
    pub fn step(&mut self) -> Option<Instant> {
        self.drop_stale();
        let dev_t = self.queue.peek().map(|Reverse(e)| e.time);
        let bus_t = self.bus.borrow().next_event(self.now);
        let device_first = match (dev_t, bus_t) {
            (Some(d), Some(b)) => d <= b,
            (Some(_), None) => true,
            (None, Some(_)) => false,
            (None, None) => return None,
        };
        if device_first {
            let Reverse(e) = self.queue.pop()?;
            self.now = self.now.max(e.time);
            self.poll_device(e.dev);
        } else {
            let t = bus_t?;
            self.now = self.now.max(t);
            let mut bus = self.bus.borrow_mut();
            bus.process(self.now);
            bus.drain_notifications(&mut self.scratch);
            drop(bus);
            let mut notified = std::mem::take(&mut self.scratch);
            for n in notified.drain(..) {
                if let Some(Some(d)) = self.node_device.get(n.index()) {
                    let d = *d;
                    self.push(self.now, d, NOTIFY);
                }
            }
            self.scratch = notified;
        }
        Some(self.now)
    }

    fn poll_device(&mut self, i: usize) {
        let now = self.now;
        let slot = &mut self.devices[i];
        let mut wakes = std::mem::take(&mut self.wakes);
        let mut ctx = DeviceCtx {
            id: DeviceId(i),
            node: slot.node,
            rng: &mut slot.rng,
            wakes: &mut wakes,
        };
        let next = slot.dev.poll(now, &mut ctx);
        slot.generation += 1;
        let g = slot.generation;
        self.polls += 1;
        if let Some(t) = next {
            let t = if t <= now {
                now + Duration::from_micros(1)
            } else {
                t
            };
            self.push(t, i, g);
        }
        for (id, at) in wakes.drain(..) {
            if id.0 < self.devices.len() {
                self.push(at.max(now), id.0, NOTIFY);
            }
        }
        self.wakes = wakes;
    }

    /// Processes every event up to and including `t`, then sets the clock to `t` (if later).
    pub fn run_until(&mut self, t: Instant) {
        while let Some(ev) = self.next_event_time() {
            if ev > t {
                break;
            }
            self.step();
        }
        self.now = self.now.max(t);
    }

    /// `run_until(now + d)`.
    pub fn run_for(&mut self, d: Duration) {
        let t = self.now + d;
        self.run_until(t);
    }
}

/// Errors of the in-process host endpoint.
#[derive(Clone, Copy, Debug, PartialEq, Eq, thiserror::Error)]
pub enum ClientError {
    /// The host's node went bus-off (e.g. it kept transmitting with nobody acknowledging).
    #[error("host node is bus-off")]
    BusOff,
    /// The host's node is disconnected.
    #[error("host node is disconnected")]
    Disconnected,
    /// More than the send queue's capacity of frames are waiting for a mailbox.
    #[error("send queue full ({0} frames waiting)")]
    SendQueueFull(usize),
    /// Received frames were lost because the host did not read them (reported once).
    #[error("receive queue overrun: frames lost")]
    Overrun,
}

/// Capacity of the client's send and receive queues (frames).
pub const CLIENT_QUEUE: usize = 4096;

#[derive(Default)]
struct ClientQueues {
    tx: VecDeque<CanFrame>,
    rx: VecDeque<(Instant, CanFrame)>,
    overrun: bool,
}

struct ClientDevice {
    port: SimCanPort,
    q: Rc<RefCell<ClientQueues>>,
}

impl Device for ClientDevice {
    fn poll(&mut self, now: Instant, _ctx: &mut DeviceCtx<'_>) -> Option<Instant> {
        let mut q = self.q.borrow_mut();
        loop {
            match self.port.receive() {
                Ok(f) => {
                    if q.rx.len() >= CLIENT_QUEUE {
                        q.overrun = true;
                    } else {
                        q.rx.push_back((now, f));
                    }
                }
                Err(nb::Error::Other(PortError::Overrun)) => q.overrun = true,
                Err(_) => break,
            }
        }
        while let Some(f) = q.tx.front() {
            match self.port.transmit(f) {
                Ok(_) => {
                    q.tx.pop_front();
                }
                // WouldBlock: woken again when a mailbox frees. Bus-off/disconnected: kept
                // queued; `send` reports the state.
                Err(_) => break,
            }
        }
        None
    }
}

/// The host's endpoint on a simulated bus, in virtual time. Owns the [`World`]; every wait of the
/// host advances the simulation, so host code written against a real bus drives the simulation.
///
/// Its methods mirror `modrob_canopen::bus::CanBus` (`send`, `recv(deadline)`, `now`).
pub struct SimBusClient {
    world: World,
    q: Rc<RefCell<ClientQueues>>,
    dev: DeviceId,
    node: NodeHandle,
}

impl SimBusClient {
    /// Attaches the host to `world`'s bus as a new node (RX FIFO depth from `cfg`).
    pub fn attach(mut world: World, cfg: NodeConfig) -> Self {
        let port = world.attach_port(cfg);
        let node = port.node();
        let q = Rc::new(RefCell::new(ClientQueues::default()));
        let dev = world.add_device(Box::new(ClientDevice { port, q: q.clone() }), Some(node));
        SimBusClient {
            world,
            q,
            dev,
            node,
        }
    }

    /// The simulation (add faults, inspect statistics, power-cycle devices).
    pub fn world(&self) -> &World {
        &self.world
    }

    /// The simulation, mutable.
    pub fn world_mut(&mut self) -> &mut World {
        &mut self.world
    }

    /// Gives the world back.
    pub fn into_world(self) -> World {
        self.world
    }

    /// The host's bus node.
    pub fn node(&self) -> NodeHandle {
        self.node
    }

    /// Virtual time.
    pub fn now(&self) -> Instant {
        self.world.now()
    }

    /// Queues `frame` for transmission (it enters a mailbox at the current virtual time, or as
    /// soon as one frees). Does not advance time.
    pub fn send(&mut self, frame: &CanFrame) -> Result<(), ClientError> {
        match self.world.bus().borrow().link_state(self.node) {
            LinkState::BusOff => return Err(ClientError::BusOff),
            LinkState::Disconnected => return Err(ClientError::Disconnected),
            LinkState::Active => {}
        }
        {
            let mut q = self.q.borrow_mut();
            if q.tx.len() >= CLIENT_QUEUE {
                return Err(ClientError::SendQueueFull(q.tx.len()));
            }
            q.tx.push_back(*frame);
        }
        let now = self.world.now();
        self.world.wake(self.dev, now);
        Ok(())
    }

    /// A frame already received, without advancing time.
    pub fn try_recv(&mut self) -> Result<Option<CanFrame>, ClientError> {
        Ok(self.try_recv_timed()?.map(|(_, f)| f))
    }

    fn try_recv_timed(&mut self) -> Result<Option<(Instant, CanFrame)>, ClientError> {
        let mut q = self.q.borrow_mut();
        if q.overrun {
            q.overrun = false;
            return Err(ClientError::Overrun);
        }
        Ok(q.rx.pop_front())
    }

    /// The next frame from the bus, advancing virtual time at most to `deadline`; `Ok(None)` at
    /// the deadline (the clock then reads `deadline`).
    pub fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, ClientError> {
        Ok(self.recv_timed(deadline)?.map(|(_, f)| f))
    }

    /// Like [`SimBusClient::recv`], with the virtual time the frame was received (end of frame).
    pub fn recv_timed(
        &mut self,
        deadline: Instant,
    ) -> Result<Option<(Instant, CanFrame)>, ClientError> {
        loop {
            if let Some(x) = self.try_recv_timed()? {
                return Ok(Some(x));
            }
            match self.world.next_event_time() {
                Some(t) if t <= deadline => {
                    self.world.step();
                }
                _ => {
                    self.world.run_until(deadline);
                    return Ok(None);
                }
            }
        }
    }

    /// Advances virtual time to `deadline`, processing everything on the way (received frames
    /// are kept for [`SimBusClient::recv`]).
    pub fn advance_until(&mut self, deadline: Instant) {
        self.world.run_until(deadline);
    }

    /// The host pauses for `d` of virtual time (a stalled host process: descheduled, swapped,
    /// stopped in a debugger): the world runs on, the host sends nothing and reads nothing;
    /// frames received meanwhile wait in its queue (up to [`CLIENT_QUEUE`], then an overrun).
    pub fn stall(&mut self, d: Duration) {
        let t = self.world.now() + d;
        self.world.run_until(t);
    }

    /// Advances until the bus is quiet — no frame on the wire, none pending in any mailbox or in
    /// the host's send queue, no device event due at the current instant — or until `deadline`,
    /// whichever is first. Returns the time reached.
    pub fn run_until_idle_or(&mut self, deadline: Instant) -> Instant {
        loop {
            let next = self.world.next_event_time();
            let quiet = {
                let bus = self.world.bus().borrow();
                !bus.is_busy() && !bus.has_pending()
            } && self.q.borrow().tx.is_empty()
                && next.is_none_or(|t| t > self.world.now());
            if quiet {
                return self.world.now();
            }
            match next {
                Some(t) if t <= deadline => {
                    self.world.step();
                }
                _ => {
                    self.world.run_until(deadline);
                    return self.world.now();
                }
            }
        }
    }
}
