//! `--watch`: a module removed and plugged back, or swapped for another module (same type or
//! another type) at the same chain position, is noticed, the arm stopped, and the assembly
//! re-commissioned (paper: the model follows the reassembly on the fly).
//!
//! Documented outcome of a swap (power-off shorter than the heartbeat timeout): the new module
//! boots without node-ID, so the periodic LSS probe sees an enabled unconfigured module within
//! one probe period → `Change::NewModule`; the arm is stopped (NMT stop), re-commissioned, and
//! the new assembly has the new serial at that position and a model built from the new record;
//! `WatchEvent::diff` gives (old serial removed, new serial added).

mod sim_common;

use modrob_canopen::bus::{BusError, CanBus};
use modrob_canopen::commission::watch::WatchEvent;
use modrob_canopen::commission::{
    Change, CommissionOptions, Commissioned, WatchOptions, commission, watch,
};
use modrob_lab::script::{Action, ScriptedAssembly, Step};
use modrob_lab::sim_bus::SimBus;
use protocol::nmt::NmtState;
use protocol::record::ModuleRecord;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim_common::lwa4p;

#[test]
fn removal_and_replug_are_recommissioned() {
    let recs = lwa4p("I");
    let asm = SimAssembly::new(&recs, AssemblyOptions::default()).unwrap();
    let at = |ms| Instant::ZERO + Duration::from_millis(ms);
    // The end-effector (module 9) is unplugged at 0.5 s and plugged back at 1.0 s.
    let mut bus = ScriptedAssembly::new(
        asm,
        vec![
            Step {
                at: at(500),
                action: Action::PowerOff(8),
            },
            Step {
                at: at(1000),
                action: Action::PowerOn(8),
            },
        ],
    );
    let opts = CommissionOptions::virtual_time();
    let first = commission(&mut bus, &opts).unwrap();
    assert_eq!(first.modules.len(), 9);
    let w = WatchOptions {
        heartbeat_timeout: Duration::from_millis(300),
        probe_period: Duration::from_millis(100),
        probe_window: opts.lss.window,
        until: Some(at(2000)),
        max_recommissions: 10,
    };
    let mut seen = Vec::new();
    let out = watch(&mut bus, &opts, &w, &first, &mut |e| {
        seen.push(e.change.clone())
    });
    assert!(out.bus_error.is_none());
    assert_eq!(out.events.len(), 2, "{seen:?}");
    // 1: heartbeat of node 9 lost within 0.5 s + timeout (+ one heartbeat period).
    let e = &out.events[0];
    assert_eq!(
        e.change,
        Change::Lost {
            node: 9,
            serial: 1009
        }
    );
    assert!(e.at >= at(500) && e.at <= at(500 + 300 + 100), "{:?}", e.at);
    let c = e.result.as_ref().unwrap();
    assert_eq!(c.modules.len(), 8);
    assert_eq!(e.diff(), (vec![1009], vec![]));
    // 2: the replugged module (no node-ID) answers the LSS probe within one probe period.
    let e = &out.events[1];
    assert_eq!(e.change, Change::NewModule);
    assert!(e.at >= at(1000) && e.at <= at(1000 + 100 + 5), "{:?}", e.at);
    let c = e.result.as_ref().unwrap();
    assert_eq!(c.modules.len(), 9);
    assert_eq!(e.diff(), (vec![], vec![1009]));
    assert_eq!(c.records, recs);
    // The arm was stopped before re-commissioning: right after a change every node is stopped,
    // and re-commissioning leaves them pre-operational.
    for k in 0..9 {
        assert_eq!(
            bus.asm.module(k).snapshot().nmt,
            NmtState::PreOperational,
            "module {k}"
        );
    }
}

/// The scripted assembly plus one module *swap*: at `at`, while module `k` is unpowered, its
/// flash (record, hence identity and LSS address) is replaced by another module's — physically,
/// a different module plugged in at the same chain position.
struct Swapping {
    bus: ScriptedAssembly,
    swap: Option<(Instant, usize, sim::module::ModuleFlash)>,
}

impl Swapping {
    fn due(&mut self) {
        if let Some((at, k, _)) = &self.swap
            && self.bus.asm.now() >= *at
        {
            let k = *k;
            if let Some((_, _, image)) = self.swap.take() {
                assert!(!self.bus.asm.module(k).power(), "swap only while unpowered");
                *self.bus.asm.module(k).flash.0.borrow_mut() = image;
            }
        }
    }
}

impl CanBus for Swapping {
    fn send(&mut self, f: &CanFrame) -> Result<(), BusError> {
        self.due();
        self.bus.send(f)
    }
    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        loop {
            self.due();
            match self.swap.as_ref().map(|s| s.0) {
                Some(at) if at < deadline => {
                    if let Some(f) = self.bus.recv(at)? {
                        return Ok(Some(f));
                    }
                }
                _ => return self.bus.recv(deadline),
            }
        }
    }
    fn now(&self) -> Instant {
        self.bus.now()
    }
}

fn total_mass(m: &modrob_model::Model) -> f64 {
    m.base_body().mass + m.bodies().iter().map(|b| b.mass).sum::<f64>()
}

/// Swaps module `k` for `new` (off at 0.5 s, new flash at 0.51 s, on at 0.52 s — shorter than
/// the heartbeat timeout, so only the LSS probe can notice) and watches until 1.5 s.
fn swap_and_watch(k: usize, new: ModuleRecord) -> (Commissioned, WatchEvent, Vec<ModuleRecord>) {
    let recs = lwa4p("I");
    let mut after = recs.clone();
    after[k] = new;
    let donor = SimBus(SimAssembly::new(&after, AssemblyOptions::default()).unwrap());
    let image = donor.module(k).flash.0.borrow().clone();
    let asm = SimAssembly::new(&recs, AssemblyOptions::default()).unwrap();
    let at = |ms| Instant::ZERO + Duration::from_millis(ms);
    let mut bus = Swapping {
        bus: ScriptedAssembly::new(
            asm,
            vec![
                Step {
                    at: at(500),
                    action: Action::PowerOff(k),
                },
                Step {
                    at: at(520),
                    action: Action::PowerOn(k),
                },
            ],
        ),
        swap: Some((at(510), k, image)),
    };
    let opts = CommissionOptions::virtual_time();
    let first = commission(&mut bus, &opts).unwrap();
    assert_eq!(first.records, recs);
    let w = WatchOptions {
        heartbeat_timeout: Duration::from_millis(300),
        probe_period: Duration::from_millis(100),
        probe_window: opts.lss.window,
        until: Some(at(1500)),
        max_recommissions: 10,
    };
    let out = watch(&mut bus, &opts, &w, &first, &mut |_| {});
    assert!(out.bus_error.is_none());
    assert_eq!(out.events.len(), 1, "{:?}", out.events);
    let ev = out.events.into_iter().next().unwrap();
    if let Ok(c) = &ev.result {
        eprintln!("re-commissioned: {:?}; notes {:?}", c.timing, c.notes);
    }
    // Detected by the periodic LSS probe (the new module has no node-ID) before the heartbeat
    // timeout of the old node-ID could expire: within one probe period of the power-on.
    assert_eq!(ev.change, Change::NewModule);
    assert!(
        ev.at >= at(520) && ev.at <= at(520 + 100 + 5),
        "{:?}",
        ev.at
    );
    // The arm was stopped and re-commissioned: every node is pre-operational again.
    for m in 0..recs.len() {
        assert_eq!(
            bus.bus.asm.module(m).snapshot().nmt,
            NmtState::PreOperational,
            "module {m}"
        );
    }
    (first, ev, after)
}

#[test]
fn swap_for_a_module_of_the_same_type_is_recommissioned_with_the_new_serial() {
    // PB2.1 (chain index 3, serial 1003, joint 3) replaced by an identical module, serial 2003.
    let mut new = lwa4p("I")[3].clone();
    new.identity.serial = 2003;
    let (first, ev, after) = swap_and_watch(3, new);
    assert_eq!(ev.diff(), (vec![1003], vec![2003]));
    let c = ev.result.as_ref().unwrap();
    assert_eq!(c.modules.len(), 9);
    assert_eq!((c.modules[3].node_id, c.modules[3].serial), (4, 2003));
    assert_eq!(c.records, after);
    // The model is the new one: joint 3 is now the module with serial 2003.
    assert_eq!(first.model.joints()[2].serial, 1003);
    assert_eq!(c.model.joints()[2].serial, 2003);
}

#[test]
fn swap_for_a_module_of_another_type_is_recommissioned_with_its_record() {
    // L1 (chain index 2, serial 1007: a = 0.35 m, 1.62 kg) replaced by a link of another type
    // (product 0x22, revision 2, serial 3008) with L2's geometry and mass (1.0 kg).
    let recs = lwa4p("I");
    let mut new = recs[5].clone();
    new.identity.serial = 3008;
    new.identity.product_code = 0x22;
    new.identity.revision = 2;
    let (first, ev, after) = swap_and_watch(2, new);
    assert_eq!(ev.diff(), (vec![1007], vec![3008]));
    let c = ev.result.as_ref().unwrap();
    assert_eq!(c.modules.len(), 9);
    let m = &c.modules[2];
    assert_eq!(
        (m.node_id, m.serial, m.product_code, m.revision),
        (3, 3008, 0x22, 2)
    );
    assert_eq!(c.records, after);
    // The model follows the new record: the arm is 1.62 − 1.0 = 0.62 kg lighter (masses of the
    // two links in the characterization file), and its kinematics changed.
    let d = total_mass(&first.model) - total_mass(&c.model);
    assert!((d - 0.62).abs() < 1e-5, "mass difference {d}");
    assert_ne!(first.model.dh(), c.model.dh());
}
