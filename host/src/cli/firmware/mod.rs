//! `modrob firmware …`: the module firmware's program image.

use std::process::ExitCode;

use clap::Subcommand;

pub mod image;

#[derive(Debug, Subcommand)]
pub enum FirmwareCmd {
    /// Convert the board firmware ELF to a flashable program image (Intel HEX or raw binary).
    Image(image::ImageArgs),
}

pub fn run(cmd: FirmwareCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        FirmwareCmd::Image(a) => image::run(a),
    }
}
