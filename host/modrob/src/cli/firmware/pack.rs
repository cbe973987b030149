//! `modrob firmware pack --product-code N --version X.Y.Z [--vendor-id N] PROGRAM.bin -o OUT.img`:
//! an update image for `modrob firmware update` (and any CiA 302-3 tool writing 0x1F50:1).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

use modrob_update::{MAX_IMAGE_LEN, SoftwareId, check_image, pack};

#[derive(Debug, clap::Args)]
pub struct PackArgs {
    /// The program: the raw binary of the firmware linked for the active slot (0x08004200 on the
    /// board; e.g. from the ELF with `objcopy -O binary`).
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

pub fn run(a: PackArgs) -> anyhow::Result<ExitCode> {
    let program =
        modrob_records::input::read_limited(&a.program, MAX_IMAGE_LEN as u64, "firmware programs")
            .with_context(|| format!("reading the program {}", a.program.display()))?;
    let capacity = firmware::update::UpdateLayout::capacity(&sim::assembly::SIM_UPDATE_LAYOUT);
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
    Ok(ExitCode::SUCCESS)
}
