//! `--watch`: a module removed and plugged back is noticed, the arm stopped, and the assembly
//! re-commissioned (paper: the model follows the reassembly on the fly).

mod sim_common;

use host::commission::script::{Action, ScriptedAssembly, Step};
use host::commission::{Change, CommissionOptions, WatchOptions, commission, watch};
use protocol::nmt::NmtState;
use protocol::time::{Duration, Instant};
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
