//! `modrob bench dynamics`: ns per call of the model algorithms, measured here and now.
//!
//! Method: the model is built through the record path (TOML → record → encode/decode → synthesis).
//! 256 random states are generated up front (fixed seed); every algorithm is warmed up, then timed
//! in 41 batches, each batch a pass over all states (repeated so that a batch lasts ≥ ~2 ms); the
//! figure is the median over batches of ns per call. `synthesis_ns` times `Model::from_records` on
//! the decoded records (including the FK consistency check). Build with `--release`.

use std::hint::black_box;
use std::process::ExitCode;
use std::time::Instant;

use nalgebra::DMatrix;
use protocol::record::JointType;
use serde::Serialize;

use crate::cli::model::AssemblyArgs;
use modrob_model::{self as m, Model, SynthesisOptions, Workspace, crba, kinematics, rnea};

#[derive(Debug, clap::Args)]
pub struct BenchDynamicsArgs {
    #[command(flatten)]
    pub asm: AssemblyArgs,
    /// Print JSON {"synthesis_ns", "rnea_ns", "rnea_modified_ns", "gravity_ns",
    /// "mass_matrix_ns", "forward_kinematics_ns", …}.
    #[arg(long)]
    pub json: bool,
}

/// Measured figures, ns per call (median of batches).
#[derive(Debug, Serialize)]
pub struct BenchResult {
    pub assembly: String,
    pub joints: usize,
    pub modules: usize,
    pub synthesis_ns: f64,
    pub rnea_ns: f64,
    pub rnea_modified_ns: f64,
    pub gravity_ns: f64,
    pub coriolis_ns: f64,
    /// The algorithm behind `model::mass_matrix` (CRBA).
    pub mass_matrix_ns: f64,
    pub mass_matrix_crba_ns: f64,
    pub mass_matrix_rnea_columns_ns: f64,
    pub forward_kinematics_ns: f64,
    pub tool_jacobian_ns: f64,
    /// The fastest batch of each figure, ns per call, by the figure's name without `_ns`
    /// (a load-robust companion of the medians on a shared machine).
    pub best_batch_ns: std::collections::BTreeMap<&'static str, f64>,
    pub release_build: bool,
}

const STATES: usize = 256;
/// The figures in the order they are timed (keys of `best_batch_ns`).
const FIGURES: [&str; 10] = [
    "synthesis",
    "rnea",
    "rnea_modified",
    "gravity",
    "coriolis",
    "mass_matrix_crba",
    "mass_matrix_rnea_columns",
    "mass_matrix",
    "forward_kinematics",
    "tool_jacobian",
];
const BATCHES: usize = 41;

/// splitmix64 → uniform [-1, 1).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        (z >> 11) as f64 / (1u64 << 52) as f64 - 1.0
    }
}

/// Median over batches of ns per call of `f(state index)`; the fastest batch goes to `best`.
fn time_it(best: &mut Vec<f64>, mut f: impl FnMut(usize)) -> f64 {
    // Warm up and size the batch to ≥ ~2 ms.
    let t0 = Instant::now();
    for k in 0..STATES {
        f(k);
    }
    let one_pass = t0.elapsed().as_secs_f64();
    let passes = ((2e-3 / one_pass.max(1e-9)).ceil() as usize).clamp(1, 10_000);
    let mut per_call: Vec<f64> = (0..BATCHES)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..passes {
                for k in 0..STATES {
                    f(k);
                }
            }
            t.elapsed().as_nanos() as f64 / (passes * STATES) as f64
        })
        .collect();
    per_call.sort_by(f64::total_cmp);
    best.push(per_call[0]);
    per_call[BATCHES / 2]
}

pub fn run(args: BenchDynamicsArgs) -> anyhow::Result<ExitCode> {
    let (records, model) = args.asm.load()?;
    let opts = SynthesisOptions {
        warn_on_inconsistency: args.asm.allow_inconsistent,
        ..SynthesisOptions::default()
    };
    let n = model.dof();
    let mut rng = Rng(0x5EED);
    let mut gen_states = |scale: f64| -> Vec<Vec<f64>> {
        (0..STATES)
            .map(|_| {
                model
                    .dh()
                    .iter()
                    .map(|r| match r.joint {
                        JointType::Revolute => 3.1 * scale * rng.next(),
                        JointType::Prismatic => 0.1 * scale * rng.next(),
                    })
                    .collect()
            })
            .collect()
    };
    let qs = gen_states(1.0);
    let dqs = gen_states(1.0);
    let dqrs = gen_states(1.0);
    let ddqs = gen_states(2.0);
    let mut ws = Workspace::new(&model);
    let mut tau = vec![0.0; n];
    let mut mm = DMatrix::zeros(n, n);
    let mut jac = DMatrix::zeros(6, n);
    let mut best = Vec::new();

    let synthesis_ns = {
        let f = |_k: usize| {
            let built = Model::from_records(black_box(&records), &opts);
            black_box(&built);
        };
        // Synthesis is slower per call: time it over fewer repetitions per batch.
        let t0 = Instant::now();
        f(0);
        let one = t0.elapsed().as_secs_f64();
        let reps = ((1e-3 / one.max(1e-9)).ceil() as usize).clamp(1, 10_000);
        let mut v: Vec<f64> = (0..BATCHES)
            .map(|_| {
                let t = Instant::now();
                for k in 0..reps {
                    f(k);
                }
                t.elapsed().as_nanos() as f64 / reps as f64
            })
            .collect();
        v.sort_by(f64::total_cmp);
        best.push(v[0]);
        v[BATCHES / 2]
    };
    let rnea_ns = time_it(&mut best, |k| {
        rnea::rnea(
            &model,
            &mut ws,
            black_box(&qs[k]),
            &dqs[k],
            &ddqs[k],
            &mut tau,
        );
        black_box(&tau);
    });
    let rnea_modified_ns = time_it(&mut best, |k| {
        rnea::rnea_modified(
            &model,
            &mut ws,
            black_box(&qs[k]),
            &dqs[k],
            &dqrs[k],
            &ddqs[k],
            &mut tau,
        );
        black_box(&tau);
    });
    let gravity_ns = time_it(&mut best, |k| {
        rnea::gravity(&model, &mut ws, black_box(&qs[k]), &mut tau);
        black_box(&tau);
    });
    let coriolis_ns = time_it(&mut best, |k| {
        rnea::coriolis(&model, &mut ws, black_box(&qs[k]), &dqs[k], &mut tau);
        black_box(&tau);
    });
    let mass_matrix_crba_ns = time_it(&mut best, |k| {
        crba::mass_matrix_crba(&model, &mut ws, black_box(&qs[k]), &mut mm);
        black_box(&mm);
    });
    let mass_matrix_rnea_columns_ns = time_it(&mut best, |k| {
        rnea::mass_matrix_rnea(&model, &mut ws, black_box(&qs[k]), &mut mm);
        black_box(&mm);
    });
    let mass_matrix_ns = time_it(&mut best, |k| {
        m::mass_matrix(&model, &mut ws, black_box(&qs[k]), &mut mm);
        black_box(&mm);
    });
    let forward_kinematics_ns = time_it(&mut best, |k| {
        kinematics::forward_kinematics(&model, &mut ws, black_box(&qs[k]));
        black_box(&ws);
    });
    let tool_jacobian_ns = time_it(&mut best, |k| {
        kinematics::tool_jacobian(&model, &mut ws, black_box(&qs[k]), &mut jac);
        black_box(&jac);
    });
    let r = BenchResult {
        assembly: args.asm.assembly.clone(),
        joints: n,
        modules: records.len(),
        synthesis_ns,
        rnea_ns,
        rnea_modified_ns,
        gravity_ns,
        coriolis_ns,
        mass_matrix_ns,
        mass_matrix_crba_ns,
        mass_matrix_rnea_columns_ns,
        forward_kinematics_ns,
        tool_jacobian_ns,
        best_batch_ns: FIGURES.iter().copied().zip(best.iter().copied()).collect(),
        release_build: !cfg!(debug_assertions),
    };
    if !r.release_build {
        eprintln!("warning: debug build; figures are meaningless, use `cargo run --release`");
    }
    if args.json {
        println!("{}", serde_json::to_string_pretty(&r)?);
    } else {
        println!(
            "assembly {} ({} modules, {} joints), ns per call over {STATES} random states: median of {BATCHES} batches (fastest batch):",
            r.assembly, r.modules, r.joints
        );
        for ((k, v), b) in [
            ("synthesis", r.synthesis_ns),
            ("rnea", r.rnea_ns),
            ("rnea_modified", r.rnea_modified_ns),
            ("gravity", r.gravity_ns),
            ("coriolis", r.coriolis_ns),
            ("mass_matrix_crba", r.mass_matrix_crba_ns),
            ("mass_matrix_rnea_columns", r.mass_matrix_rnea_columns_ns),
            ("mass_matrix (crba)", r.mass_matrix_ns),
            ("forward_kinematics", r.forward_kinematics_ns),
            ("tool_jacobian", r.tool_jacobian_ns),
        ]
        .iter()
        .zip(&best)
        {
            println!("  {k:<26} {v:>10.1}  ({b:.1})");
        }
    }
    Ok(ExitCode::SUCCESS)
}
