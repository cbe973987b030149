//! `modrob_rt::canopen_arm::CanopenArm` — the cyclic CANopen master as the real-time loop's arm
//! side — on the simulated assembly III: torque, brake (CiA 402 quick stop, sampling goes on),
//! and re-enable on the next `Apply`.

#![allow(clippy::needless_range_loop)] // joint-indexed loops over parallel arrays

mod sim_common;

use modrob_canopen::commission::{CommissionOptions, Commissioned, commission};
use modrob_canopen::cyclic::{CyclicMaster, CyclicOptions, configure};
use modrob_lab::sim_bus::SimBus;
use modrob_model::Workspace;
use modrob_rt::JointState;
use modrob_rt::arm_side::ArmSide;
use modrob_rt::canopen_arm::{CanopenArm, MasterPacing};
use modrob_rt::gate::Actuation;
use modrob_rt::payload::{JOINT_BRAKED, JOINT_FAULT};
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

fn state() -> JointState {
    JointState {
        seq: 0,
        t_ns: 0,
        stamp_mono_ns: 0,
        reply_by_mono_ns: 0,
        period_ns: 0,
        n: 0,
        arm_state: 0,
        q: [0.0; 8],
        dq: [0.0; 8],
        status: [0; 8],
    }
}

/// Assembly `name` with the nominal plant, commissioned and configured for the cyclic exchange
/// at `rate_hz` (virtual time).
fn configured(name: &str, rate_hz: f64) -> (SimBus<SimAssembly>, Commissioned, CyclicMaster) {
    let records = lwa4p(name);
    let mut asm = SimBus(
        SimAssembly::new(
            &records,
            AssemblyOptions {
                plant: Some(PlantConfig::nominal(&records)),
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
    let m = configure(&mut asm, &c, &CyclicOptions::virtual_time(rate_hz)).unwrap();
    (asm, c, m)
}

#[test]
fn canopen_arm_applies_brakes_and_re_enables() {
    let (asm, c, m) = configured("III", 1000.0);
    let mut arm = CanopenArm::new("III", asm, m, MasterPacing::OwnGrid).unwrap();
    assert_eq!(arm.dof(), 4);
    let mut out = state();
    let mut ws = Workspace::new(&c.model);
    let mut g = [0.0; 4];
    let joints = [0usize, 1, 3, 4];
    for _ in 0..50 {
        arm.exchange(Actuation::Apply, &g, &mut out).unwrap();
        modrob_model::gravity(&c.model, &mut ws, &out.q[..4], &mut g);
    }
    assert_eq!(out.n, 4);
    for j in 0..4 {
        assert_eq!(out.status[j] & (JOINT_BRAKED | JOINT_FAULT), 0);
        assert!(
            out.q[j].abs() < 0.02,
            "gravity hold keeps joint {j} near 0: {}",
            out.q[j]
        );
        let io = arm.bus().module(joints[j]).joint.as_ref().unwrap().get();
        assert!(io.enabled && !io.brake);
    }
    // Brake: quick stop, the drives disable and brake; sampling continues.
    for _ in 0..20 {
        arm.exchange(Actuation::Brake, &g, &mut out).unwrap();
    }
    for j in 0..4 {
        assert_ne!(out.status[j] & JOINT_BRAKED, 0);
        assert_eq!(
            out.status[j] & JOINT_FAULT,
            0,
            "TPDOs keep coming while braked"
        );
        let io = arm.bus().module(joints[j]).joint.as_ref().unwrap().get();
        assert!(
            !io.enabled && io.brake && io.current == 0.0,
            "joint {j}: {io:?}"
        );
    }
    let held: Vec<f64> = out.q[..4].to_vec();
    for _ in 0..10 {
        arm.exchange(Actuation::Brake, &g, &mut out).unwrap();
    }
    assert_eq!(&out.q[..4], &held[..], "brakes hold the arm");
    // Apply again: re-enabled.
    modrob_model::gravity(&c.model, &mut ws, &out.q[..4], &mut g);
    for _ in 0..5 {
        arm.exchange(Actuation::Apply, &g, &mut out).unwrap();
    }
    for j in 0..4 {
        assert_eq!(out.status[j] & JOINT_BRAKED, 0);
        let io = arm.bus().module(joints[j]).joint.as_ref().unwrap().get();
        assert!(io.enabled && !io.brake, "joint {j} re-enabled: {io:?}");
    }
    let asm = arm.shutdown().unwrap();
    for &k in &joints {
        assert!(!asm.module(k).joint.as_ref().unwrap().get().enabled);
    }
}

/// Caller-paced exchanges (the real-time bus process on a wall-clock bus): the test plays the
/// caller that sleeps until its absolute deadlines (here: lets the simulated bus run until the
/// next period start). SYNC then follows the caller's grid exactly, the torques precede it, and
/// a gravity hold over these exchanges behaves like the one on the master's own grid.
#[test]
fn caller_paced_exchanges_sync_on_the_callers_grid() {
    use modrob_canopen::bus::CanBus;
    use protocol::time::{Duration, Instant};
    let (asm, c, m) = configured("III", 1000.0);
    let period = Duration::from_millis(1);
    let mut arm = CanopenArm::new(
        "III",
        asm,
        m,
        MasterPacing::Caller {
            collect: Duration::from_micros(700),
        },
    )
    .unwrap();
    let mut out = state();
    let mut ws = Workspace::new(&c.model);
    let mut g = [0.0; 4];
    // The arm starts braked; the first `Apply` enables the drives (SDO, with zero-torque
    // feeds of its own) — the caller-paced cycles are traced from then on.
    arm.exchange(Actuation::Apply, &g, &mut out).unwrap();
    arm.bus()
        .client_ref()
        .world()
        .bus()
        .borrow_mut()
        .enable_trace();
    let t0 = arm.bus().now() + period;
    let cycles = 200u64;
    for k in 0..cycles {
        // The caller sleeps until its k-th deadline.
        let start = t0 + period * k as u32;
        while arm.bus_mut().recv(start).unwrap().is_some() {}
        arm.exchange(Actuation::Apply, &g, &mut out).unwrap();
        modrob_model::gravity(&c.model, &mut ws, &out.q[..4], &mut g);
        for j in 0..4 {
            assert_eq!(
                out.status[j] & JOINT_FAULT,
                0,
                "cycle {k} joint {j}: stale TPDO"
            );
        }
    }
    for j in 0..4 {
        assert!(
            out.q[j].abs() < 0.02,
            "gravity hold, joint {j}: {}",
            out.q[j]
        );
    }
    let stats = arm.master().stats();
    assert_eq!(stats.missed_tpdos, 0);
    assert_eq!(stats.late_tpdos, 0);
    // SYNCs on the wire: one per exchange, spaced by the caller's period (the bus clock is in
    // µs; the torque frames' fixed bit time keeps every SYNC at the same offset from the start).
    let trace = arm
        .bus()
        .client_ref()
        .world()
        .bus()
        .borrow_mut()
        .take_trace();
    let syncs: Vec<Instant> = trace
        .iter()
        .filter(|f| f.frame.cob_id() == Some(0x080))
        .map(|f| f.time)
        .collect();
    let in_loop: Vec<Instant> = syncs.into_iter().filter(|t| *t >= t0).collect();
    assert_eq!(in_loop.len() as u64, cycles);
    // SYNC k goes out after the torque frames of cycle k (≈ 270 µs at 1 Mbit/s) and, when
    // due, the host heartbeat, or after a frame that already holds the bus: within 400 µs of
    // the caller's k-th deadline, never before it, and not drifting.
    for (k, t) in in_loop.iter().enumerate() {
        let start = t0 + period * k as u32;
        let off = (*t - start).as_micros();
        assert!(
            *t >= start && off <= 400,
            "SYNC {k}: {off} µs after its start"
        );
    }
    let mut spacing: Vec<u64> = in_loop
        .windows(2)
        .map(|w| (w[1] - w[0]).as_micros() as u64)
        .collect();
    spacing.sort_unstable();
    let median = spacing[spacing.len() / 2];
    assert!(
        median.abs_diff(1000) <= 2,
        "median SYNC spacing {median} µs"
    );
    // Every SYNC comes after the torque frames of its cycle (COB-IDs 0x200 + node).
    let mut last_rpdo = None;
    let mut checked = 0;
    for f in &trace {
        match f.frame.cob_id() {
            Some(id) if (0x201..=0x27F).contains(&id) => last_rpdo = Some(f.time),
            Some(0x080) if f.time >= t0 => {
                let r = last_rpdo.take().expect("torques before every SYNC");
                assert!(r <= f.time);
                checked += 1;
            }
            _ => {}
        }
    }
    assert_eq!(checked, cycles);
}

/// The heartbeat watch of the running master: a link module (no TPDO that could go missing)
/// losing power is noticed within the timeout and named; a joint that loses power is noticed
/// by its missing TPDOs within `max_consecutive_misses + 1` cycles; a joint reset by someone
/// else's NMT command is noticed by its boot-up — each time the exchange fails naming the
/// module's node and serial instead of running on with an arm that changed.
#[test]
fn heartbeat_watch_names_a_module_that_vanishes_or_resets() {
    use modrob_canopen::bus::CanBus;
    use modrob_canopen::cyclic::CyclicError;
    use protocol::time::Duration;
    // (module index, what happens to it)
    for (k, what) in [(2usize, "link off"), (3, "joint off"), (4, "joint reset")] {
        let (mut asm, c, mut m) = configured("II", 500.0);
        let watched: Vec<(u8, u32)> = c.modules.iter().map(|x| (x.node_id, x.serial)).collect();
        let now = asm.now();
        m.watch_heartbeats(&watched, Duration::from_millis(300), now);
        let mut s = m.sample_buffer();
        let tau = vec![0.0; m.dof()];
        // A second of healthy running: every module's 100 ms heartbeat keeps the watch happy.
        for _ in 0..500 {
            m.cycle(&mut asm, &tau, &mut s).unwrap();
        }
        let (node, serial) = (c.modules[k].node_id, c.modules[k].serial);
        let is_link = c.modules[k].kind != protocol::record::ModuleKind::Joint;
        assert_eq!(is_link, what == "link off");
        match what {
            "joint reset" => {
                let f = protocol::wire::CanFrame::new_standard(0x000, &[0x81, node]).unwrap();
                asm.send(&f).unwrap();
            }
            _ => asm.set_power(k, false),
        }
        let t_off = asm.now();
        let mut cycles = 0;
        let err = loop {
            cycles += 1;
            if let Err(e) = m.cycle(&mut asm, &tau, &mut s) {
                break e;
            }
            assert!(cycles < 500, "{what}: module {k} not noticed within 1 s");
        };
        let took = asm.now() - t_off;
        eprintln!("{what}: module {k} (node {node}): {err} after {took:?}, {cycles} cycles");
        match (what, err) {
            (
                "link off",
                CyclicError::HeartbeatLost {
                    node: n, serial: s, ..
                },
            ) => {
                assert_eq!((n, s), (node, serial));
                assert!(took <= Duration::from_millis(305), "{took:?}");
            }
            (
                "joint off",
                CyclicError::MissedTpdos {
                    node: n, serial: s, ..
                },
            ) => {
                assert_eq!((n, s), (node, serial));
                assert_eq!(cycles, 4, "3 misses allowed, the 4th fails");
            }
            ("joint reset", CyclicError::NodeReset { node: n, serial: s }) => {
                assert_eq!((n, s), (node, serial));
                assert!(
                    cycles <= 4,
                    "boot-up noticed before the TPDO misses: {cycles}"
                );
            }
            (w, e) => panic!("{w}: module {k}: unexpected {e}"),
        }
    }
}

/// The LSS probe of the running master: a module plugged in after commissioning boots without
/// node-ID and sends nothing (no boot-up, no heartbeat) — only the probe (*identify
/// non-configured remote slave*, one frame per probe period after a cycle's TPDOs) makes it
/// answer, and the exchange then fails naming the change. Without the probe the same arm runs
/// on, blind to it.
#[test]
fn lss_probe_notices_a_module_plugged_in_while_running() {
    use modrob_canopen::bus::CanBus;
    use modrob_canopen::cyclic::CyclicError;
    use protocol::time::Duration;
    for probe in [Some(Duration::from_millis(200)), None] {
        let records = lwa4p("II");
        let last = records.len() - 1;
        let mut asm = SimBus(
            SimAssembly::new(
                &records,
                AssemblyOptions {
                    plant: Some(PlantConfig::nominal(&records)),
                    ..AssemblyOptions::default()
                },
            )
            .unwrap(),
        );
        // The last module is unplugged while the arm is commissioned.
        asm.set_power(last, false);
        let c = commission(&mut asm, &CommissionOptions::virtual_time()).unwrap();
        assert_eq!(
            c.modules.len(),
            last,
            "commissioned without the last module"
        );
        let opts = CyclicOptions {
            lss_probe_period: probe,
            ..CyclicOptions::virtual_time(500.0)
        };
        let mut m = configure(&mut asm, &c, &opts).unwrap();
        let watched: Vec<(u8, u32)> = c.modules.iter().map(|x| (x.node_id, x.serial)).collect();
        let now = asm.now();
        m.watch_heartbeats(&watched, Duration::from_millis(300), now);
        let mut s = m.sample_buffer();
        let tau = vec![0.0; m.dof()];
        // A second of running with every module configured: probes go out, nobody answers.
        for _ in 0..500 {
            m.cycle(&mut asm, &tau, &mut s).unwrap();
        }
        let probes = m.lss_probes();
        match probe {
            // One probe per 200 ms of the 1 s: 5 (the first one period after the watch).
            Some(_) => assert!((4..=5).contains(&probes), "{probes} probes in 1 s"),
            None => assert_eq!(probes, 0),
        }
        asm.set_power(last, true);
        let t_on = asm.now();
        let mut cycles = 0u32;
        let outcome = loop {
            cycles += 1;
            if let Err(e) = m.cycle(&mut asm, &tau, &mut s) {
                break Some(e);
            }
            if cycles >= 1000 {
                break None;
            }
        };
        let took = asm.now() - t_on;
        eprintln!("probe {probe:?}: {outcome:?} after {took:?}, {cycles} cycles");
        match (probe, outcome) {
            (Some(_), Some(CyclicError::UnconfiguredModule { modules })) => {
                assert_eq!(modules, last);
                // Boot + at most one probe period + the answer.
                assert!(took <= Duration::from_millis(600), "{took:?}");
            }
            (None, None) => {}
            (p, o) => panic!("probe {p:?}: unexpected {o:?}"),
        }
    }
}
