//! The cyclic CANopen torque master (`modrob_canopen::cyclic`) over the simulated bus with the firmware of
//! every module and the physics plant in the loop, in virtual time: tracking of the paper's
//! trajectory, torques reaching the plant, the position convention, the modules' reaction to a
//! stopped cycle, refusal of a module with a corrupt record, and the bus budget per cycle.

#![allow(clippy::needless_range_loop)] // joint-indexed loops over parallel arrays

mod sim_common;

use modrob_canopen::commission::{CommissionOptions, Commissioned, commission};
use modrob_canopen::cyclic::{CyclicError, CyclicOptions, TpdoLayout, configure, cycle_budget};
use modrob_lab::experiment::tracking::run_tracking;
use modrob_lab::experiment::{ControllerChoice, ExperimentSpec};
use modrob_lab::sim_bus::SimBus;
use modrob_model::{Workspace, tool_pose};
use protocol::emcy::Emcy;
use protocol::record::ModuleBody;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, FlashImage, NodeIds, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

fn spec(assembly: &str, controller: ControllerChoice, duration_s: f64) -> ExperimentSpec {
    let mut s = ExperimentSpec::new(lwa4p(assembly), assembly, controller);
    s.duration_s = duration_s;
    s
}

/// The simulated assembly with the same true plant as `modrob_lab::experiment::run(spec)` (friction
/// factors from `spec.friction_seed()`, no encoder noise).
fn assembly(spec: &ExperimentSpec) -> SimBus<SimAssembly> {
    let plant = PlantConfig::assembly_dependent(&spec.records, spec.friction_seed());
    SimBus(
        SimAssembly::new(
            &spec.records,
            AssemblyOptions {
                seed: spec.seed,
                plant: Some(plant),
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    )
}

fn max(v: &[f64]) -> f64 {
    v.iter().cloned().fold(0.0, f64::max)
}

#[test]
fn id_controller_tracks_the_paper_trajectory_over_sync_pdo_on_assembly_iii() {
    let spec = spec("III", ControllerChoice::Id, 3.0);
    let r = run_tracking(
        assembly(&spec).0,
        &spec,
        &CyclicOptions::virtual_time(500.0),
    )
    .unwrap();
    eprintln!("full stack: {r:#?}");
    assert!(r.stable, "{:?}", r.stop_reason);
    assert_eq!(r.cycles, 1500);
    assert_eq!(r.layout, TpdoLayout::PositionVelocity);
    assert_eq!(r.stats.missed_tpdos, 0);
    assert_eq!(r.stats.late_tpdos, 0);
    assert_eq!(r.stats.overruns, 0);

    // Torques reach the plant: the plant's applied torque equals the ‰ command the firmware
    // received (f32 current conversion in the firmware: ≤ 1e-6 relative), and that command is
    // the controller's torque within half a ‰ of rated torque.
    for j in 0..4 {
        assert!(
            r.max_applied_vs_permille[j] <= 1e-6 * r.max_torque[j].max(1.0),
            "joint {j}: applied vs ‰ command {} N·m",
            r.max_applied_vs_permille[j]
        );
        assert!(
            r.max_quantization[j] <= r.permille_nm[j] / 2.0 + 1e-9,
            "joint {j}: quantization {} N·m > ½ ‰ = {} N·m",
            r.max_quantization[j],
            r.permille_nm[j] / 2.0
        );
    }

    // The same law on the plant directly (same true friction, encoder, gains), with the ideal
    // zero-order hold and with one period of actuation delay.
    let direct0 = modrob_lab::experiment::run(&spec).unwrap();
    let mut s1 = spec.clone();
    s1.actuation_delay_cycles = 1;
    let direct1 = modrob_lab::experiment::run(&s1).unwrap();
    eprintln!(
        "max error per joint, rad:\n  full stack {:?}\n  direct     {:?}\n  direct d=1 {:?}",
        r.max_error, direct0.max_error, direct1.max_error
    );
    eprintln!(
        "rms error per joint, rad:\n  full stack {:?}\n  direct     {:?}\n  direct d=1 {:?}",
        r.rms_error, direct0.rms_error, direct1.rms_error
    );
    assert!(direct0.stable && direct1.stable);
    // Bound: the error budget of the direct mode with one period of delay (friction mismatch of
    // the assembly-dependent plant, 2^19-count encoder, Kalman velocity) plus what the stack
    // adds: the ‰ quantization (½ ‰ = 0.024 N·m, ≲ 1e-5 rad at ω_n² ≈ 2500 /s²) and the
    // simulated plant device's 1 ms look-ahead of the reported state (module docs of
    // `modrob_lab::experiment::tracking`: the arm lags the reference by ≈ 1 ms, ≈ |q̇_d| · 1 ms ≤ 1.5 mrad
    // on this trajectory). Measured: within 2× the delayed direct run per joint, below 5 mrad.
    for j in 0..4 {
        assert!(
            r.max_error[j] <= 2.0 * direct1.max_error[j] + 1e-4,
            "joint {j}: full stack {} rad vs direct (delay 1) {} rad",
            r.max_error[j],
            direct1.max_error[j]
        );
        assert!(r.max_error[j] < 5e-3, "joint {j}: {} rad", r.max_error[j]);
    }
}

/// Commissions `asm` and configures the cyclic master.
fn commissioned(
    asm: &mut SimBus<SimAssembly>,
    rate: f64,
) -> (Commissioned, modrob_canopen::cyclic::CyclicMaster) {
    let c = commission(asm, &CommissionOptions::virtual_time()).unwrap();
    let m = configure(asm, &c, &CyclicOptions::virtual_time(rate)).unwrap();
    (c, m)
}

#[test]
fn sampled_q_is_the_raw_joint_coordinate_at_a_non_zero_pose_with_joint_offsets() {
    // δ^J ≠ 0 on every joint: the model folds δ^J into γ, so the sampled q must be the raw joint
    // coordinate of the plant and the model's tool pose at it must be the plant's.
    let mut records = lwa4p("III");
    for (k, r) in records.iter_mut().enumerate() {
        if let ModuleBody::Joint(j) = &mut r.body {
            j.joint.delta = 0.1 * (k as f32 + 1.0);
        }
    }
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
    let q0 = [0.4, -0.7, 1.1, -0.3];
    asm.plant()
        .unwrap()
        .borrow_mut()
        .set_state(&q0, &[0.0; 4])
        .unwrap();
    let (c, mut m) = commissioned(&mut asm, 1000.0);
    let mut s = m.sample_buffer();
    // Hold against gravity with the model's g(q0) so the arm stays near q0.
    let mut ws = Workspace::new(&c.model);
    let mut g = vec![0.0; 4];
    modrob_model::gravity(&c.model, &mut ws, &q0, &mut g);
    for _ in 0..5 {
        m.cycle(&mut asm, &g, &mut s).unwrap();
    }
    let plant = asm.plant().unwrap().borrow();
    for j in 0..4 {
        assert!(!s.stale[j]);
        let one_count = m.resolution(j);
        assert!(
            (s.q[j] - plant.q()[j]).abs() <= one_count,
            "joint {j}: sampled {} vs plant {}",
            s.q[j],
            plant.q()[j]
        );
        assert!(
            (s.q[j] - q0[j]).abs() < 0.01,
            "joint {j}: {} vs {}",
            s.q[j],
            q0[j]
        );
    }
    let host_tool = tool_pose(&c.model, &mut ws, &s.q);
    let plant_tool = plant.chain().tool_pose(plant.q()).to_homogeneous();
    let err = (host_tool - plant_tool).amax();
    assert!(err < 1e-5, "tool pose from the sampled q differs by {err}");
    // Velocity from the TPDO: the plant's velocity within a count per ms.
    assert!(s.has_velocity);
    for j in 0..4 {
        assert!((s.dq[j] - plant.dq()[j]).abs() <= 2.0 * m.resolution(j) * 1000.0);
    }
}

#[test]
fn modules_fault_within_their_deadline_when_the_cycle_stops() {
    let spec = spec("III", ControllerChoice::Id, 1.0);
    let mut asm = assembly(&spec);
    let (c, mut m) = commissioned(&mut asm, 500.0);
    let mut s = m.sample_buffer();
    let mut ws = Workspace::new(&c.model);
    let mut g = vec![0.0; 4];
    for _ in 0..20 {
        m.cycle(&mut asm, &g, &mut s).unwrap();
        modrob_model::gravity(&c.model, &mut ws, &s.q, &mut g);
    }
    // Bad input is refused before anything is sent.
    let sent = m.stats().frames_sent;
    let e = m
        .cycle(&mut asm, &[0.0, f64::NAN, 0.0, 0.0], &mut s)
        .unwrap_err();
    assert!(
        matches!(
            e,
            CyclicError::NonFiniteTorque {
                joint: 1,
                node: 2,
                ..
            }
        ),
        "{e}"
    );
    assert_eq!(m.stats().frames_sent, sent);
    // The cycle stops sending torques; host heartbeat and SYNC go on. The firmware's command
    // deadline (10 ms, `AssemblyOptions::default`) must fault every joint: EMCY 0x8250, current 0,
    // brake on. The deadline runs from the last SYNC that applied a torque (the sample time of
    // the last good cycle).
    let last_rpdo = s.time;
    let deadline = AssemblyOptions::default().command_deadline;
    let mut emcys: Vec<(Instant, u8, u16)> = Vec::new();
    let mut t = asm.now();
    for k in 0..15 {
        if k % 5 == 0 {
            asm.client()
                .send(&CanFrame::new_standard(0x77F, &[0x05]).unwrap())
                .unwrap();
        }
        asm.client()
            .send(&CanFrame::new_standard(0x080, &[]).unwrap())
            .unwrap();
        t += Duration::from_millis(2);
        while let Some((at, f)) = asm.client().recv_timed(t).unwrap() {
            if let Some((n, e)) = Emcy::parse(&f) {
                emcys.push((at, n.get(), e.error_code));
            }
        }
    }
    eprintln!("EMCY after the last RPDO at {last_rpdo:?}: {emcys:?}");
    for (k, node) in [1u8, 2, 4, 5].into_iter().enumerate() {
        let (at, _, code) = emcys
            .iter()
            .find(|e| e.1 == node)
            .unwrap_or_else(|| panic!("node {node}: no EMCY"));
        assert_eq!(*code, firmware::app::EMCY_RPDO_TIMEOUT, "node {node}");
        let after = *at - last_rpdo;
        assert!(
            after >= deadline && after <= deadline + Duration::from_millis(1),
            "node {node}: EMCY {after:?} after the last torque, deadline {deadline:?}"
        );
        let module = [0usize, 1, 3, 4][k];
        let io = asm.module(module).joint.as_ref().unwrap().get();
        assert!(
            !io.enabled && io.brake && io.current == 0.0,
            "node {node}: {io:?}"
        );
    }
}

#[test]
fn configure_refuses_a_module_with_a_corrupt_record_and_enables_nothing() {
    let records = lwa4p("III");
    let mut good = SimBus(SimAssembly::new(&records, AssemblyOptions::default()).unwrap());
    let c = commission(&mut good, &CommissionOptions::virtual_time()).unwrap();
    // The same modules after a power cycle, node-IDs stored, but joint 2's flash record is
    // corrupt (one flipped bit: CRC error).
    let mut bytes = encoded(&records[1]);
    bytes[12] ^= 0x08;
    let mut asm = SimBus(
        SimAssembly::new(
            &records,
            AssemblyOptions {
                node_ids: NodeIds::Stored,
                plant: Some(PlantConfig::nominal(&records)),
                images: vec![(1, FlashImage::Bytes(bytes))],
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(5), &mut seen);
    let e = configure(&mut asm, &c, &CyclicOptions::virtual_time(500.0)).unwrap_err();
    let msg = e.to_string();
    eprintln!("{msg}");
    assert!(
        matches!(e, CyclicError::RecordRefused { node: 2, serial, .. } if serial == records[1].identity.serial),
        "{msg}"
    );
    assert!(msg.contains("node 2") && msg.contains(&records[1].identity.serial.to_string()));
    assert!(msg.contains("does not decode"), "{msg}");
    // Nothing enabled, nothing written: every joint's drive is off and the node that was
    // checked before the refusal still has the firmware default RPDO COB-ID.
    for k in [0usize, 1, 3, 4] {
        let io = asm.module(k).joint.as_ref().unwrap().get();
        assert!(!io.enabled && io.brake, "module {k}: {io:?}");
    }
    let cob = read_u32(&mut asm, 1, 0x1400, 1, &mut seen).unwrap();
    assert_eq!(cob & 0x7FF, 0x201);
    let mode = read_u32(&mut asm, 1, 0x6060, 0, &mut seen).unwrap();
    assert_ne!(mode as u8, 10, "mode of operation untouched");
}

#[test]
fn bus_budget_per_cycle_on_assembly_i_at_500_hz_and_1_khz() {
    for (rate, layout, cycles) in [
        (500.0, TpdoLayout::PositionVelocity, 200u64),
        (1000.0, TpdoLayout::PositionOnly, 400),
    ] {
        let mut spec = spec("I", ControllerChoice::Id, cycles as f64 / rate);
        spec.seed = 3;
        let r = run_tracking(assembly(&spec).0, &spec, &CyclicOptions::virtual_time(rate)).unwrap();
        assert!(r.stable, "{rate} Hz: {:?}", r.stop_reason);
        assert_eq!(r.layout, layout, "{rate} Hz");
        assert_eq!(r.stats.missed_tpdos, 0, "{rate} Hz");
        assert_eq!(r.stats.late_tpdos, 0, "{rate} Hz");
        // Architecture bound: 1 SYNC + ⌈6/4⌉ torque RPDOs + 6 TPDOs = 9 frames.
        assert_eq!(r.budget.frames, 9);
        let frames = (r.stats.frames_sent + r.stats.frames_received) as f64 / r.cycles as f64;
        let bits = r.stats.bits as f64 / r.cycles as f64;
        let worst = cycle_budget(6, layout, rate, 1_000_000, 0.01, 0.0);
        eprintln!(
            "assembly I @ {rate} Hz, {layout:?}: {frames:.3} frames/cycle, {bits:.1} bits/cycle = {:.1} µs = {:.1} % bus (budget worst case {} bits + {:.1} heartbeat = {:.1} %), TPDOs all in {} µs after SYNC, max |e| {:?} rad",
            bits,
            bits * rate / 1e4,
            worst.bits,
            worst.heartbeat_bits,
            worst.load * 100.0,
            r.stats.max_collect_us,
            r.max_error,
        );
        // Measured frames: the 9 of the bound, the host heartbeat every 10 ms, the modules'
        // heartbeats (9 modules every 100 ms) — nothing else.
        let extra = 1.0 / (0.01 * rate) + 9.0 / (0.1 * rate);
        assert!(
            frames >= 9.0 && frames <= 9.0 + extra + 0.05,
            "{rate} Hz: {frames} frames/cycle"
        );
        // Exact stuffing is never above the worst case.
        assert!(bits <= f64::from(worst.bits) + 14.0 * extra + 1.0, "{bits}");
        assert!(r.stats.max_collect_us < (1e6 / rate) as u64);
        assert!(max(&r.max_error) < 0.05);
    }
}

#[test]
fn a_joint_that_stops_answering_is_marked_stale_then_named() {
    let spec = spec("III", ControllerChoice::Id, 1.0);
    let mut asm = assembly(&spec);
    let (c, mut m) = commissioned(&mut asm, 500.0);
    let mut s = m.sample_buffer();
    let mut ws = Workspace::new(&c.model);
    let mut g = vec![0.0; 4];
    for _ in 0..10 {
        m.cycle(&mut asm, &g, &mut s).unwrap();
        modrob_model::gravity(&c.model, &mut ws, &s.q, &mut g);
    }
    // Joint 3 (node 4, module index 3) loses power.
    asm.set_power(3, false);
    let misses = CyclicOptions::virtual_time(500.0).max_consecutive_misses;
    for k in 1..=misses {
        m.cycle(&mut asm, &g, &mut s).unwrap();
        assert!(s.stale[2], "cycle {k}: joint 2 stale");
        assert!(!s.stale[0] && !s.stale[1] && !s.stale[3]);
        assert_eq!(m.stats().missed_tpdos, u64::from(k));
    }
    let e = m.cycle(&mut asm, &g, &mut s).unwrap_err();
    let serial = spec.records[3].identity.serial;
    assert!(
        matches!(e, CyclicError::MissedTpdos { node: 4, serial: s, misses: 4 } if s == serial),
        "{e}"
    );
}

#[test]
fn stop_disables_every_drive_and_silences_the_heartbeat_consumer() {
    let spec = spec("III", ControllerChoice::Id, 1.0);
    let mut asm = assembly(&spec);
    let (c, mut m) = commissioned(&mut asm, 500.0);
    let mut s = m.sample_buffer();
    let mut ws = Workspace::new(&c.model);
    let mut g = vec![0.0; 4];
    for _ in 0..10 {
        m.cycle(&mut asm, &g, &mut s).unwrap();
        modrob_model::gravity(&c.model, &mut ws, &s.q, &mut g);
    }
    m.stop(&mut asm).unwrap();
    // No host heartbeat from now on: 200 ms (4× the consumer time) without any EMCY.
    let mut seen = Seen::default();
    run_for(&mut asm, Duration::from_millis(200), &mut seen);
    assert!(seen.emcys().is_empty(), "{:?}", seen.emcys());
    for (k, node) in [(0usize, 1u8), (1, 2), (3, 4), (4, 5)] {
        let io = asm.module(k).joint.as_ref().unwrap().get();
        assert!(
            !io.enabled && io.brake && io.current == 0.0,
            "node {node}: {io:?}"
        );
        assert_eq!(read_u32(&mut asm, node, 0x1016, 1, &mut seen).unwrap(), 0);
        let sw = read_u32(&mut asm, node, 0x6041, 0, &mut seen).unwrap();
        assert_eq!(
            sw & 0x4F,
            0x40,
            "node {node}: switch on disabled, sw {sw:#x}"
        );
    }
    // Pre-operational: SYNC gets no TPDO.
    asm.client()
        .send(&CanFrame::new_standard(0x080, &[]).unwrap())
        .unwrap();
    let t = asm.now() + Duration::from_millis(2);
    while let Some(f) = asm.client().recv(t).unwrap() {
        let id = f.cob_id().unwrap();
        assert!(!(0x181..=0x1FF).contains(&id), "TPDO {id:#x} after stop");
    }
}
