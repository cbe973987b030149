//! `modrob firmware image ELF --format hex|bin -o OUT`: the flash contents of a firmware ELF.
//!
//! One image serves every module type: the board binary reads its kind (joint, link, end
//! effector) from its record at boot, so what makes a module a particular one is its record
//! image (`modrob record image`), not its program.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;

use crate::cli::record_image::probe_rs_command;
use modrob_lab::image::{self, Format};

/// Largest ELF read, bytes (the board's whole flash is 512 KiB; a debug-info ELF is larger).
const MAX_ELF_BYTES: u64 = 256 * 1024 * 1024;

#[derive(Debug, Args)]
#[command(after_help = "\
The image holds every loadable ELF segment with contents at its load address (.vector_table, \
.text, .rodata and the initial values of .data), gaps filled with 0xFF. Intel HEX carries the \
absolute addresses (and the entry point); the raw binary starts at the lowest load address \
(0x08008200 for the board application, the active slot's program; 0x08000000 for the \
bootloader), printed after writing, which a flasher needs:
  probe-rs download --chip STM32G474RETx --binary-format hex OUT.hex
  probe-rs download --chip STM32G474RETx --binary-format bin --base-address 0x08008200 OUT.bin
The application runs behind the bootloader, which starts it only with its image header in front \
(0x08008000): provision the active slot with `modrob firmware pack` output instead of the bare \
program (see `modrob firmware pack --help`).
A segment outside the flash or over the record region 0x0807C000..0x08080000 is refused: \
flashing the program never touches the module's record.")]
pub struct ImageArgs {
    /// The firmware ELF, e.g. target/thumbv7em-none-eabihf/release/firmware.
    pub elf: PathBuf,
    /// Output format: hex = Intel HEX at absolute addresses; bin = raw bytes from the base address.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output file (written whole or not at all).
    #[arg(short, long)]
    pub output: PathBuf,
}

pub fn run(a: ImageArgs) -> anyhow::Result<ExitCode> {
    let elf = modrob_records::input::read_limited(&a.elf, MAX_ELF_BYTES, "firmware ELF files")?;
    let chunks =
        image::elf_flash_chunks(&elf).map_err(|e| anyhow::anyhow!("{}: {e}", a.elf.display()))?;
    let (base, bin) = image::to_bin(&chunks);
    let out = match a.format {
        Format::Hex => image::to_hex(&chunks, image::elf_entry(&elf))
            .map_err(|e| anyhow::anyhow!("Intel HEX: {e}"))?
            .into_bytes(),
        Format::Bin => bin.clone(),
    };
    image::write_atomically(&a.output, &out)
        .with_context(|| format!("writing {}", a.output.display()))?;
    let end = u64::from(base) + bin.len() as u64;
    println!(
        "{}: program image, {} segment(s), {} bytes at {base:#010x}..{end:#010x} ({})",
        a.output.display(),
        chunks.len(),
        bin.len(),
        match a.format {
            Format::Hex => "Intel HEX",
            Format::Bin => "raw binary",
        }
    );
    println!(
        "flash with: {}",
        probe_rs_command(a.format, &a.output, base)
    );
    Ok(ExitCode::SUCCESS)
}
