//! `modrob firmware update --bus ADDR --node N IMAGE [--allow-other-product]`: updates one
//! module's firmware over CAN (CiA 302-3: stop, clear, block download to 0x1F50:1, start), with
//! progress on stderr and the software identification (0x1F56:1) read back after the boot-up.

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use protocol::cob::NodeId;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};

use modrob_canopen::bus::socketcand::SocketcandBus;
use modrob_canopen::bus::{BusAddr, CanBus};
use modrob_lab::sim_bus::SimBus;
use modrob_update::{MAX_IMAGE_LEN, SoftwareId, UpdateOptions, UpdateReport, check_image, update};

#[derive(Debug, clap::Args)]
pub struct UpdateArgs {
    /// Bus: `socketcan:IFACE`, `socketcand:HOST:PORT/CHANNEL`, or `sim:FILE.toml#ASSEMBLY` (the
    /// simulated arm in this process, node-IDs 1, 2, … in chain order as after commissioning).
    #[arg(long)]
    pub bus: String,
    /// Node-ID of the module (1..=127).
    #[arg(long, value_parser = crate::cli::args::int::<u8>(1, 127, "N", ""))]
    pub node: u8,
    /// The update image (`modrob firmware pack`).
    pub image: PathBuf,
    /// Flash the image even though its product code differs from the module's 0x1018:2.
    #[arg(long)]
    pub allow_other_product: bool,
    /// Longest wait for the boot-up after start (install, trial boot, possibly rollback), ms.
    #[arg(long, default_value_t = 10_000, value_parser = crate::cli::args::ms(1, 600_000))]
    pub boot_timeout_ms: u64,
    /// Longest wait of the SDO client for the module's next frame, ms (3 tries per transfer).
    #[arg(long, default_value_t = 300, value_parser = crate::cli::args::ms(1, 600_000))]
    pub sdo_timeout_ms: u64,
    /// Simulated bus only: seed of the simulation.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Simulated bus only: the new image crashes at boot before confirming (shows the rollback).
    #[arg(long)]
    pub sim_crash: bool,
}

fn print(r: &UpdateReport) {
    crate::outln!(
        "node {} (serial {}, product code {}): firmware {} -> {}{}; {} bytes downloaded in {:.3} s, update {:.3} s bus time, {} frames sent, {} received",
        r.node,
        r.serial,
        r.product_code,
        r.old,
        r.new,
        if r.rolled_back { " (ROLLED BACK)" } else { "" },
        r.bytes,
        r.download_time.as_micros() as f64 / 1e6,
        r.total_time.as_micros() as f64 / 1e6,
        r.frames.0,
        r.frames.1
    );
}

fn run_on<B: CanBus + ?Sized>(
    bus: &mut B,
    node: NodeId,
    image: &[u8],
    opts: &UpdateOptions,
) -> anyhow::Result<ExitCode> {
    let mut last_pct = None;
    let mut progress = |sent: usize, total: usize| {
        let pct = sent * 100 / total.max(1);
        if last_pct != Some(pct) {
            last_pct = Some(pct);
            crate::errln!("download: {pct:3}% ({sent}/{total} bytes)");
        }
    };
    let r = update(bus, node, image, opts, &mut progress)?;
    print(&r);
    if r.rolled_back {
        anyhow::bail!(
            "node {}: the new image {} did not confirm; the module rolled back to {} (0x1F57:1 = {:#010x})",
            r.node,
            r.image,
            r.new,
            r.flash_status
        );
    }
    Ok(ExitCode::SUCCESS)
}

pub fn run(a: UpdateArgs) -> anyhow::Result<ExitCode> {
    modrob_rt::bus_cycle::install_signal_handlers();
    let addr: BusAddr = a.bus.parse().with_context(|| format!("--bus {}", a.bus))?;
    let node = NodeId::new(a.node).context("--node")?;
    let image =
        modrob_records::input::read_limited(&a.image, MAX_IMAGE_LEN as u64, "update images")?;
    let hdr = check_image(&image).with_context(|| format!("{}", a.image.display()))?;
    crate::errln!(
        "image {}: version {}, product code {}, program {} bytes",
        a.image.display(),
        SoftwareId(hdr.software_id),
        hdr.product_code,
        hdr.length
    );
    let mut opts = UpdateOptions::real_bus();
    opts.allow_other_product = a.allow_other_product;
    opts.boot_timeout = Duration::from_millis(a.boot_timeout_ms);
    opts.sdo.timeout = Duration::from_millis(a.sdo_timeout_ms);
    if !matches!(addr, BusAddr::Sim { .. }) && a.sim_crash {
        anyhow::bail!("--sim-crash needs the simulated bus (--bus sim:FILE.toml#ASSEMBLY)");
    }
    match &addr {
        BusAddr::Sim { file, assembly } => {
            let records = modrob_records::characterization::load_assembly(file, assembly)?;
            let mut asm = SimAssembly::new(
                &records,
                AssemblyOptions {
                    seed: a.seed,
                    node_ids: NodeIds::Stored,
                    ..AssemblyOptions::default()
                },
            )
            .with_context(|| format!("building simulated assembly {assembly}"))?;
            let k = usize::from(a.node) - 1;
            if k >= asm.len() {
                anyhow::bail!(
                    "--node {}: assembly {assembly} has nodes 1..={}",
                    a.node,
                    asm.len()
                );
            }
            if a.sim_crash {
                asm.module(k).crash_on_boot(hdr.software_id);
            }
            // Let the modules boot.
            let t = asm.now() + Duration::from_millis(20);
            asm.client().advance_until(t);
            run_on(&mut SimBus(&mut asm), node, &image, &opts)
        }
        BusAddr::SocketCan { iface } => {
            let mut bus = modrob_canopen::bus::socketcan::SocketCanBus::open(iface)?;
            run_on(&mut bus, node, &image, &opts)
        }
        BusAddr::Socketcand {
            host,
            port,
            channel,
        } => {
            let mut bus = SocketcandBus::connect(host, *port, channel)?;
            run_on(&mut bus, node, &image, &opts)
        }
    }
}
