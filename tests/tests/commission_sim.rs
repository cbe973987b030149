//! Commissioning the simulated LWA-4P assemblies end to end: addressing order, records, model.

mod sim_common;

use modrob_canopen::commission::{CommissionOptions, commission};
use modrob_lab::sim_bus::SimBus;
use modrob_model::{Model, SynthesisOptions};
use protocol::wire::lss::LssAddress;
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim_common::lwa4p;

#[test]
fn assembly_i_is_commissioned_in_chain_order_with_the_files_model() {
    let recs = lwa4p("I");
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    eprintln!("{}", modrob_canopen::commission::report::text(&c));
    let serials: Vec<u32> = c.modules.iter().map(|m| m.serial).collect();
    let expected: Vec<u32> = recs.iter().map(|r| r.identity.serial).collect();
    assert_eq!(serials, expected);
    let nodes: Vec<u8> = c.modules.iter().map(|m| m.node_id).collect();
    assert_eq!(nodes, (1..=recs.len() as u8).collect::<Vec<_>>());
    assert_eq!(c.records, recs);
    // The model from the bus equals the model synthesized from the characterization file.
    let direct = Model::from_records(&recs, &SynthesisOptions::default()).unwrap();
    assert_eq!(
        serde_json::to_value(modrob_model::json::ModelJson::new("I", &c.model)).unwrap(),
        serde_json::to_value(modrob_model::json::ModelJson::new("I", &direct)).unwrap()
    );
    // Every module got its node-ID (as its firmware sees it).
    for k in 0..recs.len() {
        assert_eq!(asm.module(k).snapshot().node_id, Some(k as u8 + 1));
    }
}

#[test]
fn fastscan_without_chain_lines_uses_the_given_order() {
    let recs = lwa4p("I");
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    // No chain lines: every enable input reads active.
    for l in asm.chain_lines() {
        l.set_stuck(Some(sim::gpio::Stuck::High));
    }
    let order: Vec<u32> = recs.iter().map(|r| r.identity.serial).collect();
    let opts = CommissionOptions {
        addressing: modrob_canopen::commission::Addressing::Ordered(order.clone()),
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
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    for l in asm.chain_lines() {
        l.set_stuck(Some(sim::gpio::Stuck::High));
    }
    let opts = CommissionOptions {
        addressing: modrob_canopen::commission::Addressing::Ordered(order[..8].to_vec()),
        ..CommissionOptions::virtual_time()
    };
    let e = commission(&mut asm, &opts).unwrap_err();
    assert!(e.to_string().contains("serial 1009"), "{e}");
}

#[test]
fn stored_node_ids_and_a_second_run_are_relearned_in_chain_order() {
    let recs = lwa4p("II");
    let mut asm = SimBus(
        SimAssembly::new(
            &recs,
            AssemblyOptions {
                node_ids: sim::assembly::NodeIds::Stored,
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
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
        let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
        let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
        assert_eq!(c.records, recs, "assembly {name}");
        assert_eq!(
            c.model.dof(),
            recs.iter().filter(|r| r.joint().is_some()).count()
        );
        let j = serde_json::to_value(modrob_canopen::commission::report::CommissionJson::new(
            name, &c,
        ))
        .unwrap();
        let keys: Vec<&str> = j.as_object().unwrap().keys().map(String::as_str).collect();
        assert_eq!(keys.len(), 3);
        for k in ["node_id", "serial", "name", "kind", "record_version"] {
            assert!(j["modules"][0].get(k).is_some(), "{k}");
        }
        assert_eq!(j["modules"].as_array().unwrap().len(), recs.len());
        assert!(j["timing"]["phases"]["upload"].as_f64().unwrap() > 0.0);
    }
}

fn lss_frame(r: protocol::wire::lss::LssRequest) -> protocol::wire::CanFrame {
    let mut b = [0u8; 8];
    r.emit(&mut b);
    protocol::wire::CanFrame::new_standard(protocol::cob::LSS_MASTER_TO_SLAVE, &b).unwrap()
}

fn run_for(asm: &mut SimBus<SimAssembly>, d: protocol::time::Duration) {
    use modrob_canopen::bus::CanBus;
    let until = asm.now() + d;
    while CanBus::recv(asm, until).unwrap().is_some() {}
}

#[test]
fn global_unconfigure_reaches_every_module_although_the_chain_drops() {
    // Firmware (issue 6): a module in LSS configuration state stays reachable for LSS until it
    // leaves that state, so the switch to waiting of a global un-configure reaches module k+1
    // even though module k dropped its enable output in the same instant on the same frame.
    use modrob_canopen::bus::CanBus;
    use protocol::wire::lss::LssRequest;
    let recs = lwa4p("I");
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    for r in [
        LssRequest::SwitchGlobal {
            configuration: true,
        },
        LssRequest::ConfigureNodeId { node_id: 0xFF },
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    ] {
        CanBus::send(&mut asm, &lss_frame(r)).unwrap();
    }
    run_for(&mut asm, protocol::time::Duration::from_millis(5));
    for k in 0..recs.len() {
        assert_eq!(asm.module(k).snapshot().node_id, None, "module {k}");
        assert!(
            !asm.chain_lines()[k + 1].driven(),
            "enable output of module {k}"
        );
    }
    // …and the chain is learned from the base again.
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    assert_eq!(c.records, recs);
}

#[test]
fn nmt_reset_communication_applies_the_pending_node_id() {
    // CiA 305: a node-ID configured while a node already has one is pending; NMT reset
    // communication makes it active (the node boots up with it).
    use modrob_canopen::bus::CanBus;
    use protocol::wire::lss::LssRequest;
    let recs = lwa4p("I");
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    let m = &c.modules[2];
    let parts = [m.vendor_id, m.product_code, m.revision, m.serial];
    for (part, value) in parts.into_iter().enumerate() {
        let part = part as u8;
        CanBus::send(
            &mut asm,
            &lss_frame(LssRequest::SwitchSelective { part, value }),
        )
        .unwrap();
    }
    CanBus::send(
        &mut asm,
        &lss_frame(LssRequest::ConfigureNodeId { node_id: 42 }),
    )
    .unwrap();
    CanBus::send(
        &mut asm,
        &lss_frame(LssRequest::SwitchGlobal {
            configuration: false,
        }),
    )
    .unwrap();
    run_for(&mut asm, protocol::time::Duration::from_millis(2));
    // Still node 3 until the reset.
    assert_eq!(asm.module(2).snapshot().node_id, Some(3));
    let reset = protocol::wire::CanFrame::new_standard(protocol::cob::NMT, &[0x82, 3]).unwrap();
    CanBus::send(&mut asm, &reset).unwrap();
    let until = asm.now() + protocol::time::Duration::from_millis(2);
    let mut boot = None;
    while let Some(f) = CanBus::recv(&mut asm, until).unwrap() {
        if f.payload() == [0] && f.cob_id().is_some_and(|id| (0x701..=0x77F).contains(&id)) {
            boot = f.cob_id();
        }
    }
    assert_eq!(boot, Some(0x700 + 42));
    assert_eq!(asm.module(2).snapshot().node_id, Some(42));
    // The other modules keep theirs.
    assert_eq!(asm.module(3).snapshot().node_id, Some(4));
}

/// `--known FILE[#ASSEMBLY]` only orders the guesses: every arm of the file is found exactly,
/// whatever the knowledge (none, the catalogue, the right or a wrong intended assembly), and a
/// wrong intended assembly is reported position by position.
#[test]
fn known_modules_and_intended_order_never_change_what_is_found() {
    let file = tests::lwa4p_path().display().to_string();
    let specs = [
        None,
        Some(file.clone()),
        Some(format!("{file}#I")),
        Some(format!("{file}#II")),
        Some(format!("{file}#III")),
    ];
    for actual in ["I", "II", "III"] {
        let recs = lwa4p(actual);
        for spec in &specs {
            let mut o = CommissionOptions::virtual_time();
            let known = match spec {
                Some(s) => modrob::cli::commission::load_known(s).unwrap(),
                None => modrob::cli::commission::Known::default(),
            };
            known.apply(&mut o);
            let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
            let c = commission(&mut asm, &o).unwrap();
            assert_eq!(c.records, recs, "arm {actual}, --known {spec:?}");
            let diff = known.differences(&c);
            let intended = spec
                .as_ref()
                .and_then(|s| s.rsplit_once('#'))
                .map(|(_, a)| a);
            match intended {
                Some(a) if a == actual => assert!(diff.is_empty(), "{diff:?}"),
                Some(a) => {
                    // The first position where the two assemblies differ is named.
                    let want = lwa4p(a);
                    let k = (0..recs.len().max(want.len()))
                        .find(|&k| {
                            recs.get(k).map(|r| r.identity.serial)
                                != want.get(k).map(|r| r.identity.serial)
                        })
                        .unwrap();
                    assert!(
                        diff[0].contains(&format!("node {}", k + 1))
                            || diff[0].contains(&format!("position {}", k + 1)),
                        "arm {actual} vs {a}: {diff:?}"
                    );
                }
                None => assert!(diff.is_empty()),
            }
        }
    }
}

/// Modules the catalogue does not list, and a catalogue whose serial is ambiguous for the base
/// (two known modules share it), are read from the bus like without a catalogue.
#[test]
fn modules_outside_the_catalogue_are_found() {
    let mut recs = lwa4p("I");
    recs[0].identity.serial = 4242; // the base: not in the file
    recs[4].identity.serial = 77; // a joint further out: not in the file
    let mut o = CommissionOptions::virtual_time();
    modrob::cli::commission::load_known(&tests::lwa4p_path().display().to_string())
        .unwrap()
        .apply(&mut o);
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    let c = commission(&mut asm, &o).unwrap();
    assert_eq!(c.records, recs);

    let recs = lwa4p("I");
    let base = recs[0].identity;
    let mut o = CommissionOptions::virtual_time();
    o.lss.known = vec![
        LssAddress::from_parts([base.vendor_id, base.product_code + 7, 1, base.serial]),
        LssAddress::from_parts([base.vendor_id, base.product_code, 1, base.serial]),
    ];
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    let c = commission(&mut asm, &o).unwrap();
    assert_eq!(c.records, recs);
    // A wrong unique entry: the selective switch is not answered, Fastscan takes over.
    o.lss.known = vec![LssAddress::from_parts([
        base.vendor_id,
        base.product_code,
        base.revision + 1,
        base.serial,
    ])];
    let mut asm = SimBus(SimAssembly::new(&recs, AssemblyOptions::default()).unwrap());
    let c = commission(&mut asm, &o).unwrap();
    assert_eq!(c.records, recs);
}

/// Seeded random arms — 1 to 8 of the file's joints and links in random chain order, the end
/// effector last or not, some with a serial or product code the catalogue does not know — are commissioned with the same outcome
/// whatever the host knows: nothing, the catalogue, the catalogue with a wrong intended order,
/// or the exact order. Knowledge only reorders guesses; what is found never depends on it.
#[test]
fn random_arms_are_found_the_same_whatever_the_host_knows() {
    let base = sim_common::seed(0xC0DE_0006);
    let all = lwa4p("I");
    let catalogue =
        modrob::cli::commission::load_known(&tests::lwa4p_path().display().to_string()).unwrap();
    let address = |r: &protocol::record::ModuleRecord| LssAddress::from(r.identity);
    for run in 0..24u64 {
        let seed = base.wrapping_add(run);
        let _g = sim_common::SeedGuard(
            seed,
            "random_arms_are_found_the_same_whatever_the_host_knows",
        );
        let mut rng = sim::rng::SimRng::new(seed);
        // Joints and links in random order (at least one joint), the end effector last or not.
        let (ee, mut pool): (Vec<_>, Vec<_>) = all
            .iter()
            .cloned()
            .partition(|r| r.kind() == protocol::record::ModuleKind::EndEffector);
        let n = 1 + rng.below(pool.len() as u64) as usize;
        let mut recs = Vec::with_capacity(n + 1);
        for _ in 0..n {
            recs.push(pool.remove(rng.below(pool.len() as u64) as usize));
        }
        if !recs.iter().any(|r| r.joint().is_some()) {
            recs[0] = all[0].clone();
        }
        if rng.chance(0.5) {
            recs.extend(ee);
        }
        for (k, r) in recs.iter_mut().enumerate() {
            if rng.chance(0.25) {
                r.identity.serial = 5000 + 16 * k as u32 + rng.below(16) as u32;
            }
            if rng.chance(0.15) {
                r.identity.product_code = 0x40 + rng.below(3) as u32;
            }
        }
        let mut wrong: Vec<LssAddress> = catalogue.modules.clone();
        for i in (1..wrong.len()).rev() {
            wrong.swap(i, rng.below(i as u64 + 1) as usize);
        }
        let knowledge: [(&str, Vec<LssAddress>, Vec<LssAddress>); 4] = [
            ("nothing", Vec::new(), Vec::new()),
            ("catalogue", catalogue.modules.clone(), Vec::new()),
            ("wrong order", catalogue.modules.clone(), wrong),
            (
                "exact order",
                Vec::new(),
                recs.iter().map(address).collect(),
            ),
        ];
        let mut outcomes = Vec::new();
        for (what, known, expected) in knowledge {
            let mut o = CommissionOptions::virtual_time();
            o.lss.known = known;
            o.lss.expected = expected;
            let mut asm = SimBus(
                SimAssembly::new(
                    &recs,
                    AssemblyOptions {
                        seed,
                        ..AssemblyOptions::default()
                    },
                )
                .unwrap(),
            );
            let outcome = commission(&mut asm, &o)
                .map(|c| c.records)
                .map_err(|e| e.to_string());
            if let Ok(found) = &outcome {
                assert_eq!(found, &recs, "seed {seed}, knowing {what}");
            }
            outcomes.push((what, outcome));
        }
        // Without knowledge: found iff the records make a model.
        let model = Model::from_records(&recs, &SynthesisOptions::default());
        assert_eq!(
            outcomes[0].1.is_ok(),
            model.is_ok(),
            "seed {seed}: {:?} vs {:?}",
            outcomes[0].1,
            model.err()
        );
        for (what, o) in &outcomes[1..] {
            assert_eq!(o, &outcomes[0].1, "seed {seed}, knowing {what}");
        }
    }
}
