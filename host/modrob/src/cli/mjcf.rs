//! `modrob mjcf`: export the synthesized arm as MJCF for MuJoCo (stdout or `-o FILE`; see [`modrob_model::mjcf`]).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use super::model::AssemblyArgs;
use modrob_model::mjcf::to_mjcf;

#[derive(Debug, clap::Args)]
pub struct MjcfArgs {
    #[command(flatten)]
    pub asm: AssemblyArgs,
    /// Output file (default: stdout).
    #[arg(short, long)]
    pub output: Option<PathBuf>,
    /// Model name (default: modrob_<assembly>).
    #[arg(long)]
    pub name: Option<String>,
}

pub fn run(args: MjcfArgs) -> anyhow::Result<ExitCode> {
    let (_, model) = args.asm.load()?;
    let name = args
        .name
        .clone()
        .unwrap_or_else(|| format!("modrob_{}", args.asm.assembly));
    let doc = to_mjcf(&model, &name);
    match &args.output {
        Some(p) => std::fs::write(p, doc).with_context(|| format!("writing {}", p.display()))?,
        None => print!("{doc}"),
    }
    Ok(ExitCode::SUCCESS)
}
