//! `modrob bench control`: ns per control cycle of each law on the 6-DoF LWA-4P (assembly I,
//! model built through the record path), and simulated seconds per wall second of the direct
//! plant mode ([`modrob_lab::experiment::run`]).
//!
//! Method: 256 states along the paper's trajectory with small deterministic offsets (position
//! ±10 mrad, velocity ±0.1 rad/s) are generated up front; each law is warmed up, then timed in
//! 41 batches of passes over all states (≥ ~2 ms per batch); the figure is the median over
//! batches of ns per `Controller::update` (the "best" list holds the fastest batch of each).
//! `control_step_ns` times the whole host cycle of the experiments (trajectory sample + Kalman
//! filter + PBAFC). The plant figure is one 20 s PBAFC run of assembly I at 500 Hz with 10 RK4
//! steps per period. Build with `--release`.

use std::hint::black_box;
use std::path::PathBuf;
use std::process::ExitCode;
use std::sync::Arc;
use std::time::Instant;

use serde::Serialize;

use modrob_lab::experiment::{self, ControlStep, ControllerChoice, ExperimentSpec, step};
use modrob_model::control::{Measured, PaperTrajectory, Reference};
use modrob_model::{Model, ModelDynamics, SynthesisOptions};

#[derive(Debug, clap::Args)]
pub struct BenchControlArgs {
    /// Characterization file (TOML); default: the bundled LWA-4P file.
    #[arg(long)]
    pub modules: Option<PathBuf>,
    /// Assembly (default I, 6 joints).
    #[arg(long, default_value = "I")]
    pub assembly: String,
    /// Print JSON.
    #[arg(long)]
    pub json: bool,
}

/// Measured figures.
#[derive(Debug, Serialize)]
pub struct BenchControlResult {
    pub assembly: String,
    pub joints: usize,
    /// Median ns per `update` of `id`, `pb`, `pbafc`, `pid`.
    pub id_ns: f64,
    pub pb_ns: f64,
    pub pbafc_ns: f64,
    pub pid_ns: f64,
    /// Median ns per Kalman filter update (all joints).
    pub kalman_ns: f64,
    /// Median ns per full host cycle of the experiments (`ControlStep::step`, PBAFC + Kalman).
    pub control_step_ns: f64,
    /// Fastest batch per item, ns, by name: `{"id", "pb", "pbafc", "pid", "kalman",
    /// "control_step"}`.
    pub best_batch_ns: std::collections::BTreeMap<&'static str, f64>,
    /// Direct plant mode: simulated seconds per wall second (20 s PBAFC run).
    pub direct_sim_s_per_wall_s: f64,
    /// Its RK4 steps per wall second.
    pub direct_plant_steps_per_s: f64,
    /// Full stack (commissioning + SYNC/PDO, every module's firmware in the loop): simulated
    /// seconds per wall second of the same 20 s PBAFC run (control loop only).
    pub full_stack_sim_s_per_wall_s: f64,
    pub release_build: bool,
}

const STATES: usize = 256;
const BATCHES: usize = 41;

/// Median and best ns per call of `f(i)` over the prepared states.
fn time(mut f: impl FnMut(usize)) -> (f64, f64) {
    for i in 0..STATES * 4 {
        f(i % STATES);
    }
    let t0 = Instant::now();
    for i in 0..STATES {
        f(i);
    }
    let pass = t0.elapsed().as_secs_f64().max(1e-9);
    let reps = ((2e-3 / pass).ceil() as usize).max(1);
    let mut per: Vec<f64> = (0..BATCHES)
        .map(|_| {
            let t = Instant::now();
            for _ in 0..reps {
                for i in 0..STATES {
                    f(i);
                }
            }
            t.elapsed().as_secs_f64() * 1e9 / (reps * STATES) as f64
        })
        .collect();
    per.sort_by(f64::total_cmp);
    (per[BATCHES / 2], per[0])
}

pub fn run(a: BenchControlArgs) -> anyhow::Result<ExitCode> {
    let path = a
        .modules
        .clone()
        .unwrap_or_else(crate::cli::model::default_modules);
    let spec = ExperimentSpec::from_file(&path, &a.assembly, ControllerChoice::Pbafc)?;
    let served = experiment::served_records(&spec.records)?;
    let model = Arc::new(Model::from_records(&served, &SynthesisOptions::default())?);
    let n = model.dof();
    let joints = model.joint_params();

    // States: trajectory samples with deterministic offsets.
    let traj = PaperTrajectory::new(n);
    let mut q = vec![vec![0.0; n]; STATES];
    let mut dq = q.clone();
    let (mut qd, mut dqd, mut ddqd) = (q.clone(), q.clone(), q.clone());
    for k in 0..STATES {
        let t = 20.0 * k as f64 / STATES as f64;
        traj.sample(t, &mut qd[k], &mut dqd[k], &mut ddqd[k]);
        for j in 0..n {
            let s = (((k * 7 + j * 13) % 17) as f64 / 8.0) - 1.0;
            q[k][j] = qd[k][j] + 0.01 * s;
            dq[k][j] = dqd[k][j] - 0.1 * s;
        }
    }
    let mut dynamics = ModelDynamics::new(model.clone());
    let mut tau = vec![0.0; n];
    let mut figures = Vec::new();
    for c in [
        ControllerChoice::Id,
        ControllerChoice::Pb,
        ControllerChoice::Pbafc,
        ControllerChoice::Pid,
    ] {
        let mut s = spec.clone();
        s.controller = c;
        let mut ctl = step::build_controller(&s, &joints)?;
        figures.push(time(|i| {
            let state = Measured {
                q: &q[i],
                dq: &dq[i],
            };
            let r = Reference {
                q: &qd[i],
                dq: &dqd[i],
                ddq: &ddqd[i],
            };
            let res = ctl.update(&mut dynamics, black_box(&state), &r, 0.002, &mut tau);
            black_box((&res, &tau));
        }));
    }
    let plant = experiment::build_plant(&spec)?;
    let resolution: Vec<f64> = (0..n).map(|j| plant.encoder_resolution(j)).collect();
    let mut kalman = modrob_model::control::KinematicKalmanFilter::new(
        0.002,
        &resolution
            .iter()
            .map(|&r| modrob_model::control::KalmanTuning::new(r, spec.kalman_jerk_psd))
            .collect::<Vec<_>>(),
    )?;
    figures.push(time(|i| {
        let res = kalman.update(black_box(&q[i]));
        black_box((&res, kalman.velocity()));
    }));
    let mut cs = ControlStep::new(&spec, model.clone(), &resolution, 0.0)?;
    let mut t = 0.0;
    figures.push(time(|i| {
        t += 0.002;
        let res = cs.step(t, black_box(&q[i]), None, &mut tau);
        black_box((&res, &tau));
    }));

    let mut s = spec.clone();
    s.duration_s = 20.0;
    let bar = crate::cli::progress::start("bench control: direct, full stack", 2.0 * s.duration_s);
    s.progress = bar.as_ref().map(|b| b.counter());
    let r = experiment::run(&s)?;
    let full = experiment::full::run_full(&s)?;
    drop(bar);
    let result = BenchControlResult {
        assembly: a.assembly.clone(),
        joints: n,
        id_ns: figures[0].0,
        pb_ns: figures[1].0,
        pbafc_ns: figures[2].0,
        pid_ns: figures[3].0,
        kalman_ns: figures[4].0,
        control_step_ns: figures[5].0,
        best_batch_ns: ["id", "pb", "pbafc", "pid", "kalman", "control_step"]
            .into_iter()
            .zip(figures.iter().map(|f| f.1))
            .collect(),
        direct_sim_s_per_wall_s: r.duration_s / r.wall_s.max(1e-12),
        direct_plant_steps_per_s: r.plant_steps as f64 / r.wall_s.max(1e-12),
        full_stack_sim_s_per_wall_s: full.duration_s / full.wall_s.max(1e-12),
        release_build: !cfg!(debug_assertions),
    };
    if a.json {
        println!("{}", serde_json::to_string(&result)?);
    } else {
        println!(
            "control cycle, assembly {} ({} joints), median ns (best batch):",
            result.assembly, n
        );
        for (name, f) in ["id", "pb", "pbafc", "pid", "kalman", "control_step"]
            .iter()
            .zip(&figures)
        {
            println!("  {name:<13} {:>9.0} ns  ({:.0})", f.0, f.1);
        }
        println!(
            "direct plant mode (PBAFC, 500 Hz, 10 RK4 steps/period): {:.1} simulated s per wall s \
             ({:.0} plant steps/s)",
            result.direct_sim_s_per_wall_s, result.direct_plant_steps_per_s
        );
        println!(
            "full stack (same run, every module's firmware on the simulated bus, SYNC/PDO): {:.1} \
             simulated s per wall s",
            result.full_stack_sim_s_per_wall_s
        );
        if !result.release_build {
            println!("(debug build: figures are not representative; use --release)");
        }
    }
    Ok(ExitCode::SUCCESS)
}
