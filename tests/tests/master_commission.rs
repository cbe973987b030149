//! `protocol::master::Master` commissioning the simulated assemblies (the unchanged firmware on
//! the simulated bus) through the test pump `tests::master_pump`: chain order, records
//! byte-identical to what `record encode` produces from the characterization file, the
//! stuck-high refusal, missing and silent modules, and a lossy link.

mod sim_common;

use protocol::cob::NodeId;
use protocol::master::{Config, Error, Event, Master};
use protocol::record::ModuleRecord;
use protocol::sdo::client::ClientError;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::fault::IdFilter;
use sim::gpio::Stuck;
use sim_common::{encoded, lwa4p};
use tests::master_pump::{Run, commission};

const LIMIT: Duration = Duration::from_secs(20);

fn asm(recs: &[ModuleRecord], seed: u64) -> SimAssembly {
    SimAssembly::new(
        recs,
        AssemblyOptions {
            seed,
            ..AssemblyOptions::default()
        },
    )
    .unwrap()
}

fn node(k: usize) -> NodeId {
    NodeId::new(u8::try_from(k).unwrap()).unwrap()
}

/// The run commissioned exactly `recs`, in chain order, byte for byte.
fn assert_commissioned(run: &Run, m: &Master<127>, recs: &[ModuleRecord]) {
    assert!(!run.hung, "hung: {:?}", run.events);
    assert_eq!(
        run.outcome(),
        Some(&Event::Commissioned {
            count: u8::try_from(recs.len()).unwrap()
        }),
        "{:?}",
        run.events
    );
    for (k, rec) in recs.iter().enumerate() {
        let n = node(k + 1);
        assert_eq!(m.record(n), Some(&encoded(rec)[..]), "node {n:?}");
        assert_eq!(m.serial(n), Some(rec.identity.serial), "node {n:?}");
    }
    assert_eq!(m.record(node(recs.len() + 1)), None);
}

#[test]
fn assemblies_are_commissioned_in_chain_order_with_their_records() {
    for name in ["I", "II", "III"] {
        let recs = lwa4p(name);
        let mut a = asm(&recs, 1);
        let mut m = Master::<127>::new();
        let run = commission(&mut a, &mut m, Config::default(), LIMIT);
        assert_commissioned(&run, &m, &recs);
        let assigned: Vec<u8> = run
            .events
            .iter()
            .filter_map(|(_, e)| match e {
                Event::Assigned { node } => Some(node.get()),
                _ => None,
            })
            .collect();
        let want: Vec<u8> = (1..=u8::try_from(recs.len()).unwrap()).collect();
        assert_eq!(assigned, want, "assembly {name}");
    }
}

#[test]
fn one_upload_at_a_time_gives_the_same_records() {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 2);
    let mut m = Master::<127>::new();
    let cfg = Config {
        concurrent_uploads: 1,
        ..Config::default()
    };
    let run = commission(&mut a, &mut m, cfg, LIMIT);
    assert_commissioned(&run, &m, &recs);
}

#[test]
fn recommissioning_configured_modules_starts_again_from_the_base() {
    let recs = lwa4p("II");
    let mut a = asm(&recs, 3);
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_commissioned(&run, &m, &recs);
    // All modules now have node-IDs; the second run un-configures and addresses them again.
    let t = a.now() + Duration::from_millis(5);
    a.client().advance_until(t);
    let mut m2 = Master::<127>::new();
    let run = commission(&mut a, &mut m2, Config::default(), LIMIT);
    assert_commissioned(&run, &m2, &recs);
}

fn stuck_high(line: usize) -> (Run, Vec<ModuleRecord>) {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 4);
    a.chain_lines()[line].set_stuck(Some(Stuck::High));
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    (run, recs)
}

#[test]
fn chain_line_stuck_high_is_refused_naming_the_position_and_both_serials() {
    for line in [1, 5] {
        let (run, recs) = stuck_high(line);
        assert!(!run.hung);
        match run.outcome() {
            Some(Event::Failed(Error::SeveralEnabled { position, serials })) => {
                assert_eq!(position.get(), 1, "line {line}");
                let mut got = *serials;
                got.sort_unstable();
                let mut want = [recs[0].identity.serial, recs[line].identity.serial];
                want.sort_unstable();
                assert_eq!(got, want, "line {line}");
            }
            other => panic!("line {line}: {other:?}"),
        }
        assert!(
            !run.events
                .iter()
                .any(|(_, e)| matches!(e, Event::Record { .. })),
            "no record is a result after the refusal"
        );
    }
}

#[test]
fn chain_line_stuck_low_ends_the_chain_at_the_gap() {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 5);
    a.chain_lines()[3].set_stuck(Some(Stuck::Low));
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_commissioned(&run, &m, &recs[..3]);
}

#[test]
fn no_module_at_all_is_an_error() {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 6);
    a.chain_lines()[0].set_stuck(Some(Stuck::Low));
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_eq!(run.outcome(), Some(&Event::Failed(Error::NoModules)));
}

#[test]
fn a_module_whose_sdo_answers_are_lost_is_named() {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 7);
    let host = a.client().node();
    {
        let bus = a.client().world().bus().clone();
        let mut bus = bus.borrow_mut();
        let f = bus.faults_mut().node(host);
        f.rx_drop_probability = 1.0;
        f.filter = Some(IdFilter::exact(0x583));
    }
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    match run.outcome() {
        Some(Event::Failed(Error::Sdo {
            node,
            index: 0x1018,
            sub: 4,
            error: ClientError::LocalAbort(_),
        })) => assert_eq!(node.get(), 3),
        other => panic!("{other:?}"),
    }
}

#[test]
fn every_run_ends_within_its_total_bound() {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 8);
    let mut m = Master::<127>::new();
    let cfg = Config {
        total_timeout: Duration::from_millis(10),
        ..Config::default()
    };
    let run = commission(&mut a, &mut m, cfg, LIMIT);
    assert!(
        matches!(run.outcome(), Some(Event::Failed(Error::Timeout { .. }))),
        "{:?}",
        run.outcome()
    );
    assert!(run.end - run.start <= Duration::from_millis(10));
}

#[test]
fn more_modules_than_capacity_is_an_error_naming_it() {
    let recs = lwa4p("I");
    let mut a = asm(&recs, 9);
    let mut m = Master::<4>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_eq!(
        run.outcome(),
        Some(&Event::Failed(Error::TooManyModules { capacity: 4 }))
    );
}

fn lss_frame(r: protocol::wire::lss::LssRequest) -> protocol::wire::CanFrame {
    let mut b = [0u8; 8];
    r.emit(&mut b);
    protocol::wire::CanFrame::new_standard(protocol::cob::LSS_MASTER_TO_SLAVE, &b).unwrap()
}

/// Sends `frames` from the host and lets the bus run `ms` of virtual time.
fn send_and_run(a: &mut SimAssembly, frames: &[protocol::wire::CanFrame], ms: u64) {
    for f in frames {
        a.client().send(f).unwrap();
    }
    let t = a.now() + Duration::from_millis(ms);
    a.client().advance_until(t);
}

/// Gives the module at chain index `k` of a commissioned assembly node-ID `id` (LSS switch
/// selective by its identity, configure node-ID, NMT reset communication of that node).
fn renumber(a: &mut SimAssembly, rec: &ModuleRecord, node: u8, id: u8) {
    use protocol::wire::lss::LssRequest;
    let i = rec.identity;
    let mut frames: Vec<_> = [i.vendor_id, i.product_code, i.revision, i.serial]
        .into_iter()
        .enumerate()
        .map(|(part, value)| {
            lss_frame(LssRequest::SwitchSelective {
                part: part as u8,
                value,
            })
        })
        .collect();
    frames.push(lss_frame(LssRequest::ConfigureNodeId { node_id: id }));
    frames.push(lss_frame(LssRequest::SwitchGlobal {
        configuration: false,
    }));
    send_and_run(a, &frames, 2);
    // Apart: the host's controller sends the NMT frame (0x000) before queued LSS frames.
    let reset = protocol::wire::CanFrame::new_standard(0x000, &[0x82, node]).unwrap();
    send_and_run(a, &[reset], 2);
}

fn power_cycle(a: &mut SimAssembly, k: usize) {
    a.set_power(k, false);
    let t = a.now() + Duration::from_millis(1);
    a.client().advance_until(t);
    a.set_power(k, true);
    let t = a.now() + Duration::from_millis(5);
    a.client().advance_until(t);
}

#[test]
fn modules_that_kept_a_node_id_behind_an_unconfigured_one_are_reached() {
    // Assembly I commissioned; module 5 then has node-ID 20 (e.g. set by another tool) and
    // module 3 power-cycles (it comes back unconfigured). The reset's un-configure reaches
    // modules 1 and 2 only: 4, 20, 6, 7, 8, 9 sit behind the unconfigured module 3, their
    // inputs low. Without the un-configure rounds the chain ended after 4 modules as if that
    // were the arm (node 4 answers the probe of position 4 by chance, nobody that of 5).
    let recs = lwa4p("I");
    let mut a = asm(&recs, 10);
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_commissioned(&run, &m, &recs);
    renumber(&mut a, &recs[4], 5, 20);
    assert_eq!(a.module(4).snapshot().node_id, Some(20));
    power_cycle(&mut a, 2);
    assert_eq!(a.module(2).snapshot().node_id, None);
    assert_eq!(a.module(5).snapshot().node_id, Some(6));
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_commissioned(&run, &m, &recs);
    assert!(
        run.events
            .iter()
            .any(|(_, e)| matches!(e, Event::StaleRound { .. })),
        "{:?}",
        run.events
    );
    for k in 0..recs.len() {
        assert_eq!(
            a.module(k).snapshot().node_id,
            Some(k as u8 + 1),
            "module {k}"
        );
    }
}

#[test]
fn modules_that_kept_a_node_id_behind_a_stuck_low_line_are_named() {
    // Assembly I commissioned, then chain line 4 (into module 5) sticks low: modules 5..9 keep
    // node-IDs 5..9 that no un-configure reaches. Refused, naming position 5 — not a chain
    // of 4, and not 9 modules whose positions nobody checked.
    let recs = lwa4p("I");
    let mut a = asm(&recs, 11);
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_commissioned(&run, &m, &recs);
    a.chain_lines()[4].set_stuck(Some(Stuck::Low));
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert!(!run.hung);
    assert_eq!(
        run.outcome(),
        Some(&Event::Failed(Error::Unreachable {
            position: node(5),
            first: node(5),
            count: 5
        })),
        "{:?}",
        run.events
    );
}

#[test]
fn a_node_that_reboots_during_commissioning_is_named() {
    // Node-IDs stored in flash: a module that power-cycles comes back with its node-ID and
    // boots up a second time. Module 6 does so once node 8 is addressed.
    let recs = lwa4p("I");
    let mut a = SimAssembly::new(
        &recs,
        AssemblyOptions {
            seed: 12,
            node_ids: sim::assembly::NodeIds::Stored,
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let mut m = Master::<127>::new();
    let mut done = false;
    let run = tests::master_pump::run(
        &mut a,
        &mut m,
        LIMIT,
        |m, now| m.commission(now, Config::default()),
        |a, e| {
            if !done && matches!(e, Event::Assigned { node } if node.get() == 8) {
                done = true;
                a.set_power(5, false);
                let t = a.now() + Duration::from_millis(1);
                a.schedule(vec![(
                    t,
                    sim::assembly::ScheduledFault::Power {
                        module: 5,
                        on: true,
                    },
                )]);
            }
        },
    );
    assert!(done, "{:?}", run.events);
    assert_eq!(
        run.outcome(),
        Some(&Event::Failed(Error::NodeReset {
            node: node(6),
            serial: Some(recs[5].identity.serial)
        })),
        "{:?}",
        run.events
    );
}

#[test]
fn configure_writes_the_heartbeat_objects_of_every_node() {
    use protocol::master::Heartbeats;
    let recs = lwa4p("I");
    let mut a = asm(&recs, 13);
    let mut m = Master::<127>::new();
    let run = commission(&mut a, &mut m, Config::default(), LIMIT);
    assert_commissioned(&run, &m, &recs);
    a.client().world().bus().borrow_mut().enable_trace();
    let hb = Heartbeats {
        producer_ms: Some(50),
        consumer: Some((0x7F, 3000)),
    };
    let run = tests::master_pump::run(
        &mut a,
        &mut m,
        LIMIT,
        |m, now| m.configure(now, hb),
        |_, _| {},
    );
    assert_eq!(
        run.outcome(),
        Some(&Event::Configured { count: 9 }),
        "{:?}",
        run.events
    );
    // Every node confirmed both downloads: 0x1017:0 = 50 ms, 0x1016:1 = host 0x7F, 3000 ms.
    let trace = a.client().world().bus().borrow_mut().take_trace();
    for n in 1..=9u16 {
        let req = |data: &[u8]| {
            trace.iter().any(|t| {
                t.frame.cob_id() == Some(0x600 + n) && t.frame.payload()[..data.len()] == *data
            })
        };
        assert!(req(&[0x2B, 0x17, 0x10, 0, 50, 0]), "node {n} 0x1017");
        assert!(
            req(&[0x23, 0x16, 0x10, 1, 0xB8, 0x0B, 0x7F, 0]),
            "node {n} 0x1016:1"
        );
        let confirmations = trace
            .iter()
            .filter(|t| t.frame.cob_id() == Some(0x580 + n) && t.frame.payload()[0] == 0x60)
            .count();
        assert_eq!(confirmations, 2, "node {n}");
    }
    // …and the producers run: within 120 ms every node sends at least two heartbeats.
    let t = a.now() + Duration::from_millis(120);
    a.client().advance_until(t);
    let trace = a.client().world().bus().borrow_mut().take_trace();
    for n in 1..=9u16 {
        let beats = trace
            .iter()
            .filter(|t| t.frame.cob_id() == Some(0x700 + n))
            .count();
        assert!(beats >= 2, "node {n}: {beats} heartbeats");
    }
}

#[test]
fn configure_before_commissioning_is_an_error() {
    let mut m = Master::<4>::new();
    m.configure(
        protocol::time::Instant::ZERO,
        protocol::master::Heartbeats::default(),
    );
    assert_eq!(m.poll_event(), Some(Event::Failed(Error::NotCommissioned)));
    assert!(!m.is_busy());
}

/// Assembly I without chain lines (every enable input reads active).
fn without_chain_lines(seed: u64) -> (SimAssembly, Vec<ModuleRecord>, Vec<u32>) {
    let recs = lwa4p("I");
    let a = asm(&recs, seed);
    for l in a.chain_lines() {
        l.set_stuck(Some(Stuck::High));
    }
    let order = recs.iter().map(|r| r.identity.serial).collect();
    (a, recs, order)
}

fn ordered_cfg() -> Config {
    Config {
        // One Fastscan probe window: the probe, a slave's latency, its answer.
        lss_timeout: Duration::from_millis(5),
        ..Config::default()
    }
}

#[test]
fn without_chain_lines_the_given_order_assigns_the_node_ids() {
    let (mut a, recs, order) = without_chain_lines(14);
    let mut m = Master::<127>::new();
    let run = tests::master_pump::run(
        &mut a,
        &mut m,
        LIMIT,
        |m, now| m.commission_ordered(now, ordered_cfg(), &order),
        |_, _| {},
    );
    assert_commissioned(&run, &m, &recs);
    for k in 0..recs.len() {
        assert_eq!(
            a.module(k).snapshot().node_id,
            Some(k as u8 + 1),
            "module {k}"
        );
    }
    // Reversed order: node-ID k for the k-th serial of the list, whatever the chain.
    let (mut a, recs, mut order) = without_chain_lines(15);
    order.reverse();
    let mut m = Master::<127>::new();
    let run = tests::master_pump::run(
        &mut a,
        &mut m,
        LIMIT,
        |m, now| m.commission_ordered(now, ordered_cfg(), &order),
        |_, _| {},
    );
    let mut rev = recs.clone();
    rev.reverse();
    assert_commissioned(&run, &m, &rev);
    assert_eq!(a.module(0).snapshot().node_id, Some(9));
}

#[test]
fn without_chain_lines_a_module_of_the_order_missing_is_named() {
    let (mut a, _, mut order) = without_chain_lines(16);
    order.insert(3, 4242);
    let mut m = Master::<127>::new();
    let run = tests::master_pump::run(
        &mut a,
        &mut m,
        LIMIT,
        |m, now| m.commission_ordered(now, ordered_cfg(), &order),
        |_, _| {},
    );
    assert_eq!(
        run.outcome(),
        Some(&Event::Failed(Error::MissingSerial {
            serial: 4242,
            position: node(4)
        })),
        "{:?}",
        run.events
    );
}

#[test]
fn without_chain_lines_a_module_not_in_the_order_is_named() {
    let (mut a, recs, order) = without_chain_lines(17);
    let mut m = Master::<127>::new();
    let run = tests::master_pump::run(
        &mut a,
        &mut m,
        LIMIT,
        |m, now| m.commission_ordered(now, ordered_cfg(), &order[..8]),
        |_, _| {},
    );
    assert_eq!(
        run.outcome(),
        Some(&Event::Failed(Error::NotInOrder {
            serial: recs[8].identity.serial
        })),
        "{:?}",
        run.events
    );
}
