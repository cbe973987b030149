//! The seeded swarm campaign (`modrob_lab::swarm`) as a standing test: a fixed set of seeds, each
//! drawing its own assembly and fault mix (loss, corruption, duplicates, a module reboot, a
//! stuck chain line, a bad record, a record write with a flash power cut, a hostile node, host
//! stalls), commissioning and holding the arm under cyclic control; the checker outside the
//! code under test asserts the invariants of `modrob_lab::swarm` after every run.
//!
//! `MODROB_SEED=N cargo test -p tests --test swarm` replays just seed N (and prints its run).

use modrob_lab::swarm::{Outcome, run_seed, run_seeds, table};
use modrob_records::characterization::CharacterizationFile;

/// Seeds run by `cargo test` (CI).
const CI_SEEDS: u64 = 200;

fn file() -> CharacterizationFile {
    CharacterizationFile::load(&tests::lwa4p_path()).unwrap()
}

#[test]
fn swarm_seeds_hold_every_invariant() {
    let file = file();
    if let Some(seed) = std::env::var("MODROB_SEED")
        .ok()
        .and_then(|s| s.parse::<u64>().ok())
    {
        let r = run_seed(seed, &file);
        println!(
            "{}\noutcome: {}\nrecord write: {:?}",
            r.mix, r.outcome, r.record_write
        );
        assert!(r.violations.is_empty(), "{}", r.report());
        return;
    }
    let jobs = std::thread::available_parallelism().map_or(1, |n| n.get().min(2));
    let runs = run_seeds(0, CI_SEEDS, jobs, &file);
    assert_eq!(runs.len() as u64, CI_SEEDS, "every seed reported");
    println!("{}", table(&runs));
    let bad: Vec<String> = runs
        .iter()
        .filter(|r| !r.violations.is_empty())
        .map(|r| r.report())
        .collect();
    assert!(
        bad.is_empty(),
        "{} seed(s) violated invariants:\n{}",
        bad.len(),
        bad.join("\n")
    );
    // The draw gives a useful mix: plenty of clean successes and plenty of refusals/failures.
    let tracked = runs
        .iter()
        .filter(|r| r.outcome == Outcome::Tracked)
        .count();
    let setup = runs
        .iter()
        .filter(|r| matches!(r.outcome, Outcome::Setup(_)))
        .count();
    assert!(tracked >= 40, "only {tracked} of {CI_SEEDS} seeds tracked");
    assert!(
        CI_SEEDS as usize - tracked - setup >= 40,
        "only {} failures",
        CI_SEEDS as usize - tracked - setup
    );
    assert!(setup <= 10, "{setup} seeds could not build their world");
}

/// The same seed draws the same world and ends the same way.
#[test]
fn a_seed_replays_exactly() {
    let file = file();
    for seed in [3, 17] {
        let a = run_seed(seed, &file);
        let b = run_seed(seed, &file);
        assert_eq!(a.mix.to_string(), b.mix.to_string());
        assert_eq!(a.outcome, b.outcome);
        assert_eq!(a.violations, b.violations);
        assert_eq!(a.virtual_s, b.virtual_s, "seed {seed}");
    }
}

/// The checker catches a driver that keeps the old model after a record write (a deliberate
/// bug): the same seed passes without the bug and violates invariant 1 with it.
#[test]
fn checker_catches_torque_from_a_stale_model() {
    use modrob_lab::swarm::{Sabotage, run_seed_with};
    let file = file();
    let seed = (0..400)
        .find(|&s| {
            let r = run_seed(s, &file);
            r.outcome == Outcome::Tracked && r.record_write.as_deref() == Some("new (saved)")
        })
        .expect("a seed with a saved record write that then tracks");
    assert!(run_seed(seed, &file).violations.is_empty());
    let bad = run_seed_with(seed, &file, Sabotage::SkipRecommission);
    assert!(
        bad.violations.iter().any(|v| v.contains("from a model of")),
        "seed {seed}: {:?}",
        bad.violations
    );
}
