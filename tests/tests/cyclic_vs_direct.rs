//! Full stack (commissioning + SYNC/PDO with the firmware in the loop, `host::cyclic`) against
//! the same law on the plant directly (`host::experiment::run`), one full period of the paper's
//! trajectory (20 s) at 500 Hz: ID on assembly III, PBAFC on assembly I. Prints the table of the
//! README's "full stack vs direct" comparison.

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
    // Same order of magnitude as the direct run (module docs of `host::cyclic::tracking` for
    // the extra latency of the stack); a broken loop (wrong sign, wrong joint order, torques
    // not arriving) is off by orders of magnitude or unstable.
    for j in 0..full.max_error.len() {
        assert!(
            full.rms_error[j] <= 4.0 * direct1.rms_error[j] + 2e-4,
            "joint {j}: full stack rms {} vs direct {}",
            full.rms_error[j],
            direct1.rms_error[j]
        );
    }
}

#[test]
fn id_on_assembly_iii_full_stack_vs_direct() {
    compare("III", ControllerChoice::Id);
}

#[test]
fn pbafc_on_assembly_i_full_stack_vs_direct() {
    compare("I", ControllerChoice::Pbafc);
}
