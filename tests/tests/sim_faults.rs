//! Faults on the simulated LWA-4P bus, each with its documented behaviour, reproducible from the
//! printed seed (`MODROB_SEED=N cargo test -p tests --test sim_faults`).

mod sim_common;

use firmware::od::{self as fod, status};
use protocol::cob::NodeId;
use protocol::emcy;
use protocol::lss::ChainEvent;
use protocol::record::ModuleRecord;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, ClientError, ClientEvent, Mode, SdoClient};
use protocol::time::Duration;
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, FlashImage, NodeIds, SimAssembly};
use sim::flash::CutMode;
use sim::gpio::Stuck;
use sim_common::*;

fn stored(records: &[ModuleRecord], seed: u64) -> SimAssembly {
    SimAssembly::new(
        records,
        AssemblyOptions {
            seed,
            node_ids: NodeIds::Stored,
            ..AssemblyOptions::default()
        },
    )
    .unwrap()
}

/// Power-cycling module 5 in the middle of a block upload: the host's transfer times out (the
/// module cannot send an abort without power) after the client's retries, the module reboots
/// with its stored node-ID, sends its boot-up, and serves its record again byte-identically.
#[test]
fn power_cycle_mid_transfer_times_out_cleanly_and_the_module_answers_again() {
    let seed = seed(0xC1C1E);
    let _g = SeedGuard(seed, "power_cycle_mid_transfer");
    let records = lwa4p("I");
    let mut asm = stored(&records, seed);
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let node = 5u8;
    let k = usize::from(node - 1);

    let mut c = SdoClient::new(NodeId::new(node).unwrap(), ClientConfig::default());
    let mut buf = vec![0u8; 4096];
    c.upload(asm.now(), 0x2000, 0, Mode::Block).unwrap();
    let mut frames = 0;
    let ev = run_client_with(&mut asm, &mut c, &[], &mut buf, &mut seen, |asm, _| {
        frames += 1;
        if frames == 10 {
            asm.set_power(k, false);
        }
    });
    assert_eq!(
        ev,
        ClientEvent::Failed {
            index: 0x2000,
            sub: 0,
            error: ClientError::LocalAbort(AbortCode::Timeout)
        }
    );
    // The client retried (default 2) against the dead module before giving up.
    assert_eq!(seen.retries, 2);
    let s = asm.module(k).snapshot();
    assert!(!s.powered && s.boots == 1);

    seen.frames.clear();
    asm.set_power(k, true);
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let s = asm.module(k).snapshot();
    assert!(
        s.powered && s.boots == 2 && s.node_id == Some(node),
        "{s:?}"
    );
    assert_eq!(seen.bootups(), vec![node]);
    let blk = upload(&mut asm, node, 0x2000, 0, Mode::Block, &mut seen).unwrap();
    assert_eq!(blk, encoded(&records[k]));
    // The neighbours were never disturbed.
    let other = upload(&mut asm, node + 1, 0x2000, 0, Mode::Segmented, &mut seen).unwrap();
    assert_eq!(other, encoded(&records[k + 1]));
}

/// A power cycle of an LSS-addressed (not stored) module: it comes back unconfigured, its chain
/// output drops, and a chain scan started at its position re-assigns exactly it.
#[test]
fn power_cycled_unstored_module_is_readdressed_at_its_position() {
    let seed = seed(0xC1C2);
    let _g = SeedGuard(seed, "power_cycled_unstored_module_is_readdressed");
    let records = lwa4p("III");
    let mut asm = seeded_assembly(&records, seed);
    let mut seen = Seen::default();
    let (a, end) = assign_chain(&mut asm, &mut seen);
    assert_eq!(end, ChainEvent::Finished { count: 5 });
    assert_eq!(a.len(), 5);
    asm.set_power(2, false);
    run_for(&mut asm, Duration::from_millis(2), &mut seen);
    asm.set_power(2, true);
    run_for(&mut asm, Duration::from_millis(2), &mut seen);
    assert_eq!(asm.module(2).snapshot().node_id, None);
    assert!(
        !asm.chain_lines()[3].level(),
        "its output is low until it has a node-ID again"
    );
    // Modules 4 and 5 keep their node-IDs; a scan from position 3 finds only module 3.
    let mut m = protocol::lss::ChainMaster::new(Duration::from_millis(20));
    m.start(asm.now(), NodeId::new(3).unwrap());
    let mut got = Vec::new();
    let end = loop {
        while let Some(f) = m.poll_transmit() {
            asm.client().send(&f).unwrap();
        }
        if let Some(ev) = m.poll_event() {
            match ev {
                ChainEvent::Assigned { node, address } => got.push((node.get(), address.serial)),
                e => break e,
            }
            continue;
        }
        let d = m.poll_timeout().unwrap();
        match asm.client().recv_timed(d).unwrap() {
            Some((t, f)) => m.handle_frame(t, &f),
            None => m.handle_timeout(asm.now()),
        }
    };
    assert_eq!(end, ChainEvent::Finished { count: 1 });
    assert_eq!(got, vec![(3, records[2].identity.serial)]);
    let r = upload(&mut asm, 3, 0x2000, 0, Mode::Block, &mut seen).unwrap();
    assert_eq!(r, encoded(&records[2]));
}

/// A module whose main loop stalls (here 30 ms, like a blocking flash erase) while 40 frames
/// arrive: its 16-frame RX FIFO overruns. Documented behaviour: the controller keeps the first
/// 16 frames, the firmware counts the overrun (0x2005), sets status bit 8 (0x2004) and sends
/// EMCY 0x8110 (CAN overrun, error register bit 4), and keeps serving.
#[test]
fn rx_fifo_overrun_is_flagged_and_the_module_keeps_running() {
    let seed = seed(0xF1F0);
    let _g = SeedGuard(seed, "rx_fifo_overrun");
    let records = lwa4p("I");
    let mut asm = stored(&records, seed);
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let k = 2;
    let until = asm.now() + Duration::from_millis(30);
    asm.module(k).stall_until(until);
    // Frames no module acts on (heartbeats of a node 0x70 that nobody watches).
    for i in 0..40u8 {
        asm.client()
            .send(&CanFrame::new_standard(0x770, &[i]).unwrap())
            .unwrap();
    }
    seen.frames.clear();
    run_for(&mut asm, Duration::from_millis(40), &mut seen);
    let node = k as u8 + 1;
    let e: Vec<_> = seen
        .emcys()
        .into_iter()
        .filter(|(n, _)| n.get() == node)
        .collect();
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].1.error_code, emcy::code::CAN_OVERRUN);
    assert_ne!(e[0].1.error_register & emcy::register::COMMUNICATION, 0);
    assert!(
        seen.emcys().iter().all(|(n, _)| n.get() == node),
        "only the stalled module overran"
    );
    assert_eq!(
        read_u32(&mut asm, node, fod::RX_OVERRUNS, 0, &mut seen).unwrap(),
        1
    );
    let st = read_u32(&mut asm, node, fod::STATUS, 0, &mut seen).unwrap();
    assert_ne!(st & status::RX_OVERRUN, 0);
    let node_stats = asm
        .client_ref()
        .world()
        .bus()
        .borrow()
        .node_stats(asm.module(k).port.node());
    assert!(
        node_stats.rx_overruns > 0,
        "the controller itself saw the overrun"
    );
    let r = upload(&mut asm, node, 0x2000, 0, Mode::Block, &mut seen).unwrap();
    assert_eq!(r, encoded(&records[k]));
    assert_eq!(asm.module(k).snapshot().boots, 1, "no reboot");
}

/// Module 2 (a joint) with a corrupt record (one payload byte flipped, so the record CRC fails):
/// it boots, sends EMCY 0x6300 with error register bits 0 and 7, 0x2004 says "undecodable" and
/// "torque refused", 0x2000 serves the stored bytes unchanged (the host's decoder names the
/// fault), and the controlword commands that would
/// switch the drive on are refused (0x0800_0022) — the power stage never enables. Module 1 with
/// a valid record accepts the same commands (positive control) and, with no torque command
/// within the 10 ms deadline, stops with a CiA 402 fault and EMCY 0x8250.
#[test]
fn corrupt_record_boots_reports_and_refuses_torque() {
    let seed = seed(0xBAD);
    let _g = SeedGuard(seed, "corrupt_record");
    let records = lwa4p("I");
    let mut bad = encoded(&records[1]);
    bad[10] ^= 0x40;
    assert!(protocol::record::decode(&bad).is_err());
    let stored_bad = bad.clone();
    let mut asm = SimAssembly::new(
        &records,
        AssemblyOptions {
            seed,
            node_ids: NodeIds::Stored,
            images: vec![(1, FlashImage::Bytes(stored_bad))],
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let e = seen.emcys();
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].0.get(), 2);
    assert_eq!(e[0].1.error_code, emcy::code::DATA_SET);
    assert_eq!(
        e[0].1.error_register,
        emcy::register::GENERIC | emcy::register::MANUFACTURER
    );
    assert_eq!(e[0].1.vendor[0] as u32, status::RECORD_UNDECODABLE);
    assert_eq!(read_u32(&mut asm, 2, 0x1001, 0, &mut seen).unwrap(), 0x81);
    let st = read_u32(&mut asm, 2, fod::STATUS, 0, &mut seen).unwrap();
    assert_eq!(st & status::RECORD_MASK, status::RECORD_UNDECODABLE);
    assert_ne!(st & status::TORQUE_REFUSED, 0);
    // 0x2000 serves the stored bytes as they are, so the host can name what is wrong.
    let served = upload(&mut asm, 2, 0x2000, 0, Mode::Block, &mut seen).unwrap();
    assert_eq!(served, bad);
    // Identity falls back to the factory identity (here: the characterization's).
    assert_eq!(
        read_u32(&mut asm, 2, 0x1018, 4, &mut seen).unwrap(),
        records[1].identity.serial
    );

    let cw = |asm: &mut SimAssembly, node: u8, v: u16, seen: &mut Seen| {
        download(
            asm,
            node,
            0x6040,
            0,
            &v.to_le_bytes(),
            Mode::Segmented,
            seen,
        )
    };
    download(&mut asm, 2, 0x6060, 0, &[10], Mode::Segmented, &mut seen).unwrap();
    cw(&mut asm, 2, 0x0006, &mut seen).unwrap(); // shutdown: allowed
    assert_eq!(
        cw(&mut asm, 2, 0x000F, &mut seen),
        Err(ClientError::ServerAbort(AbortCode::CannotStoreDeviceState))
    );
    assert_eq!(
        cw(&mut asm, 2, 0x0007, &mut seen),
        Err(ClientError::ServerAbort(AbortCode::CannotStoreDeviceState))
    );
    let sw = read_u32(&mut asm, 2, 0x6041, 0, &mut seen).unwrap() as u16;
    assert_eq!(sw & 0x6F, 0x21, "ready to switch on, not enabled: {sw:#x}");
    let io = asm.module(1).joint.as_ref().unwrap().get();
    assert!(!io.enabled && io.brake && io.current == 0.0);

    // Positive control on module 1 (valid record).
    download(&mut asm, 1, 0x6060, 0, &[10], Mode::Segmented, &mut seen).unwrap();
    cw(&mut asm, 1, 0x0006, &mut seen).unwrap();
    seen.frames.clear();
    cw(&mut asm, 1, 0x000F, &mut seen).unwrap();
    let sw = read_u32(&mut asm, 1, 0x6041, 0, &mut seen).unwrap() as u16;
    assert_eq!(sw & 0x6F, 0x27, "operation enabled: {sw:#x}");
    assert!(asm.module(0).joint.as_ref().unwrap().get().enabled);
    run_for(&mut asm, Duration::from_millis(20), &mut seen);
    let e: Vec<_> = seen
        .emcys()
        .into_iter()
        .filter(|(n, _)| n.get() == 1)
        .collect();
    assert_eq!(e.len(), 1, "{e:?}");
    assert_eq!(e[0].1.error_code, firmware::app::EMCY_RPDO_TIMEOUT);
    let sw = read_u32(&mut asm, 1, 0x6041, 0, &mut seen).unwrap() as u16;
    assert_eq!(sw & 0x4F, 0x08, "fault: {sw:#x}");
    let io = asm.module(0).joint.as_ref().unwrap().get();
    assert!(!io.enabled && io.brake && io.current == 0.0);
}

/// Two modules with the same serial (positions 2 and 3, identical LSS addresses).
///
/// With the chain lines working, chain-order addressing is unambiguous: only one unconfigured
/// module is enabled at a time, so both get their own node-ID (2 and 3) and the host sees two
/// `Assigned` events with the *same* LSS address — the duplicate is detectable by the host, which
/// must refuse the assembly. With the line between them stuck high (no daisy chain), both take
/// part in the same Fastscan, answer identically, enter configuration together and both take
/// node-ID 2: the conflict shows as two boot-ups of node 2 and one position fewer assigned.
#[test]
fn duplicate_serials_are_visible_to_the_host() {
    let seed = seed(0xD0B1E);
    let _g = SeedGuard(seed, "duplicate_serials");
    let mut records = lwa4p("I");
    records[2].identity = records[1].identity;
    let mut asm = seeded_assembly(&records, seed);
    let mut seen = Seen::default();
    let (a, end) = assign_chain(&mut asm, &mut seen);
    assert_eq!(end, ChainEvent::Finished { count: 9 });
    assert_eq!(a[1].1, a[2].1, "same LSS address at positions 2 and 3");
    let dups = (0..a.len())
        .filter(|&i| (0..a.len()).any(|j| j != i && a[i].1 == a[j].1))
        .count();
    assert_eq!(dups, 2);
    assert_eq!(seen.bootups(), (1..=9).collect::<Vec<u8>>());

    let mut asm = seeded_assembly(&records, seed);
    asm.chain_lines()[2].set_stuck(Some(Stuck::High));
    let mut seen = Seen::default();
    let (a, end) = assign_chain(&mut asm, &mut seen);
    assert_eq!(end, ChainEvent::Finished { count: 8 });
    assert_eq!(a[1].0.get(), 2);
    assert_eq!(
        a[2].1.serial, records[3].identity.serial,
        "position 3 is the 4th module"
    );
    let b = seen.bootups();
    assert_eq!(
        b.iter().filter(|&&n| n == 2).count(),
        2,
        "two boot-ups of node 2: {b:?}"
    );
    assert_eq!(asm.module(1).snapshot().node_id, Some(2));
    assert_eq!(asm.module(2).snapshot().node_id, Some(2));
}

fn unlock(asm: &mut SimAssembly, node: u8, seen: &mut Seen) {
    download(
        asm,
        node,
        fod::UNLOCK,
        0,
        &fod::UNLOCK_KEY.to_le_bytes(),
        Mode::Segmented,
        seen,
    )
    .unwrap();
}

fn save(asm: &mut SimAssembly, node: u8, seen: &mut Seen) -> Result<(), ClientError> {
    download(
        asm,
        node,
        fod::STORE,
        1,
        &fod::SAVE_SIGNATURE.to_le_bytes(),
        Mode::Segmented,
        seen,
    )
}

fn power_cycle(asm: &mut SimAssembly, k: usize, seen: &mut Seen) {
    asm.set_power(k, false);
    run_for(asm, Duration::from_millis(1), seen);
    asm.set_power(k, true);
    run_for(asm, Duration::from_millis(5), seen);
}

/// Writing a record over CAN: refused unless unlocked; an invalid record is refused whole; a
/// valid one is committed by "save" and served after a power cycle.
#[test]
fn record_write_over_can_needs_unlock_validation_and_save() {
    let seed = seed(0x5A7E);
    let _g = SeedGuard(seed, "record_write_over_can");
    let records = lwa4p("III");
    let mut asm = stored(&records[..1], seed);
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let old = encoded(&records[0]);
    let mut new_rec = records[0].clone();
    if let protocol::record::ModuleBody::Joint(j) = &mut new_rec.body {
        j.joint.viscous_friction *= 1.25;
    }
    let new = encoded(&new_rec);
    assert_ne!(old, new);
    assert_eq!(
        download(&mut asm, 1, 0x2000, 0, &new, Mode::Segmented, &mut seen),
        Err(ClientError::ServerAbort(AbortCode::CannotStoreDeviceState)),
        "locked"
    );
    unlock(&mut asm, 1, &mut seen);
    let mut bad = new.clone();
    bad[20] ^= 1;
    assert_eq!(
        download(&mut asm, 1, 0x2000, 0, &bad, Mode::Block, &mut seen),
        Err(ClientError::ServerAbort(AbortCode::InvalidValue))
    );
    save(&mut asm, 1, &mut seen).unwrap(); // nothing staged: no-op
    assert_eq!(
        upload(&mut asm, 1, 0x2000, 0, Mode::Block, &mut seen).unwrap(),
        old
    );
    download(&mut asm, 1, 0x2000, 0, &new, Mode::Block, &mut seen).unwrap();
    let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
    assert_ne!(st & status::STAGED, 0);
    assert_eq!(
        download(
            &mut asm,
            1,
            fod::STORE,
            1,
            &0x1234_5678u32.to_le_bytes(),
            Mode::Segmented,
            &mut seen
        ),
        Err(ClientError::ServerAbort(AbortCode::CannotStore)),
        "wrong signature"
    );
    save(&mut asm, 1, &mut seen).unwrap();
    assert_eq!(
        upload(&mut asm, 1, 0x2000, 0, Mode::Block, &mut seen).unwrap(),
        new
    );
    power_cycle(&mut asm, 0, &mut seen);
    assert_eq!(asm.module(0).snapshot().boots, 2);
    assert_eq!(
        upload(&mut asm, 1, 0x2000, 0, Mode::Segmented, &mut seen).unwrap(),
        new
    );
}

/// A "save" interrupted by power loss after every possible number of flash operations (clean
/// cuts and cuts that leave garbage): the save fails with 0x0606_0000, and after the reboot the
/// module serves the old record, whole — never a half-written one.
#[test]
fn flash_write_interrupted_by_power_loss_keeps_the_old_record() {
    let seed = seed(0xF1A5);
    let _g = SeedGuard(seed, "flash_write_interrupted");
    let records = lwa4p("III");
    let old = encoded(&records[0]);
    let mut new_rec = records[0].clone();
    new_rec.name = "PB1.1-recal".try_into().unwrap();
    let new = encoded(&new_rec);

    // Operations a complete save takes (dry run).
    let total = {
        let mut asm = stored(&records[..1], seed);
        let mut seen = Seen::default();
        run_for(&mut asm, Duration::from_millis(5), &mut seen);
        unlock(&mut asm, 1, &mut seen);
        download(&mut asm, 1, 0x2000, 0, &new, Mode::Segmented, &mut seen).unwrap();
        let before = asm.module(0).flash.0.borrow().ops();
        save(&mut asm, 1, &mut seen).unwrap();
        asm.module(0).flash.0.borrow().ops() - before
    };
    assert!(total > 4, "a save is several flash operations ({total})");
    println!("a save takes {total} flash operations; cutting power after each, clean and garbage");

    for cut in 0..total {
        for mode in [CutMode::Clean, CutMode::Garbage { seed: seed ^ cut }] {
            let mut asm = stored(&records[..1], seed);
            let mut seen = Seen::default();
            run_for(&mut asm, Duration::from_millis(5), &mut seen);
            unlock(&mut asm, 1, &mut seen);
            download(&mut asm, 1, 0x2000, 0, &new, Mode::Segmented, &mut seen).unwrap();
            asm.module(0)
                .flash
                .0
                .borrow_mut()
                .cut_power_after(cut, mode);
            assert_eq!(
                save(&mut asm, 1, &mut seen),
                Err(ClientError::ServerAbort(AbortCode::HardwareError)),
                "cut after {cut} of {total} ops ({mode:?})"
            );
            power_cycle(&mut asm, 0, &mut seen);
            let s = asm.module(0).snapshot();
            assert_eq!(
                s.status & status::RECORD_MASK,
                status::RECORD_VALID,
                "cut {cut} {mode:?}"
            );
            assert_eq!(
                upload(&mut asm, 1, 0x2000, 0, Mode::Block, &mut seen).unwrap(),
                old,
                "cut after {cut} of {total} ops ({mode:?})"
            );
        }
    }
}

/// The characterization state shows in the module status 0x2004 (bit 5) as soon as 0x2003 is
/// written: set by the key, cleared by any other value (which locks again).
#[test]
fn unlocking_shows_in_the_module_status_at_once() {
    let seed = seed(0x0C4A);
    let _g = SeedGuard(seed, "unlocking_shows_in_the_module_status");
    let records = lwa4p("III");
    let mut asm = stored(&records[..1], seed);
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
    assert_eq!(st & status::UNLOCKED, 0, "locked after boot: {st:#x}");
    unlock(&mut asm, 1, &mut seen);
    let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
    assert_ne!(st & status::UNLOCKED, 0, "unlocked: {st:#x}");
    download(
        &mut asm,
        1,
        fod::UNLOCK,
        0,
        &0u32.to_le_bytes(),
        Mode::Segmented,
        &mut seen,
    )
    .unwrap();
    let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
    assert_eq!(st & status::UNLOCKED, 0, "locked again: {st:#x}");
}
