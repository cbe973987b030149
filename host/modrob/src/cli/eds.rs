//! `modrob eds --modules FILE.toml --module NAME`: the module's EDS (CiA 306), generated from the
//! object table of the module's device profile ([`protocol::profile::DeviceProfile::objects`]: a
//! joint's CiA 402 table, or a link's / end effector's generic one — the table the firmware's SDO
//! server checks every access against) and the module's identity from the characterization file.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use protocol::profile::DeviceProfile;
use protocol::record::{ModuleKind, ModuleRecord};

use modrob_canopen::eds::{EdsDeviceInfo, write_eds};
use modrob_records::characterization::CharacterizationFile;

#[derive(Debug, clap::Args)]
pub struct EdsArgs {
    /// Characterization file (TOML); default: the bundled LWA-4P file.
    #[arg(long, default_value = modrob_records::BUNDLED_LWA4P_NAME)]
    pub modules: PathBuf,
    /// Module name, e.g. PB1.1.
    #[arg(long)]
    pub module: String,
    /// Write to this file instead of standard output.
    #[arg(short, long)]
    pub output: Option<PathBuf>,
}

/// The EDS device data of a module. The dates are fixed (the EDS describes the firmware's
/// dictionary, not the moment it was printed), so the output is reproducible.
pub fn device_info(rec: &ModuleRecord) -> EdsDeviceInfo {
    let kind = match rec.kind() {
        ModuleKind::Joint => "joint module",
        ModuleKind::Link => "link module",
        ModuleKind::EndEffector => "end-effector module",
    };
    let pdos = u8::from(DeviceProfile::of(Some(rec.kind())).has_pdos());
    EdsDeviceInfo {
        file_name: format!("{}.eds", rec.name),
        description: format!(
            "modrob {kind} {} (serial {})",
            rec.name, rec.identity.serial
        ),
        created_by: "modrob eds".into(),
        creation_date: "01-01-2026".into(),
        creation_time: "12:00PM".into(),
        vendor_name: "modrob".into(),
        vendor_number: rec.identity.vendor_id,
        product_name: format!("modrob {kind}"),
        product_number: rec.identity.product_code,
        revision_number: rec.identity.revision,
        order_code: rec.name.to_string(),
        baud_rates_kbit: vec![1000],
        nr_rx_pdo: pdos,
        nr_tx_pdo: pdos,
        lss_supported: true,
    }
}

/// The EDS text of `module` in `file`.
pub fn eds_text(file: &Path, module: &str) -> anyhow::Result<String> {
    let f = CharacterizationFile::load(file)?;
    let Some(rec) = f.module(module) else {
        let names: Vec<&str> = f.modules().iter().map(|m| m.name.as_str()).collect();
        anyhow::bail!(
            "{}: no module named {module:?} (the file has: {})",
            file.display(),
            names.join(", ")
        );
    };
    let objects = DeviceProfile::of(Some(rec.kind())).objects();
    Ok(write_eds(&device_info(rec), objects))
}

pub fn run(args: EdsArgs) -> anyhow::Result<ExitCode> {
    let text = eds_text(&args.modules, &args.module)?;
    match &args.output {
        Some(p) => {
            std::fs::write(p, &text).map_err(|e| anyhow::anyhow!("writing {}: {e}", p.display()))?
        }
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}
