//! Full stack (commissioning + SYNC/PDO with the firmware in the loop, `modrob_canopen::cyclic`) against
//! the same law on the plant directly (`modrob_lab::experiment::run`), one full period of the paper's
//! trajectory (20 s) at 500 Hz: ID on assembly III, PBAFC on assembly I. Prints the table of the
//! README's "full stack vs direct" comparison and asserts that the full stack is the direct mode
//! with one period of actuation delay.

#![allow(clippy::needless_range_loop)] // joint-indexed loops over parallel arrays

mod sim_common;

use modrob_canopen::commission::CommissionOptions;
use modrob_canopen::cyclic::CyclicOptions;
use modrob_lab::experiment::tracking::run_tracking_with;
use modrob_lab::experiment::{ControllerChoice, ExperimentSpec};
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

/// `heartbeats`: the modules' 100 ms heartbeats share the bus with the cyclic frames (as in
/// operation); `tol`: relative tolerance of the full stack against the direct mode with one
/// period of delay (see the assertion below).
fn compare(assembly: &str, controller: ControllerChoice, heartbeats: bool, tol: f64) {
    let mut spec = ExperimentSpec::new(lwa4p(assembly), assembly, controller);
    spec.duration_s = 20.0;
    let asm = SimAssembly::new(
        &spec.records,
        AssemblyOptions {
            seed: spec.seed,
            plant: Some(PlantConfig::assembly_dependent(
                &spec.records,
                spec.friction_seed(),
            )),
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    let copts = CommissionOptions {
        heartbeat_period: heartbeats.then_some(protocol::time::Duration::from_millis(100)),
        ..CommissionOptions::virtual_time()
    };
    let full = run_tracking_with(asm, &spec, &copts, &CyclicOptions::virtual_time(500.0)).unwrap();
    let direct = modrob_lab::experiment::run(&spec).unwrap();
    let mut s1 = spec.clone();
    s1.actuation_delay_cycles = 1;
    let direct1 = modrob_lab::experiment::run(&s1).unwrap();
    let row = |name: &str, rms: &[f64], fin: &[f64], max: &[f64]| {
        let f = |v: &[f64]| {
            v.iter()
                .map(|x| format!("{:.3}", x * 1e3))
                .collect::<Vec<_>>()
                .join(" ")
        };
        eprintln!(
            "{assembly:>3} {:>6} {name:<12} rms [{}] final [{}] max [{}] mrad",
            controller.name(),
            f(rms),
            f(fin),
            f(max)
        );
    };
    row(
        "full stack",
        &full.rms_error,
        &full.rms_error_final,
        &full.max_error,
    );
    row(
        "direct",
        &direct.rms_error,
        &direct.rms_error_final,
        &direct.max_error,
    );
    row(
        "direct d=1",
        &direct1.rms_error,
        &direct1.rms_error_final,
        &direct1.max_error,
    );
    eprintln!(
        "    full stack: {} cycles, {} missed TPDOs, {:.1} bits/cycle, wall {:.2} s for 20 s simulated",
        full.cycles,
        full.stats.missed_tpdos,
        full.stats.bits as f64 / full.cycles as f64,
        full.wall_s
    );
    assert!(
        full.stable && direct.stable && direct1.stable,
        "{:?}",
        full.stop_reason
    );
    assert_eq!(full.stats.missed_tpdos, 0);
    // The full stack is the direct mode with one period of actuation delay: the TPDO of SYNC k
    // reports q(t_k), the torque computed from it acts from SYNC k+1 (plus the bus time of the
    // SYNC/RPDO frames, under one plant step). Tolerance: `tol` of the direct d=1 figure + 5 µrad
    // per joint; a broken loop (wrong sign, wrong joint order, torques late by a period, a state
    // sampled ahead) misses it. Without module heartbeats: measured ≤ 0.4 % (tol 2 %). With
    // them, a heartbeat frame already on the wire delays a SYNC (or the TPDOs) by up to one
    // frame on some cycles, so sampling and actuation instants jitter; PBAFC on assembly I,
    // whose wrist is near its latency limit cycle (see the README's Fig. 8), reacts with up to
    // 15 % per joint depending on the heartbeats' phase against the SYNC grid (measured: joint 6
    // +15 %, joint 1 −4 %) — tol 25 %; the effect itself is the result.
    let close = |what: &str, full: &[f64], direct: &[f64]| {
        for j in 0..full.len() {
            assert!(
                (full[j] - direct[j]).abs() <= tol * direct[j] + 5e-6,
                "joint {j}: full stack {what} {} vs direct (delay 1) {}",
                full[j],
                direct[j]
            );
        }
    };
    close("rms", &full.rms_error, &direct1.rms_error);
    close("final rms", &full.rms_error_final, &direct1.rms_error_final);
}

#[test]
fn id_on_assembly_iii_full_stack_vs_direct() {
    compare("III", ControllerChoice::Id, true, 0.02);
}

#[test]
fn pbafc_on_assembly_i_full_stack_vs_direct() {
    compare("I", ControllerChoice::Pbafc, false, 0.02);
}

#[test]
fn pbafc_on_assembly_i_full_stack_with_module_heartbeats_vs_direct() {
    compare("I", ControllerChoice::Pbafc, true, 0.25);
}

/// Fig. 6 over the full stack: the model comes from the records uploaded over the simulated
/// bus, the applied torque is what the firmware's drives applied (‰ of the rated torque, one
/// period after the command was computed). Printed next to the direct mode (no delay, and one
/// period of delay).
#[test]
fn fig6_model_vs_applied_torque_full_stack_vs_direct() {
    use modrob_lab::experiment::figures::{FigureOptions, fig6};
    let path = tests::lwa4p_path();
    let opts = |full_stack: bool, actuation_delay_cycles: u32| FigureOptions {
        full_stack,
        actuation_delay_cycles,
        ..FigureOptions::default()
    };
    let full = fig6(&path, &opts(true, 0)).unwrap();
    let direct = fig6(&path, &opts(false, 0)).unwrap();
    let direct1 = fig6(&path, &opts(false, 1)).unwrap();
    let f = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.3}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for (name, r) in [
        ("full", &full),
        ("direct", &direct),
        ("direct d=1", &direct1),
    ] {
        eprintln!(
            "Fig. 6 {name:<10} rms τ [{}] rms Δτ [{}] N·m",
            f(&r.torque_rms),
            f(&r.model_torque_rms_diff)
        );
    }
    assert!(full.stable && direct.stable && direct1.stable);
    let c = full.commissioning.as_ref().unwrap();
    assert_eq!(c.modules.len(), 9, "assembly I: 9 modules commissioned");
    for j in 0..6 {
        let (tf, td) = (full.torque_rms[j], direct.torque_rms[j]);
        let (df, dd, dd1) = (
            full.model_torque_rms_diff[j],
            direct.model_torque_rms_diff[j],
            direct1.model_torque_rms_diff[j],
        );
        // The same arm, the same law: the applied torque's RMS agrees to 0.5 % (measured
        // ≤ 0.01 %: ‰ quantization and latency change it little).
        assert!(
            (tf - td).abs() <= 0.005 * td,
            "joint {j}: rms τ {tf} vs {td}"
        );
        // Full stack = direct with one period of delay: Δτ within 2 % + 5 mN·m (measured
        // ≤ 0.4 %).
        assert!(
            (df - dd1).abs() <= 0.02 * dd1 + 0.005,
            "joint {j}: rms Δτ full {df} vs direct d=1 {dd1}"
        );
        // The stack's latency and quantization change the model mismatch by at most 10 % +
        // 10 mN·m (measured 0.2–5.7 %, largest on the wrist).
        assert!(
            (df - dd).abs() <= 0.1 * dd + 0.01,
            "joint {j}: rms Δτ full {df} vs direct {dd}"
        );
        // The on-the-fly model explains the applied torque to within a quarter of its RMS
        // (measured 5.7–21.1 %; the rest is the plant's assembly-dependent friction).
        assert!(df < 0.25 * tf, "joint {j}: rms Δτ {df} vs rms τ {tf}");
    }
}

/// Fig. 8's PBAFC (K = K_V = 50 I) on assembly I saturates joint 6 in the full stack: a ~60 Hz
/// limit cycle of the wrist's velocity loop caused by the stack's one period of latency (the
/// direct mode with one period of delay does the same; without delay it does not —
/// `host/tests/experiment_direct.rs`). The clamp is the record's torque limit, not a lower one
/// inside the stack (‰ range of 0x6071 or the drive's current limit).
#[test]
fn pbafc_k50_wrist_saturation_in_the_full_stack_is_the_latency_effect() {
    let mut spec = ExperimentSpec::new(lwa4p("I"), "I", ControllerChoice::Pbafc);
    spec.duration_s = 3.0;
    spec.gains = modrob_lab::experiment::Gains::fig8();
    spec.record_trace = true;
    let limit = spec
        .records
        .iter()
        .filter_map(|r| r.joint())
        .map(|j| f64::from(j.joint.torque_limit))
        .nth(5)
        .unwrap();
    let full = modrob_lab::experiment::full::run_full(&spec).unwrap();
    let direct = modrob_lab::experiment::run(&spec).unwrap();
    spec.actuation_delay_cycles = 1;
    let direct1 = modrob_lab::experiment::run(&spec).unwrap();
    eprintln!(
        "joint 6 saturated: full {:.3} s, direct d=1 {:.3} s, direct {:.3} s (of 3 s)",
        full.saturation_s[5], direct1.saturation_s[5], direct.saturation_s[5]
    );
    assert!(full.stable && direct.stable && direct1.stable);
    assert_eq!(direct.saturation_s[5], 0.0);
    assert!(full.saturation_s[5] > 0.2, "{:?}", full.saturation_s);
    let ratio = full.saturation_s[5] / direct1.saturation_s[5];
    assert!((0.5..=2.0).contains(&ratio), "full / direct d=1 = {ratio}");
    // The plant's applied torque on joint 6 reaches the record's torque limit (within 1 ‰ of
    // the rated torque, here 20 mN·m) and never exceeds it.
    let tr = full.trace.as_ref().unwrap();
    let peak = (0..tr.len())
        .map(|k| tr.value(k, modrob_lab::experiment::Column::Torque, 5).abs())
        .fold(0.0, f64::max);
    assert!(
        peak <= limit + 1e-4 && peak >= limit - 0.02,
        "peak applied {peak} N·m vs record limit {limit} N·m"
    );
}
