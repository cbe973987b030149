//! Commissioning the simulated LWA-4P assemblies end to end: addressing order, records, model.

mod sim_common;

use host::commission::{CommissionOptions, commission};
use host::model::{Model, SynthesisOptions};
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim_common::lwa4p;

#[test]
fn assembly_i_is_commissioned_in_chain_order_with_the_files_model() {
    let recs = lwa4p("I");
    let mut asm = SimAssembly::new(&recs, AssemblyOptions::default()).unwrap();
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    eprintln!("{}", host::commission::report::text(&c));
    let serials: Vec<u32> = c.modules.iter().map(|m| m.serial).collect();
    let expected: Vec<u32> = recs.iter().map(|r| r.identity.serial).collect();
    assert_eq!(serials, expected);
    let nodes: Vec<u8> = c.modules.iter().map(|m| m.node_id).collect();
    assert_eq!(nodes, (1..=recs.len() as u8).collect::<Vec<_>>());
    assert_eq!(c.records, recs);
    // The model from the bus equals the model synthesized from the characterization file.
    let direct = Model::from_records(&recs, &SynthesisOptions::default()).unwrap();
    assert_eq!(
        serde_json::to_value(host::model::json::ModelJson::new("I", &c.model)).unwrap(),
        serde_json::to_value(host::model::json::ModelJson::new("I", &direct)).unwrap()
    );
    // Every module got its node-ID (as its firmware sees it).
    for k in 0..recs.len() {
        assert_eq!(asm.module(k).snapshot().node_id, Some(k as u8 + 1));
    }
}

#[test]
fn fastscan_without_chain_lines_uses_the_given_order() {
    let recs = lwa4p("I");
    let mut asm = SimAssembly::new(&recs, AssemblyOptions::default()).unwrap();
    // No chain lines: every enable input reads active.
    for l in asm.chain_lines() {
        l.set_stuck(Some(sim::gpio::Stuck::High));
    }
    let order: Vec<u32> = recs.iter().map(|r| r.identity.serial).collect();
    let opts = CommissionOptions {
        addressing: host::commission::Addressing::Ordered(order.clone()),
        ..CommissionOptions::virtual_time()
    };
    let c = commission(&mut asm, &opts).unwrap();
    assert_eq!(
        c.modules.iter().map(|m| m.serial).collect::<Vec<_>>(),
        order
    );
    for k in 0..recs.len() {
        assert_eq!(asm.module(k).snapshot().node_id, Some(k as u8 + 1));
    }
    // A serial missing from the order is refused, naming it.
    let mut asm = SimAssembly::new(&recs, AssemblyOptions::default()).unwrap();
    for l in asm.chain_lines() {
        l.set_stuck(Some(sim::gpio::Stuck::High));
    }
    let opts = CommissionOptions {
        addressing: host::commission::Addressing::Ordered(order[..8].to_vec()),
        ..CommissionOptions::virtual_time()
    };
    let e = commission(&mut asm, &opts).unwrap_err();
    assert!(e.to_string().contains("serial 1009"), "{e}");
}

#[test]
fn stored_node_ids_and_a_second_run_are_relearned_in_chain_order() {
    let recs = lwa4p("II");
    let mut asm = SimAssembly::new(
        &recs,
        AssemblyOptions {
            node_ids: sim::assembly::NodeIds::Stored,
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let opts = CommissionOptions::virtual_time();
    let a = commission(&mut asm, &opts).unwrap();
    let b = commission(&mut asm, &opts).unwrap();
    let expected: Vec<u32> = recs.iter().map(|r| r.identity.serial).collect();
    assert_eq!(
        a.modules.iter().map(|m| m.serial).collect::<Vec<_>>(),
        expected
    );
    assert_eq!(
        b.modules.iter().map(|m| m.serial).collect::<Vec<_>>(),
        expected
    );
    assert_eq!(a.records, recs);
}

#[test]
fn every_assembly_of_the_file_commissions_with_its_own_model() {
    for name in ["I", "II", "III"] {
        let recs = lwa4p(name);
        let mut asm = SimAssembly::new(&recs, AssemblyOptions::default()).unwrap();
        let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
        assert_eq!(c.records, recs, "assembly {name}");
        assert_eq!(
            c.model.dof(),
            recs.iter().filter(|r| r.joint().is_some()).count()
        );
        let j =
            serde_json::to_value(host::commission::report::CommissionJson::new(name, &c)).unwrap();
        let keys: Vec<&str> = j.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys.len(), 3);
        for k in ["node_id", "serial", "name", "kind", "record_version"] {
            assert!(j["modules"][0].get(k).is_some(), "{k}");
        }
        assert_eq!(j["modules"].as_array().unwrap().len(), recs.len());
        assert!(j["timing"]["phases"]["upload"].as_f64().unwrap() > 0.0);
    }
}
