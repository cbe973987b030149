//! `modrob mjcf`: export the synthesized arm as MJCF for MuJoCo (stdout or `-o FILE`; see
//! [`modrob_model::mjcf`]). Same arguments as `modrob urdf`.

use std::process::ExitCode;

use modrob_model::mjcf::to_mjcf;

pub use super::urdf::UrdfArgs as MjcfArgs;

pub fn run(args: MjcfArgs) -> anyhow::Result<ExitCode> {
    let (_, model) = args.asm.load()?;
    args.emit(&to_mjcf(&model, &args.name()))
}
