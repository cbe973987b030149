//! `modrob dynamics`: evaluate the model at the states of a JSON file.
//!
//! Input: a list of `{"q", "dq", "dq_ref", "ddq"}` (missing velocities and accelerations are
//! zero), from a file or, with `--states -`, standard input. Output: one object per state with `tau`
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
    /// JSON list of states {"q", "dq", "dq_ref", "ddq"} (rad, rad/s, rad/s²; m for prismatic);
    /// a missing "dq", "dq_ref" or "ddq" is zero (q-only states: gravity, mass matrix, pose).
    /// `-` reads standard input.
    #[arg(long)]
    pub states: PathBuf,
}

/// One state as given: only `q` is required.
#[derive(Debug, serde::Deserialize)]
#[serde(deny_unknown_fields)]
struct StateInput {
    q: Vec<f64>,
    dq: Option<Vec<f64>>,
    dq_ref: Option<Vec<f64>>,
    ddq: Option<Vec<f64>>,
}

/// The states text of `path` (`-`: standard input), at most [`MAX_JSON_BYTES`] bytes.
///
/// [`MAX_JSON_BYTES`]: modrob_records::input::MAX_JSON_BYTES
fn states_text(path: &std::path::Path) -> anyhow::Result<String> {
    let limit = modrob_records::input::MAX_JSON_BYTES;
    if path != std::path::Path::new("-") {
        return Ok(modrob_records::input::read_text_limited(
            path,
            limit,
            "JSON state files",
        )?);
    }
    use std::io::Read;
    let mut buf = Vec::new();
    std::io::stdin()
        .lock()
        .take(limit + 1)
        .read_to_end(&mut buf)
        .context("reading states from standard input")?;
    if buf.len() as u64 > limit {
        bail!("standard input: longer than {limit} bytes, the limit for JSON state files; refused");
    }
    String::from_utf8(buf).map_err(|e| {
        anyhow::anyhow!(
            "standard input: not UTF-8 text: invalid byte at offset {}",
            e.utf8_error().valid_up_to()
        )
    })
}

pub fn run(args: DynamicsArgs) -> anyhow::Result<ExitCode> {
    let (_, model) = args.asm.load()?;
    let text = states_text(&args.states)?;
    let input: Vec<StateInput> = serde_json::from_str(&text)
        .with_context(|| format!("parsing {}", args.states.display()))?;
    let n = model.dof();
    let states: Vec<StateJson> = input
        .into_iter()
        .map(|s| StateJson {
            dq: s.dq.unwrap_or_else(|| vec![0.0; n]),
            dq_ref: s.dq_ref.unwrap_or_else(|| vec![0.0; n]),
            ddq: s.ddq.unwrap_or_else(|| vec![0.0; n]),
            q: s.q,
        })
        .collect();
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
