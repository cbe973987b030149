//! `modrob firmware pack --product-code N --version X.Y.Z [--vendor-id N] PROGRAM -o OUT.img`:
//! an update image for `modrob firmware update` (and any CiA 302-3 tool writing 0x1F50:1), and
//! the active-slot image a flasher writes when provisioning (`probe-rs download --binary-format
//! bin --base-address 0x08008000 OUT.img`): the same bytes.
//!
//! PROGRAM is the board firmware ELF (its flash contents are taken as `modrob firmware image
//! --format bin` takes them, and it must be linked at the active slot's program address
//! [`firmware::layout::APP_START`]) or the raw binary that `modrob firmware image ELF --format
//! bin` wrote.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use firmware::handoff::check_vectors;
use firmware::layout::{ACTIVE_START, APP_START, BOARD_UPDATE_LAYOUT, RAM_LEN, RAM_START};

use crate::cli::record_image::probe_rs_command;
use modrob_lab::image::{self, Format};
use modrob_update::{MAX_IMAGE_LEN, SoftwareId, check_image, pack};

/// Largest ELF read, bytes (as `modrob firmware image`).
const MAX_ELF_BYTES: u64 = 256 * 1024 * 1024;

#[derive(Debug, clap::Args)]
pub struct PackArgs {
    /// The program: the board firmware ELF (linked for the active slot, 0x08008200), or its raw
    /// binary from `modrob firmware image ELF --format bin`.
    pub program: PathBuf,
    /// Product code the image is for (0x1018:2 of the modules it may go to; decimal or 0x hex).
    #[arg(long, value_parser = parse_u32)]
    pub product_code: u32,
    /// Version, MAJOR.MINOR.PATCH (served at 0x1F56:1 as major << 24 | minor << 16 | patch).
    #[arg(long)]
    pub version: SoftwareId,
    /// Vendor-ID (0x1018:1; decimal or 0x hex).
    #[arg(long, value_parser = parse_u32, default_value_t = modrob_records::characterization::DEFAULT_VENDOR_ID)]
    pub vendor_id: u32,
    /// Output file.
    #[arg(short = 'o', long)]
    pub out: PathBuf,
}

/// A u32 in decimal or `0x` hex (any value of the type).
pub fn parse_u32(s: &str) -> Result<u32, String> {
    let r = match s.trim().strip_prefix("0x") {
        Some(h) => u32::from_str_radix(h, 16).ok(),
        None => s.trim().parse().ok(),
    };
    r.ok_or_else(|| {
        format!("{s:?} is not a whole number in range 0 <= N <= 4294967295 (decimal or 0x hex)")
    })
}

/// The program bytes of `path`: an ELF's flash contents (which must start at [`APP_START`]) or
/// the file itself.
fn read_program(path: &std::path::Path) -> anyhow::Result<Vec<u8>> {
    let bytes = modrob_records::input::read_limited(path, MAX_ELF_BYTES, "firmware programs")
        .with_context(|| format!("reading the program {}", path.display()))?;
    if !bytes.starts_with(b"\x7fELF") {
        if bytes.len() > MAX_IMAGE_LEN {
            anyhow::bail!(
                "{}: {} bytes, firmware programs are at most {MAX_IMAGE_LEN}",
                path.display(),
                bytes.len()
            );
        }
        return Ok(bytes);
    }
    let chunks =
        image::elf_flash_chunks(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", path.display()))?;
    let (base, bin) = image::to_bin(&chunks);
    if base != APP_START {
        anyhow::bail!(
            "{}: ELF flash contents start at {base:#010x}, not at the active slot's program \
             {APP_START:#010x} (firmware::layout::APP_START): this is not the application linked \
             for the bootloader (the bootloader ELF, or a build with another memory.x?)",
            path.display()
        );
    }
    Ok(bin)
}

pub fn run(a: PackArgs) -> anyhow::Result<ExitCode> {
    let program = read_program(&a.program)?;
    let capacity = BOARD_UPDATE_LAYOUT.capacity();
    if program.len() as u64 > u64::from(capacity) {
        anyhow::bail!(
            "{}: program of {} bytes, a firmware slot holds {capacity}",
            a.program.display(),
            program.len()
        );
    }
    let image = pack(a.vendor_id, a.product_code, a.version, &program);
    let h = check_image(&image).context("packed image does not check")?;
    std::fs::write(&a.out, &image).with_context(|| format!("writing {}", a.out.display()))?;
    crate::outln!(
        "{}: {} bytes, program {} bytes, CRC-32 {:#010x}, vendor {:#x}, product code {}, version {}",
        a.out.display(),
        image.len(),
        h.length,
        h.crc,
        h.vendor_id,
        h.product_code,
        SoftwareId(h.software_id)
    );
    // What the board's bootloader checks before it starts the program (firmware::handoff).
    let word = |i: usize| {
        program
            .get(4 * i..4 * i + 4)
            .map(|w| u32::from_le_bytes([w[0], w[1], w[2], w[3]]))
            .unwrap_or(0)
    };
    match check_vectors(
        APP_START,
        h.length,
        [word(0), word(1)],
        &(RAM_START..RAM_START + RAM_LEN),
    ) {
        Ok(_) => crate::outln!(
            "provision the active slot with: {}",
            probe_rs_command(Format::Bin, &a.out, ACTIVE_START)
        ),
        Err(e) => eprintln!(
            "note: {} does not start with a vector table for {APP_START:#010x} ({e}): the \
             board's bootloader would not start it (a just installed one is rolled back); the \
             simulator runs any bytes",
            a.program.display()
        ),
    }
    Ok(ExitCode::SUCCESS)
}
