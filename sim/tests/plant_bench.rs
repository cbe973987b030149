//! Step cost of the plant. Not a test: run
//! `cargo test -p sim --release --test plant_bench -- --ignored --nocapture`; it prints figures
//! and asserts nothing about speed.

mod plant_support;

use std::time::Instant;

use plant_support::*;
use sim::plant::{Plant, PlantConfig};

/// CPU time of this thread, s (utime + stime from /proc, 100 Hz ticks): the figure that does not
/// depend on how busy the machine is.
fn thread_cpu_s() -> f64 {
    let stat = std::fs::read_to_string("/proc/thread-self/stat").unwrap_or_default();
    let after = stat.rsplit(')').next().unwrap_or("");
    let f: Vec<&str> = after.split_whitespace().collect();
    let tick = |i: usize| f.get(i).and_then(|x| x.parse::<f64>().ok()).unwrap_or(0.0);
    (tick(11) + tick(12)) / 100.0
}

#[test]
#[ignore = "benchmark: prints µs per RK4 step"]
fn rk4_step_cost_lwa4p_assembly_i() {
    let records = lwa4p("I");
    let mut plant = Plant::new(&records, PlantConfig::assembly_dependent(&records, 1), 0).unwrap();
    plant
        .set_state(
            &[0.3, 0.8, -0.5, 1.0, 0.4, -0.7],
            &[1.0, -1.5, 2.0, -1.2, 1.5, 2.0],
        )
        .unwrap();
    plant.set_torque(&[5.0, -3.0, 2.0, 1.0, -0.5, 0.2]).unwrap();
    for _ in 0..5_000 {
        plant.step().unwrap();
    }
    let steps = 200_000;
    let cpu0 = thread_cpu_s();
    let t = Instant::now();
    for _ in 0..steps {
        plant.step().unwrap();
    }
    let wall = t.elapsed().as_secs_f64();
    let cpu = thread_cpu_s() - cpu0;
    let per_step = wall / f64::from(steps) * 1e6;
    let sim_s = f64::from(steps) * plant.config().step.as_secs_f64();
    println!(
        "6-DoF RK4 step: {per_step:.3} µs; {:.1} simulated s per wall s at a {} µs step",
        sim_s / wall,
        plant.config().step.as_micros()
    );
    println!(
        "thread CPU time: {:.3} µs per step; {:.1} simulated s per CPU s",
        cpu / f64::from(steps) * 1e6,
        sim_s / cpu
    );
}
