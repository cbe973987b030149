//! `modrob urdf`: export the synthesized arm as URDF (stdout or `-o FILE`): links named by
//! their modules, visual and collision primitives, the records' limits, a `<ros2_control>` block
//! ([`modrob_model::urdf`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::model::AssemblyArgs;
use modrob_model::urdf::{UrdfOptions, to_urdf_with};

/// The arguments of a model export (`modrob urdf`, `modrob mjcf`).
#[derive(Debug, clap::Args)]
pub struct UrdfArgs {
    #[command(flatten)]
    pub asm: AssemblyArgs,
    /// Output file (default: stdout).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Robot / model name (default: modrob_<assembly>).
    #[arg(long)]
    pub name: Option<String>,
}

impl UrdfArgs {
    /// `--name`, or `modrob_<assembly>`.
    pub fn name(&self) -> String {
        self.name
            .clone()
            .unwrap_or_else(|| format!("modrob_{}", self.asm.assembly))
    }

    /// Writes `doc` to `--output`, or to stdout.
    pub fn emit(&self, doc: &str) -> anyhow::Result<ExitCode> {
        match &self.output {
            Some(p) => {
                std::fs::write(p, doc).with_context(|| format!("writing {}", p.display()))?
            }
            None => print!("{doc}"),
        }
        Ok(ExitCode::SUCCESS)
    }
}

pub fn run(args: UrdfArgs) -> anyhow::Result<ExitCode> {
    let (_, model) = args.asm.load()?;
    let name = args.name();
    let doc = to_urdf_with(
        &model,
        &UrdfOptions {
            name,
            placeholder_velocity_limit: Some(
                modrob_records::characterization::DEFAULT_VELOCITY_LIMIT,
            ),
        },
    );
    args.emit(&doc)
}
