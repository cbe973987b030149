//! Energy drift of the unforced, frictionless plant (RK4, 0.2 ms step).

mod plant_support;

use core::time::Duration;

use plant_support::*;
use sim::plant::{Plant, PlantConfig};

/// Integrates `seconds` of free motion and returns (initial energy, largest |E(t) − E(0)|,
/// kinetic energy at the start).
fn drift(
    records: &[protocol::record::ModuleRecord],
    q0: &[f64],
    dq0: &[f64],
    seconds: u64,
) -> (f64, f64, f64) {
    let mut plant = Plant::new(records, PlantConfig::frictionless(records), 0).unwrap();
    plant.set_state(q0, dq0).unwrap();
    let e0 = plant.energy();
    let mut worst: f64 = 0.0;
    for _ in 0..seconds * 100 {
        plant.advance(Duration::from_millis(10)).unwrap();
        worst = worst.max((plant.energy().total() - e0.total()).abs());
    }
    assert_eq!(plant.time(), Duration::from_secs(seconds));
    (e0.total(), worst, e0.kinetic)
}

/// LWA-4P assembly I swinging freely for 10 s from a fast, tilted start (kinetic energy 11.4 J
/// at the start, exchanged with potential energy as the arm swings). Measured drift with RK4 at
/// 0.2 ms: 3.4e-12 J; the bound 1e-9 J leaves a factor ~300.
#[test]
fn lwa4p_six_dof_swing_conserves_energy() {
    let records = lwa4p("I");
    let q0 = [0.3, 0.8, -0.5, 1.0, 0.4, -0.7];
    let dq0 = [1.0, -1.5, 2.0, -1.2, 1.5, 2.0];
    let (e0, worst, t0) = drift(&records, &q0, &dq0, 10);
    println!("assembly I: E0 = {e0:.6} J (kinetic {t0:.3} J), max |ΔE| over 10 s = {worst:.3e} J");
    assert!(t0 > 1.0, "the swing must actually move: kinetic {t0} J");
    assert!(worst < 1e-9, "energy drift {worst:e} J");
}

/// Random assemblies with prismatic joints, 1 s each (measured drift over 2 s ≤ 2.5e-12 J).
#[test]
fn random_assemblies_conserve_energy() {
    for seed in [3u64, 8, 21] {
        let records = random_assembly(seed, 4, true);
        let n = records.iter().filter(|r| r.joint().is_some()).count();
        let q0: Vec<f64> = (0..n).map(|j| 0.2 * j as f64 - 0.3).collect();
        let dq0: Vec<f64> = (0..n).map(|j| 0.8 - 0.3 * j as f64).collect();
        let (e0, worst, t0) = drift(&records, &q0, &dq0, 1);
        println!("random {seed}: E0 = {e0:.6} J (kinetic {t0:.3} J), max |ΔE| = {worst:.3e} J");
        assert!(worst < 1e-9 * (1.0 + t0), "seed {seed}: drift {worst:e} J");
    }
}
