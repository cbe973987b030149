//! `modrob record image FILE.toml#MODULE --format hex|bin -o OUT`: a module's record region image
//! for a flasher (see [`modrob_lab::image::record_region_image`]).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Args;
use firmware::layout::{RECORD_LEN, RECORD_START};
use protocol::record::printable;

use modrob_lab::image::{self, Format};

/// The chip name probe-rs knows the board's MCU by.
pub const PROBE_RS_CHIP: &str = "STM32G474RETx";

#[derive(Debug, Args)]
#[command(after_help = "\
The image is the whole 16 KiB record region 0x0807C000..0x08080000 (both slots of the firmware's \
record store: slot 0 holds the record with sequence number 1, slot 1 is erased), written by the \
firmware's own record store code. Intel HEX carries these absolute addresses; the raw binary \
starts at 0x0807C000, so a flasher needs that base address:
  probe-rs download --chip STM32G474RETx --binary-format hex OUT.hex
  probe-rs download --chip STM32G474RETx --binary-format bin --base-address 0x0807C000 OUT.bin
Flashing it erases both slots (any record saved over CAN before is gone) and leaves the program \
untouched.")]
pub struct ImageArgs {
    /// Characterization file and module: FILE.toml#MODULE (or FILE.toml with --module NAME;
    /// without it, --modules FILE or the bundled LWA-4P file with --module NAME).
    pub spec: Option<String>,
    /// Characterization file (TOML), spelled as on the other subcommands (instead of SPEC).
    #[arg(long, conflicts_with = "spec")]
    pub modules: Option<PathBuf>,
    /// Module name, e.g. PB1.1 (instead of #MODULE).
    #[arg(long)]
    pub module: Option<String>,
    /// Output format: hex = Intel HEX at absolute addresses; bin = raw bytes from 0x0807C000.
    #[arg(long, value_enum)]
    pub format: Format,
    /// Output file (written whole or not at all).
    #[arg(short, long)]
    pub output: PathBuf,
}

/// Splits `FILE.toml#MODULE` / `FILE.toml` + `--module NAME` into file and module name.
pub fn parse_spec<'a>(
    spec: &'a str,
    module: Option<&'a str>,
) -> anyhow::Result<(&'a str, &'a str)> {
    let (file, from_spec) = match spec.rsplit_once('#') {
        Some((f, m)) => (f, Some(m)),
        None => (spec, None),
    };
    if file.is_empty() {
        anyhow::bail!("{spec:?}: no file name before '#' (expected FILE.toml#MODULE)");
    }
    match (from_spec, module) {
        (Some(""), _) => {
            anyhow::bail!("{spec:?}: empty module name after '#' (expected FILE.toml#MODULE)")
        }
        (Some(m), Some(flag)) if m != flag => anyhow::bail!(
            "{spec:?} names module {m:?} but --module names {flag:?}: give the module once"
        ),
        (Some(m), _) => Ok((file, m)),
        (None, Some(flag)) if !flag.is_empty() => Ok((file, flag)),
        (None, Some(_)) => anyhow::bail!("--module: empty module name"),
        (None, None) => {
            anyhow::bail!("{spec:?}: which module? give FILE.toml#MODULE or --module NAME")
        }
    }
}

pub fn run(a: ImageArgs) -> anyhow::Result<ExitCode> {
    let (path, module) = match &a.spec {
        Some(spec) => {
            let (file, module) = parse_spec(spec, a.module.as_deref())?;
            (PathBuf::from(file), module)
        }
        None => {
            let file = super::record::characterization(None, a.modules.clone());
            match a.module.as_deref() {
                Some(m) if !m.is_empty() => (file, m),
                Some(_) => anyhow::bail!("--module: empty module name"),
                None => anyhow::bail!(
                    "which module? give FILE.toml#MODULE, or --module NAME (with --modules FILE or \
                     the bundled LWA-4P file)"
                ),
            }
        }
    };
    let path = path.as_path();
    let (rec, bytes) = match super::record::module_record(path, module)? {
        Ok(r) => r,
        Err(code) => return Ok(code),
    };
    let region = image::record_region_image(&bytes).map_err(|e| {
        anyhow::anyhow!(
            "module {} (serial {}): record store: {e}",
            printable(&rec.name),
            rec.identity.serial
        )
    })?;
    let out = match a.format {
        Format::Hex => image::to_hex(std::slice::from_ref(&region), None)
            .map_err(|e| anyhow::anyhow!("Intel HEX: {e}"))?
            .into_bytes(),
        Format::Bin => region.data.clone(),
    };
    image::write_atomically(&a.output, &out)
        .with_context(|| format!("writing {}", a.output.display()))?;
    let end = u64::from(RECORD_START) + u64::from(RECORD_LEN);
    println!(
        "{}: record region of module {} (serial {}): {}-byte record in slot 0 (sequence 1), \
         slot 1 erased; {} bytes at {RECORD_START:#010x}..{end:#010x} ({})",
        a.output.display(),
        printable(&rec.name),
        rec.identity.serial,
        bytes.len(),
        region.data.len(),
        match a.format {
            Format::Hex => "Intel HEX",
            Format::Bin => "raw binary",
        }
    );
    println!(
        "flash with: {}",
        probe_rs_command(a.format, &a.output, RECORD_START)
    );
    Ok(ExitCode::SUCCESS)
}

/// The `probe-rs download` command that fits an image of `format` starting at `base`.
pub fn probe_rs_command(format: Format, file: &Path, base: u32) -> String {
    match format {
        Format::Hex => format!(
            "probe-rs download --chip {PROBE_RS_CHIP} --binary-format hex {}",
            file.display()
        ),
        Format::Bin => format!(
            "probe-rs download --chip {PROBE_RS_CHIP} --binary-format bin --base-address {base:#010x} {}",
            file.display()
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::parse_spec;

    #[test]
    fn specs() {
        assert_eq!(
            parse_spec("a.toml#PB1.1", None).unwrap(),
            ("a.toml", "PB1.1")
        );
        assert_eq!(parse_spec("a.toml", Some("L1")).unwrap(), ("a.toml", "L1"));
        assert_eq!(
            parse_spec("a.toml#L1", Some("L1")).unwrap(),
            ("a.toml", "L1")
        );
        assert_eq!(
            parse_spec("d#ir/a.toml#EE", None).unwrap(),
            ("d#ir/a.toml", "EE")
        );
        for (spec, module, want) in [
            ("a.toml#", None, "empty module name after '#'"),
            ("#PB1.1", None, "no file name before '#'"),
            ("a.toml", None, "which module?"),
            ("a.toml#L1", Some("L2"), "give the module once"),
            ("a.toml", Some(""), "empty module name"),
        ] {
            let e = parse_spec(spec, module).unwrap_err().to_string();
            assert!(e.contains(want), "{spec:?} {module:?}: {e}");
        }
    }
}
