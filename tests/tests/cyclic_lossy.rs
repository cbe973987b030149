//! The cyclic master (`modrob_canopen::cyclic`, the pump of `protocol::master::cyclic`) over a
//! lossy link to the real firmware (simulated bus, seeded faults from the moment the cycle
//! runs: frames dropped at the host and at the modules, duplicated by the modules): each cycle
//! either reports a joint's TPDO as missing (stale, counted) or delivers that joint's own
//! position — never another joint's value; a run that cannot go on ends with a typed error
//! naming a node.

#![allow(clippy::needless_range_loop)]

mod sim_common;

use modrob_canopen::commission::{CommissionOptions, commission};
use modrob_canopen::cyclic::{CyclicError, CyclicOptions, configure};
use modrob_lab::sim_bus::SimBus;
use modrob_model::Workspace;
use proptest::prelude::*;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::lwa4p;

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, ..ProptestConfig::default() })]

    #[test]
    fn lossy_link_reports_the_miss_or_delivers_the_right_joint(
        seed in any::<u64>(),
        host_drop in 0.0f64..0.05,
        module_drop in 0.0f64..0.05,
        duplicate in 0.0f64..0.05,
    ) {
        let recs = lwa4p("III");
        let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions {
            seed,
            plant: Some(PlantConfig::nominal(&recs)),
            ..AssemblyOptions::default()
        }).unwrap());
        // Joint positions far apart (≥ 0.4 rad): a value of the wrong joint cannot pass.
        let q0 = [0.4, -0.7, 1.1, -0.3];
        asm.plant().unwrap().borrow_mut().set_state(&q0, &[0.0; 4]).unwrap();
        let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
        let mut m = configure(&mut asm, &c, &CyclicOptions::virtual_time(500.0)).unwrap();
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
        let mut s = m.sample_buffer();
        let mut ws = Workspace::new(&c.model);
        let mut g = vec![0.0; 4];
        modrob_model::gravity(&c.model, &mut ws, &q0, &mut g);
        let mut fresh = 0u64;
        for k in 0..150 {
            let missed0 = m.stats().missed_tpdos;
            match m.cycle(&mut asm, &g, &mut s) {
                Ok(()) => {}
                Err(e) => {
                    // Too many misses in a row, or a module that faulted (its torque RPDOs
                    // lost past its deadline): typed, naming the node.
                    prop_assert!(
                        matches!(e, CyclicError::MissedTpdos { .. } | CyclicError::Emcy { .. }),
                        "cycle {}: {}", k, e
                    );
                    prop_assert!(e.to_string().contains("node "), "{}", e);
                    break;
                }
            }
            let stale = s.stale.iter().filter(|x| **x).count() as u64;
            prop_assert_eq!(m.stats().missed_tpdos - missed0, stale, "cycle {}: misses reported", k);
            for j in 0..4 {
                if !s.stale[j] {
                    fresh += 1;
                    prop_assert!(
                        (s.q[j] - q0[j]).abs() < 0.1,
                        "cycle {}: joint {} reads {} rad, its position is near {}", k, j, s.q[j], q0[j]
                    );
                }
            }
            let q = s.q.clone();
            modrob_model::gravity(&c.model, &mut ws, &q, &mut g);
        }
        prop_assert!(fresh > 0);
    }
}
