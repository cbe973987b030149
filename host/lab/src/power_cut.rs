//! Power cuts during a record write on the simulated bus: [`PowerCutBus`] is a [`CanBus`] over a
//! [`SimAssembly`] that cuts one module's supply at a chosen point of the host's SDO exchange
//! with it ([`Cut`]) and restores it [`OFF_TIME`] later — the module reboots from what its flash
//! holds. Used by the power-cut tests of `modrob_canopen::records::write_record` and by
//! `modrob record write --bus sim:… --sim-cut …`.

use modrob_canopen::bus::{BusError, CanBus};
use protocol::profile::STORE;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{ScheduledFault, SimAssembly};
use sim::flash::CutMode;

use crate::sim_bus::SimBus;

/// How long a cut module stays without supply.
pub const OFF_TIME: Duration = Duration::from_millis(1);

/// Where the cut falls.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cut {
    /// Just before the host's `k`-th SDO request frame to the node (counting from 0) reaches
    /// the bus: the module is off when it would answer it.
    BeforeRequest(u32),
    /// Just before the "save" request (0x1010:1) reaches the bus: after the download, before
    /// the save.
    BeforeSave,
    /// With the "save" request, the module's flash loses power after `ops` more operations
    /// (erase/write/read) of the commit ([`sim::flash::SimFlash::cut_power_after`], the
    /// interrupted operation left half-done, seeded); the module's supply follows.
    DuringCommit {
        /// Flash operations that still complete.
        ops: u64,
        /// Seed of the half-done operation.
        seed: u64,
    },
}

impl std::str::FromStr for Cut {
    type Err = String;
    /// `request:K`, `save`, `commit:OPS` (seed 1).
    fn from_str(s: &str) -> Result<Cut, String> {
        let num = |v: &str| {
            v.parse::<u64>()
                .map_err(|_| format!("{s:?}: {v:?} is not a whole number"))
        };
        match s.split_once(':') {
            Some(("request", k)) => Ok(Cut::BeforeRequest(
                u32::try_from(num(k)?).map_err(|_| format!("{s:?}: K is out of range"))?,
            )),
            Some(("commit", n)) => Ok(Cut::DuringCommit {
                ops: num(n)?,
                seed: 1,
            }),
            None if s == "save" => Ok(Cut::BeforeSave),
            _ => Err(format!(
                "{s:?}: expected request:K (before the K-th SDO request), save (after the download, before the save) or commit:OPS (after OPS flash operations of the commit)"
            )),
        }
    }
}

/// A [`CanBus`] over `asm` that cuts module `module` (node `node`) once, at `cut`.
pub struct PowerCutBus<'a> {
    /// The assembly.
    pub bus: SimBus<&'a mut SimAssembly>,
    module: usize,
    node: u8,
    cut: Cut,
    requests: u32,
    /// Bus time of the cut, once it happened.
    pub cut_at: Option<Instant>,
}

impl<'a> PowerCutBus<'a> {
    /// Cuts module `module` (chain index, at node-ID `node`) at `cut`.
    pub fn new(asm: &'a mut SimAssembly, module: usize, node: u8, cut: Cut) -> Self {
        PowerCutBus {
            bus: SimBus(asm),
            module,
            node,
            cut,
            requests: 0,
            cut_at: None,
        }
    }

    fn power_cut(&mut self) {
        let now = self.bus.now();
        self.cut_at = Some(now);
        self.bus.0.set_power(self.module, false);
        self.bus.0.schedule(vec![(
            now + OFF_TIME,
            ScheduledFault::Power {
                module: self.module,
                on: true,
            },
        )]);
    }
}

/// Whether `f` is an SDO download request to 0x1010:1 (an initiate: ccs 1).
fn is_save_request(f: &CanFrame) -> bool {
    let p = f.payload();
    let [lo, hi] = STORE.to_le_bytes();
    p.len() == 8 && p[0] >> 5 == 1 && p[1] == lo && p[2] == hi && p[3] == 1
}

impl CanBus for PowerCutBus<'_> {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        let to_node = frame.cob_id() == Some(0x600 + u16::from(self.node));
        if to_node && self.cut_at.is_none() {
            match self.cut {
                Cut::BeforeRequest(k) => {
                    if self.requests == k {
                        self.power_cut();
                    }
                }
                Cut::BeforeSave => {
                    if is_save_request(frame) {
                        self.power_cut();
                    }
                }
                Cut::DuringCommit { ops, seed } => {
                    if is_save_request(frame) {
                        let now = self.bus.now();
                        self.cut_at = Some(now);
                        self.bus.0.schedule(vec![(
                            now,
                            ScheduledFault::FlashCut {
                                module: self.module,
                                after_ops: ops,
                                mode: CutMode::Garbage { seed },
                            },
                        )]);
                    }
                }
            }
            self.requests += 1;
        }
        self.bus.send(frame)
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        self.bus.recv(deadline)
    }

    fn now(&self) -> Instant {
        self.bus.now()
    }
}
