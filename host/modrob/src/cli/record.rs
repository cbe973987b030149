//! `modrob record check|encode|decode|image`: characterization files and encoded module records;
//! `modrob record read|write|backup|restore`: records over the bus (`super::record_bus`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;
use clap::Subcommand;
use protocol::record::{self, ModuleBody, ModuleRecord, Part, printable};

use modrob_records::characterization::{
    CharacterizationError, CharacterizationFile, record_to_toml_json,
};

#[derive(Debug, Subcommand)]
pub enum RecordCmd {
    /// Validate every module and assembly of a characterization file (one line per problem).
    Check {
        /// Characterization file (TOML); default: the bundled LWA-4P file.
        file: Option<PathBuf>,
        /// The same as FILE, spelled as on the other subcommands.
        #[arg(long, conflicts_with = "file")]
        modules: Option<PathBuf>,
    },
    /// Write one module's record as it is stored in the module; prints its size.
    Encode {
        /// Characterization file (TOML); default: the bundled LWA-4P file.
        file: Option<PathBuf>,
        /// The same as FILE, spelled as on the other subcommands.
        #[arg(long, conflicts_with = "file")]
        modules: Option<PathBuf>,
        /// Module name, e.g. PB1.1.
        #[arg(long)]
        module: String,
        /// Output file.
        #[arg(short, long)]
        output: PathBuf,
    },
    /// Write one module's record region image for a flasher (Intel HEX or raw binary).
    Image(super::record_image::ImageArgs),
    /// Decode and print an encoded record.
    Decode {
        file: PathBuf,
        /// Print JSON with the characterization file's field names.
        #[arg(long)]
        json: bool,
    },
    /// Read module records over the bus and print them (or write them) as a characterization file.
    Read(super::record_bus::ReadArgs),
    /// Write one module's record over the bus: validate, unlock, download, save, read back, lock.
    Write(super::record_bus::WriteArgs),
    /// Read every module's record over the bus into DIR, one file per module named by serial.
    Backup(super::record_bus::BackupArgs),
    /// Write the records of DIR (`record backup`) back to the modules with their serials.
    Restore(super::record_bus::RestoreArgs),
}

pub fn run(cmd: RecordCmd) -> anyhow::Result<ExitCode> {
    match cmd {
        RecordCmd::Check { file, modules } => check(&characterization(file, modules)),
        RecordCmd::Encode {
            file,
            modules,
            module,
            output,
        } => encode(&characterization(file, modules), &module, &output),
        RecordCmd::Decode { file, json } => decode(&file, json),
        RecordCmd::Image(a) => super::record_image::run(a),
        RecordCmd::Read(a) => super::record_bus::read(a),
        RecordCmd::Write(a) => super::record_bus::write(a),
        RecordCmd::Backup(a) => super::record_bus::backup(a),
        RecordCmd::Restore(a) => super::record_bus::restore(a),
    }
}

/// The characterization file given positionally or by `--modules`; default: the bundled one.
pub(crate) fn characterization(file: Option<PathBuf>, modules: Option<PathBuf>) -> PathBuf {
    file.or(modules)
        .unwrap_or_else(modrob_records::default_modules)
}

/// Upload time of `len` bytes by expedited-less segmented SDO at 1 Mbit/s, µs: initiate request +
/// response, ⌈len/7⌉ segments each answered by the server, 8-byte frames of 111..135 bit.
fn upload_micros(len: usize) -> (f64, f64) {
    let frames = 2 + 2 * len.div_ceil(7);
    (frames as f64 * 111.0, frames as f64 * 135.0)
}

pub(crate) fn load(file: &Path) -> Result<CharacterizationFile, ExitCode> {
    match CharacterizationFile::load(file) {
        Ok(f) => Ok(f),
        Err(e) => {
            report(file, &e);
            Err(ExitCode::FAILURE)
        }
    }
}

fn report(file: &Path, e: &CharacterizationError) {
    match e {
        CharacterizationError::Invalid { .. } | CharacterizationError::Schema { .. } => {
            for p in e.problems() {
                eprintln!("{}: {p}", file.display());
            }
        }
        other => eprintln!("error: {other}"),
    }
}

/// Module `module` of the characterization file `file`, validated again, and its encoded bytes:
/// what `record encode` and `record image` write. `Ok(Err(code))`: the file was refused (its
/// problems are printed).
pub(crate) fn module_record(
    file: &Path,
    module: &str,
) -> anyhow::Result<Result<(ModuleRecord, Vec<u8>), ExitCode>> {
    let f = match load(file) {
        Ok(f) => f,
        Err(code) => return Ok(Err(code)),
    };
    let Some(rec) = f.module(module) else {
        let names: Vec<&str> = f.modules().iter().map(|m| m.name.as_str()).collect();
        anyhow::bail!(
            "{}: no module named {module:?} (the file has: {})",
            file.display(),
            names.join(", ")
        );
    };
    // `load` validated every record; validate again so no command ever writes an invalid one.
    record::validate_within(rec, &f.plausibility())
        .map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    let bytes = encoded(rec)?;
    Ok(Ok((rec.clone(), bytes)))
}

pub(crate) fn encoded(rec: &ModuleRecord) -> anyhow::Result<Vec<u8>> {
    let mut buf = [0u8; record::MAX_ENCODED_LEN];
    let n = record::encode(rec, &mut buf).with_context(|| {
        format!(
            "encoding module {} (serial {})",
            printable(&rec.name),
            rec.identity.serial
        )
    })?;
    Ok(buf[..n].to_vec())
}

fn check(file: &Path) -> anyhow::Result<ExitCode> {
    let f = match load(file) {
        Ok(f) => f,
        Err(code) => return Ok(code),
    };
    println!(
        "{}: {} modules, {} assemblies, all valid",
        file.display(),
        f.modules().len(),
        f.assemblies().len()
    );
    for m in f.modules() {
        let len = encoded(&m.record)?.len();
        let (lo, hi) = upload_micros(len);
        println!(
            "  {:<16} serial {:>6}  {:<12} {:>3} bytes  SDO upload at 1 Mbit/s {:.2}-{:.2} ms",
            printable(&m.name).to_string(),
            m.record.identity.serial,
            format!("{:?}", m.record.kind()),
            len,
            lo / 1000.0,
            hi / 1000.0
        );
    }
    for a in f.assemblies() {
        let joints = a
            .modules
            .iter()
            .filter(|m| f.module(m).is_some_and(|r| r.joint().is_some()))
            .count();
        println!(
            "  assembly {:<8} {} modules, {} joints: {}",
            a.name,
            a.modules.len(),
            joints,
            a.modules.join(" ")
        );
        // Every record of the assembly through encode → decode, as the host will receive it.
        f.assembly(&a.name)?;
    }
    Ok(ExitCode::SUCCESS)
}

fn encode(file: &Path, module: &str, output: &Path) -> anyhow::Result<ExitCode> {
    let (rec, bytes) = match module_record(file, module)? {
        Ok(r) => r,
        Err(code) => return Ok(code),
    };
    std::fs::write(output, &bytes).with_context(|| format!("writing {}", output.display()))?;
    println!(
        "{}: module {} (serial {}): {} bytes",
        output.display(),
        printable(&rec.name),
        rec.identity.serial,
        bytes.len()
    );
    Ok(ExitCode::SUCCESS)
}

fn decode(file: &Path, json: bool) -> anyhow::Result<ExitCode> {
    // At most the record's maximum size (+1 to tell a longer file): `/dev/zero` or a 2 GB file are
    // refused after reading MAX_ENCODED_LEN + 1 bytes.
    let bytes = modrob_records::input::read_limited(
        file,
        modrob_records::input::MAX_RECORD_FILE_BYTES,
        "an encoded module record (its maximum encoded size)",
    )?;
    let rec = record::decode(&bytes).map_err(|e| anyhow::anyhow!("{}: {e}", file.display()))?;
    if json {
        println!(
            "{}",
            serde_json::to_string_pretty(&record_to_toml_json(&rec))?
        );
    } else {
        print_text(&rec, bytes.len());
    }
    let mut problems = Vec::new();
    record::validate_each(&rec, |e| problems.push(e));
    if problems.is_empty() {
        return Ok(ExitCode::SUCCESS);
    }
    for p in problems {
        eprintln!("{}: {p}", file.display());
    }
    Ok(ExitCode::FAILURE)
}

fn print_part(label: &str, p: &Part) {
    let k = &p.kinematics;
    let m = &p.mass;
    let i = &m.inertia;
    println!(
        "  [{label}] a {} m, alpha {} rad, p {} m, n {} m, delta {} rad",
        k.a, k.alpha, k.p, k.n, k.delta
    );
    println!("  [{label}] mass {} kg, com {:?} m", m.mass, m.com);
    println!(
        "  [{label}] inertia kg*m^2: xx {} yy {} zz {} xy {} xz {} yz {}",
        i.xx, i.yy, i.zz, i.xy, i.xz, i.yz
    );
}

fn print_text(rec: &ModuleRecord, len: usize) {
    let id = &rec.identity;
    println!(
        "module {} (serial {}), kind {:?}, record version {}, {len} bytes",
        printable(&rec.name),
        id.serial,
        rec.kind(),
        record::RECORD_VERSION
    );
    println!(
        "  identity: vendor_id 0x{:08x}, product_code 0x{:08x}, revision {}",
        id.vendor_id, id.product_code, id.revision
    );
    match &rec.body {
        ModuleBody::Joint(j) => {
            print_part("proximal", &j.proximal);
            let d = &j.joint;
            println!("  [joint] {:?}, delta {} rad", d.joint_type, d.delta);
            println!(
                "  [joint] limits: position [{}, {}], velocity {}, torque {}, current {} A, rated torque {}",
                d.lower_limit,
                d.upper_limit,
                d.velocity_limit,
                d.torque_limit,
                d.current_limit,
                d.rated_torque
            );
            println!(
                "  [joint] rotor inertia {} kg*m^2, gear ratio {}, torque constant {} N*m/A, friction viscous {} coulomb {}",
                d.rotor_inertia,
                d.gear_ratio,
                d.torque_constant,
                d.viscous_friction,
                d.coulomb_friction
            );
            print_part("distal", &j.distal);
        }
        ModuleBody::Link(l) | ModuleBody::EndEffector(l) => {
            println!(
                "  [link] a {} m, alpha {} rad, p {} m, n {} m, delta_in {} rad, delta_out {} rad",
                l.a, l.alpha, l.p, l.n, l.delta_in, l.delta_out
            );
            let m = &l.mass;
            let i = &m.inertia;
            println!("  [link] mass {} kg, com {:?} m", m.mass, m.com);
            println!(
                "  [link] inertia kg*m^2: xx {} yy {} zz {} xy {} xz {} yz {}",
                i.xx, i.yy, i.zz, i.xy, i.xz, i.yz
            );
        }
    }
}
