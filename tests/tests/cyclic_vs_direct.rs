//! Full stack (commissioning + SYNC/PDO with the firmware in the loop, `host::cyclic`) against
//! the same law on the plant directly (`host::experiment::run`), one full period of the paper's
//! trajectory (20 s) at 500 Hz: ID on assembly III, PBAFC on assembly I. Prints the table of the
//! README's "full stack vs direct" comparison and asserts that the full stack is the direct mode
//! with one period of actuation delay.

#![allow(clippy::needless_range_loop)] // joint-indexed loops over parallel arrays

mod sim_common;

use host::cyclic::CyclicOptions;
use host::cyclic::tracking::run_tracking;
use host::experiment::{ControllerChoice, ExperimentSpec};
use sim::assembly::{AssemblyOptions, SimAssembly};
use sim::plant::PlantConfig;
use sim_common::*;

fn compare(assembly: &str, controller: ControllerChoice) {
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
    let full = run_tracking(asm, &spec, &CyclicOptions::virtual_time(500.0)).unwrap();
    let direct = host::experiment::run(&spec).unwrap();
    let mut s1 = spec.clone();
    s1.actuation_delay_cycles = 1;
    let direct1 = host::experiment::run(&s1).unwrap();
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
    // SYNC/RPDO frames, under one plant step). Tolerance: 2 % of the direct d=1 figure + 5 µrad
    // per joint (measured differences ≤ 0.4 % rms, ≤ 0.7 % max); a broken loop (wrong sign,
    // wrong joint order, torques late by a period, a state sampled ahead) misses it.
    let close = |what: &str, full: &[f64], direct: &[f64]| {
        for j in 0..full.len() {
            assert!(
                (full[j] - direct[j]).abs() <= 0.02 * direct[j] + 5e-6,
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
    compare("III", ControllerChoice::Id);
}

#[test]
fn pbafc_on_assembly_i_full_stack_vs_direct() {
    compare("I", ControllerChoice::Pbafc);
}
