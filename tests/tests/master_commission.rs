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
