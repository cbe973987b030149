//! Cyclic synchronous torque on the simulated LWA-4P assembly III with the physics plant: the host
//! starts the nodes, enables the joint drives (CiA 402, mode 10), and runs 1 kHz cycles of torque
//! RPDOs (the multi-joint group frames of `protocol::pdo`) + SYNC. Checks: every joint answers
//! every SYNC with its TPDO (position, velocity); the motor current is `τ / (k_τ k_r)` of the
//! commanded torque after the record's limits; TPDO positions follow the plant; when the host
//! heartbeat stops, every joint zeroes its current, brakes, faults and sends EMCY 0x8130.

mod sim_common;

use protocol::cob::NodeId;
use protocol::emcy;
use protocol::pdo::TorqueGroup;
use protocol::record::ModuleRecord;
use protocol::sdo::client::Mode;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

const HOST: u8 = 0x7F;

/// Expected motor current for a torque command of `permille` ‰ of rated torque (issue 5: clamp to
/// the record's torque and current limits, `i = τ / (k_τ k_r)`).
fn expected_current(rec: &ModuleRecord, permille: i16) -> f32 {
    let j = rec.joint().unwrap().joint;
    let tau =
        (f32::from(permille) / 1000.0 * j.rated_torque).clamp(-j.torque_limit, j.torque_limit);
    (tau / (j.torque_constant * j.gear_ratio)).clamp(-j.current_limit, j.current_limit)
}

struct Cycle {
    tpdos: Vec<(Instant, u8, i32, i32)>,
    emcys: Vec<(u8, u16)>,
}

/// One 1 ms cycle: host heartbeat (if `hb`), torque group frames, SYNC; then collect until the
/// next cycle.
fn cycle(
    asm: &mut SimAssembly,
    torques: &[i16],
    hb: bool,
    heartbeat_due: &mut Instant,
    out: &mut Cycle,
) {
    let t0 = asm.now();
    if hb && t0 >= *heartbeat_due {
        asm.client()
            .send(&CanFrame::new_standard(0x700 + u16::from(HOST), &[0x05]).unwrap())
            .unwrap();
        *heartbeat_due = t0 + Duration::from_millis(10);
    }
    for (g, chunk) in torques.chunks(4).enumerate() {
        let first = NodeId::new(g as u8 * 4 + 1).unwrap();
        let f = TorqueGroup::encode(TorqueGroup::of(first).cob_id, chunk).unwrap();
        asm.client().send(&f).unwrap();
    }
    asm.client()
        .send(&CanFrame::new_standard(0x080, &[]).unwrap())
        .unwrap();
    let end = t0 + Duration::from_millis(1);
    while let Some((t, f)) = asm.client().recv_timed(end).unwrap() {
        let id = f.cob_id().unwrap();
        if (0x181..=0x1FF).contains(&id) && f.payload().len() == 8 {
            let p = f.payload();
            let pos = i32::from_le_bytes(p[0..4].try_into().unwrap());
            let vel = i32::from_le_bytes(p[4..8].try_into().unwrap());
            out.tpdos.push((t, (id - 0x180) as u8, pos, vel));
        } else if let Some((n, e)) = emcy::Emcy::parse(&f) {
            out.emcys.push((n.get(), e.error_code));
        }
    }
}

#[test]
fn cyclic_synchronous_torque_follows_commands_and_stops_safely_without_host_heartbeat() {
    let seed = seed(0xC57);
    let _g = SeedGuard(seed, "cyclic_synchronous_torque");
    let mut records = lwa4p("III");
    // Joint 2 is commanded at its torque limit for 200 ms on the free plant: it passes the LWA-4P
    // file's default velocity limit (π/2 rad/s), beyond which the drive rightly refuses more
    // accelerating torque (issue 13; `firmware/tests/drive.rs`, `host/tests/rt_limits.rs`). This
    // test is about the torque path, so its records allow 100 rad/s.
    for r in &mut records {
        if let protocol::record::ModuleBody::Joint(j) = &mut r.body {
            j.joint.velocity_limit = 100.0;
        }
    }
    let joints: Vec<u8> = (1..=records.len() as u8)
        .filter(|&n| records[usize::from(n - 1)].joint().is_some())
        .collect();
    assert_eq!(joints, vec![1, 2, 4, 5]);
    let mut asm = SimAssembly::new(
        &records,
        AssemblyOptions {
            seed,
            node_ids: NodeIds::Stored,
            plant: Some(PlantConfig::nominal(&records)),
            command_deadline: Duration::from_millis(100),
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    for &n in &joints {
        let hb = (u32::from(HOST) << 16) | 50;
        download(
            &mut asm,
            n,
            0x1016,
            1,
            &hb.to_le_bytes(),
            Mode::Segmented,
            &mut seen,
        )
        .unwrap();
    }
    asm.client()
        .send(&CanFrame::new_standard(0x7FF, &[0x05]).unwrap())
        .unwrap(); // host heartbeat (node 0x7F)
    asm.client()
        .send(&CanFrame::new_standard(0x000, &[0x01, 0x00]).unwrap())
        .unwrap(); // NMT start all
    run_for(&mut asm, Duration::from_millis(1), &mut seen);
    for &n in &joints {
        download(&mut asm, n, 0x6060, 0, &[10], Mode::Segmented, &mut seen).unwrap();
        download(
            &mut asm,
            n,
            0x6040,
            0,
            &6u16.to_le_bytes(),
            Mode::Segmented,
            &mut seen,
        )
        .unwrap();
        download(
            &mut asm,
            n,
            0x6040,
            0,
            &0xFu16.to_le_bytes(),
            Mode::Segmented,
            &mut seen,
        )
        .unwrap();
        let sw = read_u32(&mut asm, n, 0x6041, 0, &mut seen).unwrap();
        assert_eq!(sw & 0x6F, 0x27, "node {n} operation enabled, sw {sw:#x}");
        assert_ne!(sw & (1 << 12), 0, "drive follows the target (CST)");
    }
    // Torques in ‰ per node-ID 1..=5 (node 3 is the link L1: slot ignored). Joint 2 asks for more
    // than its limits allow.
    let torques: [i16; 5] = [50, 3000, 0, -80, 20];
    let mut hb_due = asm.now();
    let mut c = Cycle {
        tpdos: Vec::new(),
        emcys: Vec::new(),
    };
    let cycles = 200;
    let mut max_err = 0.0f64;
    let cpr = f64::from(sim::plant::DEFAULT_COUNTS_PER_REV);
    for _ in 0..cycles {
        let before = c.tpdos.len();
        cycle(&mut asm, &torques, true, &mut hb_due, &mut c);
        // TPDO positions against the plant's true q (joint index = order among joints).
        let plant = asm.plant().unwrap().borrow();
        for &(_, node, pos, _) in &c.tpdos[before..] {
            let j = joints.iter().position(|&n| n == node).unwrap();
            let q = f64::from(pos) / cpr * std::f64::consts::TAU;
            let bound = plant.dq()[j].abs() * 2e-3 + 2.0 * std::f64::consts::TAU / cpr;
            max_err = max_err.max((q - plant.q()[j]).abs() / bound);
        }
    }
    assert!(c.emcys.is_empty(), "{:?}", c.emcys);
    for &n in &joints {
        let got = c.tpdos.iter().filter(|t| t.1 == n).count();
        assert!(
            got >= cycles - 1,
            "node {n}: {got} TPDOs in {cycles} cycles"
        );
    }
    assert!(
        c.tpdos.iter().all(|t| t.1 != 3),
        "the link module sends no TPDO"
    );
    assert!(
        max_err <= 1.0,
        "TPDO position vs plant: {max_err} of the bound"
    );
    for &n in &joints {
        let k = usize::from(n - 1);
        let io = asm.module(k).joint.as_ref().unwrap().get();
        let want = expected_current(&records[k], torques[k]);
        assert!(io.enabled && !io.brake, "node {n}");
        assert!(
            (io.current - want).abs() <= 1e-6 * want.abs().max(1.0),
            "node {n}: {} A, want {want} A",
            io.current
        );
    }
    // The clamped joint reports the clamped torque in 0x6077 (‰ of rated).
    let j2 = records[1].joint().unwrap().joint;
    let t2 = read_u32(&mut asm, 2, 0x6077, 0, &mut seen).unwrap() as u16 as i16;
    let want2 = expected_current(&records[1], 3000) * j2.torque_constant * j2.gear_ratio
        / j2.rated_torque
        * 1000.0;
    assert!(
        (f32::from(t2) - want2).abs() <= 1.0,
        "0x6077 = {t2}, want {want2}"
    );
    // The arm moved under the commanded torques.
    let moved = asm
        .plant()
        .unwrap()
        .borrow()
        .q()
        .iter()
        .any(|q| q.abs() > 1e-4);
    assert!(moved);
    let pt = asm.plant().unwrap().borrow().time();
    assert!(
        pt + Duration::from_millis(1) >= asm.now() - Instant::ZERO,
        "plant ran all along: {pt:?}"
    );

    // The host heartbeat stops; torques keep coming. Within the 50 ms consumer time every joint
    // stops safely.
    let stop = asm.now();
    let mut c = Cycle {
        tpdos: Vec::new(),
        emcys: Vec::new(),
    };
    for _ in 0..80 {
        cycle(&mut asm, &torques, false, &mut hb_due, &mut c);
    }
    for &n in &joints {
        let k = usize::from(n - 1);
        assert!(
            c.emcys.contains(&(n, emcy::code::HEARTBEAT)),
            "node {n}: {:?}",
            c.emcys
        );
        let io = asm.module(k).joint.as_ref().unwrap().get();
        assert!(
            !io.enabled && io.brake && io.current == 0.0,
            "node {n}: {io:?}"
        );
        let sw = read_u32(&mut asm, n, 0x6041, 0, &mut seen).unwrap();
        assert_eq!(sw & 0x4F, 0x08, "node {n} in fault: {sw:#x}");
    }
    let _ = stop;

    // Recovery: a fault reset is refused while the heartbeat is missing, accepted once it is
    // back; then shutdown + enable operation re-enable the drive.
    let n = joints[0];
    download(
        &mut asm,
        n,
        0x6040,
        0,
        &0u16.to_le_bytes(),
        Mode::Segmented,
        &mut seen,
    )
    .unwrap();
    download(
        &mut asm,
        n,
        0x6040,
        0,
        &0x80u16.to_le_bytes(),
        Mode::Segmented,
        &mut seen,
    )
    .unwrap();
    let sw = read_u32(&mut asm, n, 0x6041, 0, &mut seen).unwrap();
    assert_eq!(
        sw & 0x4F,
        0x08,
        "still in fault without host heartbeat: {sw:#x}"
    );
    asm.client()
        .send(&CanFrame::new_standard(0x700 + u16::from(HOST), &[0x05]).unwrap())
        .unwrap();
    run_for(&mut asm, Duration::from_millis(1), &mut seen);
    for cw in [0u16, 0x80, 0x06, 0x0F] {
        download(
            &mut asm,
            n,
            0x6040,
            0,
            &cw.to_le_bytes(),
            Mode::Segmented,
            &mut seen,
        )
        .unwrap();
    }
    let sw = read_u32(&mut asm, n, 0x6041, 0, &mut seen).unwrap();
    assert_eq!(sw & 0x6F, 0x27, "operation enabled again: {sw:#x}");
    assert!(asm.module(0).joint.as_ref().unwrap().get().enabled);
}
