//! The 9 modules of LWA-4P assembly I on the simulated bus: boot, chain-order LSS addressing over
//! the daisy-chain lines, and each record served by segmented and by block SDO upload,
//! byte-identical to `protocol::record::encode` of the characterization record.

mod sim_common;

use protocol::lss::ChainEvent;
use protocol::nmt::NmtState;
use protocol::sdo::client::Mode;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};
use sim_common::*;

#[test]
fn assembly_i_addresses_in_chain_order_and_serves_records() {
    let seed = seed(0x5EED_0001);
    let _g = SeedGuard(
        seed,
        "assembly_i_addresses_in_chain_order_and_serves_records",
    );
    let records = lwa4p("I");
    assert_eq!(records.len(), 9);
    let mut asm = seeded_assembly(&records, seed);
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    // Booted, unconfigured: nobody has a node-ID, so nothing was sent; only module 1's chain
    // input is asserted.
    assert!(seen.frames.is_empty(), "{:?}", seen.frames);
    for k in 0..9 {
        let s = asm.module(k).snapshot();
        assert!(
            s.powered && s.boots == 1 && s.node_id.is_none(),
            "module {k}: {s:?}"
        );
        assert_eq!(asm.chain_lines()[k].level(), k == 0, "chain line {k}");
    }

    let (assigned, end) = assign_chain(&mut asm, &mut seen);
    assert_eq!(end, ChainEvent::Finished { count: 9 });
    for (k, (node, addr)) in assigned.iter().enumerate() {
        assert_eq!(usize::from(node.get()), k + 1);
        assert_eq!(
            addr.serial,
            records[k].identity.serial,
            "position {}",
            k + 1
        );
        assert_eq!(addr.vendor, records[k].identity.vendor_id);
        assert_eq!(addr.product, records[k].identity.product_code);
        assert_eq!(addr.revision, records[k].identity.revision);
        let s = asm.module(k).snapshot();
        assert_eq!(s.node_id, Some(k as u8 + 1));
        assert_eq!(s.nmt, NmtState::PreOperational);
    }
    // Every line is now driven: module k enabled module k + 1; the last output reaches the end.
    assert!(asm.chain_lines().iter().all(|l| l.level()));
    // Boot-up messages came in chain order.
    assert_eq!(seen.bootups(), (1..=9).collect::<Vec<u8>>());
    assert!(
        seen.emcys().is_empty(),
        "no module reported an error: {:?}",
        seen.emcys()
    );

    for (k, rec) in records.iter().enumerate() {
        let node = k as u8 + 1;
        let want = encoded(rec);
        let seg = upload(&mut asm, node, 0x2000, 0, Mode::Segmented, &mut seen).unwrap();
        assert_eq!(seg, want, "segmented upload of node {node}");
        let blk = upload(&mut asm, node, 0x2000, 0, Mode::Block, &mut seen).unwrap();
        assert_eq!(blk, want, "block upload of node {node}");
        assert_eq!(
            seen.fallbacks, 0,
            "the block upload really was a block upload"
        );
        assert_eq!(seen.retries, 0);
        // 0x1018 from the record; 0x2001 = the record's CRC trailer; 0x2002 its version byte.
        let id = &rec.identity;
        for (sub, v) in [
            (1, id.vendor_id),
            (2, id.product_code),
            (3, id.revision),
            (4, id.serial),
        ] {
            assert_eq!(read_u32(&mut asm, node, 0x1018, sub, &mut seen).unwrap(), v);
        }
        let crc = u32::from_le_bytes(want[want.len() - 4..].try_into().unwrap());
        assert_eq!(read_u32(&mut asm, node, 0x2001, 0, &mut seen).unwrap(), crc);
        assert_eq!(
            read_u32(&mut asm, node, 0x2002, 0, &mut seen).unwrap(),
            u32::from(want[0])
        );
        let name = upload(&mut asm, node, 0x1008, 0, Mode::Segmented, &mut seen).unwrap();
        assert_eq!(name, rec.name.as_bytes());
        // Module status 0x2004: record valid (code 0); torque refused only for link modules.
        let st = read_u32(&mut asm, node, 0x2004, 0, &mut seen).unwrap();
        assert_eq!(st & 0xF, 0, "node {node} status {st:#x}");
        assert_eq!(
            st & firmware::od::status::TORQUE_REFUSED != 0,
            rec.joint().is_none()
        );
    }
}

#[test]
fn stored_node_ids_boot_without_lss_and_the_same_seed_gives_the_same_trace() {
    let run = |seed: u64| {
        let records = lwa4p("I");
        let mut asm = SimAssembly::new(
            &records,
            AssemblyOptions {
                seed,
                node_ids: NodeIds::Stored,
                ..AssemblyOptions::default()
            },
        )
        .unwrap();
        let mut seen = Seen::default();
        run_for(&mut asm, Duration::from_millis(5), &mut seen);
        let blk = upload(&mut asm, 9, 0x2000, 0, Mode::Block, &mut seen).unwrap();
        assert_eq!(blk, encoded(&records[8]));
        (seen.bootups(), seen.frames, asm.now())
    };
    let seed = seed(7);
    let _g = SeedGuard(seed, "stored_node_ids_boot_without_lss");
    let (boot, frames, t) = run(seed);
    // All 9 boot at once; arbitration orders equal-time boot-ups by identifier.
    assert_eq!(boot, (1..=9).collect::<Vec<u8>>());
    let (_, frames2, t2) = run(seed);
    assert_eq!(frames, frames2);
    assert_eq!(t, t2);
}

/// After chain addressing, LSS "store configuration" (all modules in configuration state) makes
/// every module store its node-ID; a power-cycled module then boots straight back as that node.
#[test]
fn lss_store_keeps_the_node_id_across_a_power_cycle() {
    use protocol::wire::CanFrame;
    use protocol::wire::lss::{LssRequest, LssResponse};
    let seed = seed(0x570E);
    let _g = SeedGuard(seed, "lss_store_keeps_the_node_id");
    let records = lwa4p("III");
    let mut asm = seeded_assembly(&records, seed);
    let mut seen = Seen::default();
    let (a, _) = assign_chain(&mut asm, &mut seen);
    assert_eq!(a.len(), 5);
    let send = |asm: &mut SimAssembly, r: LssRequest| {
        let mut b = [0u8; 8];
        r.emit(&mut b);
        asm.client()
            .send(&CanFrame::new_standard(0x7E5, &b).unwrap())
            .unwrap();
    };
    send(
        &mut asm,
        LssRequest::SwitchGlobal {
            configuration: true,
        },
    );
    send(&mut asm, LssRequest::StoreConfiguration);
    seen.frames.clear();
    run_for(&mut asm, Duration::from_millis(20), &mut seen);
    let confirms = seen
        .frames
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0x7E4))
        .map(|(_, f)| LssResponse::parse(f.payload()))
        .collect::<Vec<_>>();
    assert_eq!(confirms.len(), 5, "{confirms:?}");
    assert!(confirms.iter().all(|c| *c
        == LssResponse::Confirm {
            cs: 0x17,
            error: 0,
            spec: 0
        }));
    send(
        &mut asm,
        LssRequest::SwitchGlobal {
            configuration: false,
        },
    );
    run_for(&mut asm, Duration::from_millis(2), &mut seen);
    asm.set_power(3, false);
    run_for(&mut asm, Duration::from_millis(1), &mut seen);
    seen.frames.clear();
    asm.set_power(3, true);
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    assert_eq!(seen.bootups(), vec![4]);
    assert_eq!(asm.module(3).snapshot().node_id, Some(4));
    let r = upload(&mut asm, 4, 0x2000, 0, Mode::Block, &mut seen).unwrap();
    assert_eq!(r, encoded(&records[3]));
}

/// 0x1017 producer heartbeat: after writing 10 ms, node 2 sends `0x702 [7F]` (pre-operational)
/// every 10 ms, and `[05]` after NMT start.
#[test]
fn producer_heartbeat_follows_0x1017_and_the_nmt_state() {
    use protocol::wire::CanFrame;
    let seed = seed(0x4B);
    let _g = SeedGuard(seed, "producer_heartbeat");
    let records = lwa4p("III");
    let mut asm = SimAssembly::new(
        &records,
        AssemblyOptions {
            seed,
            node_ids: NodeIds::Stored,
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    download(
        &mut asm,
        2,
        0x1017,
        0,
        &10u16.to_le_bytes(),
        Mode::Segmented,
        &mut seen,
    )
    .unwrap();
    seen.frames.clear();
    run_for(&mut asm, Duration::from_millis(55), &mut seen);
    let hb: Vec<_> = seen
        .frames
        .iter()
        .filter(|(_, f)| f.cob_id() == Some(0x702))
        .collect();
    assert_eq!(hb.len(), 5, "{hb:?}");
    assert!(hb.iter().all(|(_, f)| f.payload() == [0x7F]));
    for w in hb.windows(2) {
        let dt = w[1].0.as_micros() - w[0].0.as_micros();
        assert!((9_900..=10_100).contains(&dt), "period {dt} us");
    }
    assert!(
        seen.frames.iter().all(|(_, f)| f.cob_id() == Some(0x702)),
        "only node 2 produces"
    );
    asm.client()
        .send(&CanFrame::new_standard(0x000, &[0x01, 2]).unwrap())
        .unwrap();
    seen.frames.clear();
    run_for(&mut asm, Duration::from_millis(25), &mut seen);
    let last = seen
        .frames
        .iter()
        .rev()
        .find(|(_, f)| f.cob_id() == Some(0x702))
        .unwrap();
    assert_eq!(last.1.payload(), [0x05]);
}
