//! `modrob dynamics`: evaluate the model at the states of a JSON file.
//!
//! Input: a list of `{"q", "dq", "dq_ref", "ddq"}`. Output: one object per state with `tau`
//! (modified RNEA, rigid body: `M q̈ + C(q,q̇) q̇_ref + g`), `rotor` (`k_r² I_m q̈`), `friction`
//! (`β_v q̇ + β_c sign(q̇)`), `gravity`, `mass_matrix` (rigid + rotor) and `tool_pose` (world).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::{Context, bail};
use nalgebra::DMatrix;

use super::model::AssemblyArgs;
use modrob_model::json::{DynamicsJson, StateJson, rows, rows4};
use modrob_model::{self as m, Workspace};

#[derive(Debug, clap::Args)]
pub struct DynamicsArgs {
    #[command(flatten)]
    pub asm: AssemblyArgs,
    /// JSON list of states {"q", "dq", "dq_ref", "ddq"} (rad, rad/s, rad/s²; m for prismatic).
    #[arg(long)]
    pub states: PathBuf,
}

pub fn run(args: DynamicsArgs) -> anyhow::Result<ExitCode> {
    let (_, model) = args.asm.load()?;
    let text = modrob_records::input::read_text_limited(
        &args.states,
        modrob_records::input::MAX_JSON_BYTES,
        "JSON state files",
    )?;
    let states: Vec<StateJson> = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", args.states.display()))?;
    let n = model.dof();
    for (k, s) in states.iter().enumerate() {
        for (field, v) in [
            ("q", &s.q),
            ("dq", &s.dq),
            ("dq_ref", &s.dq_ref),
            ("ddq", &s.ddq),
        ] {
            if v.len() != n {
                bail!(
                    "{}: state {k}: `{field}` has {} entries, the assembly has {n} joints",
                    args.states.display(),
                    v.len()
                );
            }
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                bail!(
                    "{}: state {k}: `{field}[{i}]` is not finite",
                    args.states.display()
                );
            }
        }
    }
    let mut ws = Workspace::new(&model);
    let mut out = Vec::with_capacity(states.len());
    let mut mm = DMatrix::zeros(n, n);
    for s in &states {
        let mut tau = vec![0.0; n];
        m::rnea_modified(&model, &mut ws, &s.q, &s.dq, &s.dq_ref, &s.ddq, &mut tau);
        let mut g = vec![0.0; n];
        m::gravity(&model, &mut ws, &s.q, &mut g);
        m::mass_matrix(&model, &mut ws, &s.q, &mut mm);
        let pose = m::tool_pose(&model, &mut ws, &s.q);
        let joints = model.joints();
        out.push(DynamicsJson {
            tau,
            rotor: joints
                .iter()
                .zip(&s.ddq)
                .map(|(j, a)| j.rotor * a)
                .collect(),
            friction: joints
                .iter()
                .zip(&s.dq)
                .map(|(j, v)| {
                    let sign = if *v > 0.0 {
                        1.0
                    } else if *v < 0.0 {
                        -1.0
                    } else {
                        0.0
                    };
                    j.viscous * v + j.coulomb * sign
                })
                .collect(),
            gravity: g,
            mass_matrix: rows(&mm),
            tool_pose: rows4(&pose),
        });
    }
    println!("{}", serde_json::to_string_pretty(&out)?);
    Ok(ExitCode::SUCCESS)
}
