//! `modrob firmware …`: program images for a flasher, update images, and their update over CAN
//! (CiA 302-3 program download).

use std::process::ExitCode;

use clap::Subcommand;

pub mod image;
pub mod pack;
pub mod update;

#[derive(Debug, Subcommand)]
pub enum FirmwareCmd {
    /// Convert the board firmware ELF to a flashable program image (Intel HEX or raw binary).
    Image(image::ImageArgs),
    /// Update a module's firmware over CAN (stop, clear, block download, start, read-back).
    Update(update::UpdateArgs),
    /// Make an update image (header with product code, version and CRC-32) from a program binary.
    Pack(pack::PackArgs),
}

pub fn run(cmd: FirmwareCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        FirmwareCmd::Image(a) => image::run(a),
        FirmwareCmd::Update(a) => update::run(a),
        FirmwareCmd::Pack(a) => pack::run(a),
    }
}
