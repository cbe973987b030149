//! `modrob firmware …`: firmware images and their update over CAN (CiA 302-3 program download).

use clap::Subcommand;
use std::process::ExitCode;

pub mod pack;
pub mod update;

#[derive(Debug, Subcommand)]
pub enum FirmwareCmd {
    /// Update a module's firmware over CAN (stop, clear, block download, start, read-back).
    Update(update::UpdateArgs),
    /// Make an update image (header with product code, version and CRC-32) from a program binary.
    Pack(pack::PackArgs),
}

pub fn run(cmd: FirmwareCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        FirmwareCmd::Update(a) => update::run(a),
        FirmwareCmd::Pack(a) => pack::run(a),
    }
}
