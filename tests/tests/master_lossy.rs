//! `protocol::master::Master` over a lossy link to the real firmware (simulated bus, seeded
//! faults: frames dropped at the host and at the modules, duplicated by the modules):
//! commissioning either completes with the right records in chain order, or ends with a typed
//! error — never a wrong order, never a hang (bounded virtual time).

mod sim_common;

use proptest::prelude::*;
use protocol::cob::NodeId;
use protocol::master::{Config, Event, Master};
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim_common::{encoded, lwa4p};
use tests::master_pump::commission;

proptest! {
    #![proptest_config(ProptestConfig { cases: 48, ..ProptestConfig::default() })]

    #[test]
    fn lossy_link_completes_in_order_or_fails_typed(
        seed in any::<u64>(),
        host_drop in 0.0f64..0.04,
        module_drop in 0.0f64..0.04,
        duplicate in 0.0f64..0.04,
    ) {
        let recs = lwa4p("II");
        let mut asm = SimAssembly::new(&recs, AssemblyOptions { seed, ..AssemblyOptions::default() }).unwrap();
        {
            let modules: Vec<_> = (0..recs.len()).map(|k| asm.module(k).port.node()).collect();
            let host = asm.client_ref().node();
            let bus = asm.client().world().bus().clone();
            let mut bus = bus.borrow_mut();
            bus.faults_mut().node(host).rx_drop_probability = host_drop;
            for h in modules {
                let f = bus.faults_mut().node(h);
                f.rx_drop_probability = module_drop;
                f.tx_duplicate_probability = duplicate;
            }
        }
        // Half the cases with the short confirmation window after the bus fell quiet
        // (`Config::lss_quiet`, as the host uses on the simulated bus).
        let cfg = if seed % 2 == 0 {
            Config::default()
        } else {
            Config { lss_quiet: Duration::from_millis(1), ..Config::default() }
        };
        let mut m = Master::<127>::new();
        let run = commission(&mut asm, &mut m, cfg, Duration::from_secs(60));
        prop_assert!(!run.hung, "hung: {:?}", run.events);
        prop_assert!(run.end - run.start <= cfg.total_timeout);
        match run.outcome() {
            Some(Event::Commissioned { count }) => {
                let count = usize::from(*count);
                // A prefix of the chain at most (the master cannot know how many modules there
                // are — a configure node-ID lost at every attempt ends the chain; the host
                // compares with what it expects) — in order, byte for byte, and what the
                // modules themselves hold: modules 1..=count have node-IDs 1..=count, the
                // others none.
                prop_assert!(count <= recs.len());
                for (k, rec) in recs.iter().take(count).enumerate() {
                    let node = NodeId::new(u8::try_from(k + 1).unwrap()).unwrap();
                    prop_assert_eq!(m.record(node), Some(&encoded(rec)[..]), "node {}", k + 1);
                }
                for k in 0..recs.len() {
                    let want = (k < count).then(|| u8::try_from(k + 1).unwrap());
                    prop_assert_eq!(asm.module(k).snapshot().node_id, want, "module {}", k + 1);
                }
            }
            Some(Event::Failed(_)) => {}
            other => prop_assert!(false, "no final event: {:?}", other),
        }
    }
}
