//! `modrob bench sim`: how many times faster than real time the simulated assembly runs 1 kHz
//! cyclic-synchronous-torque cycles, measured here and now.
//!
//! Method: the assembly (default: LWA-4P assembly I, 9 modules, 6 joints) boots with stored
//! node-IDs and the physics plant (unless `--no-plant`); the host side (this process, through the
//! in-process endpoint) starts every node (NMT), enables every joint drive over SDO (0x6060 = 10,
//! 0x6040 = 6, 0x000F), then runs `--seconds` × 1000 cycles of: the torque group RPDOs (zero
//! torque, ‰), SYNC, and reception of every frame until the next cycle starts (`--compact-tpdo`
//! first remaps each TPDO1 to position only over SDO). Only the cycle loop
//! is timed (wall clock, `std::time::Instant`); the factor is simulated time / wall time. Build
//! with `--release`.

use std::process::ExitCode;

use anyhow::Context;
use protocol::cob::NodeId;
use protocol::pdo::TorqueGroup;
use protocol::profile;
use protocol::sdo::client::{ClientConfig, ClientEvent, Mode, SdoClient};
use protocol::time::Duration;
use protocol::wire::CanFrame;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly};
use sim::plant::PlantConfig;

use modrob_canopen::bus::CanBus;
use modrob_lab::sim_bus::SimBus;
use modrob_records::characterization::load_assembly;

#[derive(Debug, clap::Args)]
pub struct BenchSimArgs {
    /// Characterization file.
    #[arg(long, default_value = modrob_records::BUNDLED_LWA4P_NAME)]
    pub modules: std::path::PathBuf,
    /// Assembly name.
    #[arg(long, default_value = "I")]
    pub assembly: String,
    /// Simulated seconds of 1 kHz cycles.
    #[arg(long, default_value_t = 1.0, value_parser = crate::cli::args::secs())]
    pub seconds: f64,
    /// Without the physics plant (joints at rest): the cost of firmware + bus alone.
    #[arg(long)]
    pub no_plant: bool,
    /// Seed.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Remap every TPDO1 to position only (0x6064, 4 bytes) over SDO before the cycles, instead
    /// of the default position + velocity (8 bytes).
    #[arg(long)]
    pub compact_tpdo: bool,
}

/// One expedited/segmented SDO download over any bus, waiting in the bus's own time.
fn sdo_write(
    bus: &mut impl CanBus,
    node: u8,
    index: u16,
    sub: u8,
    data: &[u8],
) -> anyhow::Result<()> {
    let id = NodeId::new(node).with_context(|| format!("node-ID {node}"))?;
    let mut c = SdoClient::new(id, ClientConfig::default());
    c.download(bus.now(), index, sub, data, Mode::Segmented)
        .map_err(|e| anyhow::anyhow!("node {node} {index:#06x}:{sub}: {e:?}"))?;
    let mut rx = [0u8; 8];
    loop {
        while let Some(f) = c.poll_transmit(data) {
            bus.send(&f)?;
        }
        match c.poll_event() {
            Some(ClientEvent::Downloaded { .. }) => return Ok(()),
            Some(ClientEvent::Failed { error, .. }) => {
                anyhow::bail!("node {node}: writing {index:#06x}:{sub} failed: {error:?}")
            }
            _ => {}
        }
        let deadline = c
            .poll_timeout()
            .unwrap_or(bus.now() + Duration::from_millis(300));
        match bus.recv(deadline)? {
            Some(f) => c.handle_frame(bus.now(), &f, &mut rx),
            None => c.handle_timeout(bus.now()),
        }
    }
}

pub fn run(args: BenchSimArgs) -> anyhow::Result<ExitCode> {
    if !(args.seconds.is_finite() && args.seconds > 0.0) {
        anyhow::bail!("--seconds {}: must be > 0", args.seconds);
    }
    let records = load_assembly(&args.modules, &args.assembly)?;
    let plant = (!args.no_plant).then(|| PlantConfig::nominal(&records));
    let mut asm = SimBus(SimAssembly::new(
        &records,
        AssemblyOptions {
            seed: args.seed,
            node_ids: NodeIds::Stored,
            plant,
            ..AssemblyOptions::default()
        },
    )?);
    let joints: Vec<u8> = records
        .iter()
        .enumerate()
        .filter(|(_, r)| r.joint().is_some())
        .map(|(k, _)| k as u8 + 1)
        .collect();
    let t = asm.now() + Duration::from_millis(5);
    while asm.recv(t)?.is_some() {}
    let nmt_start = CanFrame::new_standard(0x000, &[0x01, 0x00]).context("NMT frame")?;
    asm.send(&nmt_start)?;
    for &n in &joints {
        if args.compact_tpdo {
            sdo_write(&mut asm, n, 0x1A00, 0, &[0])?;
            sdo_write(&mut asm, n, 0x1A00, 1, &0x6064_0020u32.to_le_bytes())?;
            sdo_write(&mut asm, n, 0x1A00, 0, &[1])?;
        }
        sdo_write(&mut asm, n, profile::MODES_OF_OPERATION, 0, &[10])?;
        sdo_write(&mut asm, n, profile::CONTROLWORD, 0, &6u16.to_le_bytes())?;
        sdo_write(&mut asm, n, profile::CONTROLWORD, 0, &0xFu16.to_le_bytes())?;
    }
    // Torque group frames covering the joints (zero torque).
    let mut groups: Vec<(u16, usize)> = Vec::new();
    for &n in &joints {
        let g = TorqueGroup::of(NodeId::new(n).context("node-ID")?);
        match groups.iter_mut().find(|(c, _)| *c == g.cob_id) {
            Some((_, len)) => *len = (*len).max(usize::from(g.slot) + 1),
            None => groups.push((g.cob_id, usize::from(g.slot) + 1)),
        }
    }
    let zeros = [0i16; 4];
    let rpdos: Vec<CanFrame> = groups
        .iter()
        .map(|(c, len)| TorqueGroup::encode(*c, &zeros[..*len]).context("torque frame"))
        .collect::<anyhow::Result<_>>()?;
    let sync = CanFrame::new_standard(0x080, &[]).context("SYNC frame")?;
    let cycles = (args.seconds * 1000.0).round() as u64;
    let s0 = asm.client_ref().world().bus().borrow().stats();
    let polls0 = asm.client_ref().world().polls();
    let v0 = asm.now();
    let (mut tpdos, mut late, mut emcys) = (0u64, 0u64, 0u64);
    let wall = std::time::Instant::now();
    for _ in 0..cycles {
        let t0 = asm.now();
        for f in &rpdos {
            asm.send(f)?;
        }
        asm.send(&sync)?;
        let end = t0 + Duration::from_millis(1);
        while let Some(f) = asm.recv(end)? {
            match f.cob_id() {
                Some(0x181..=0x1FF) => tpdos += 1,
                Some(0x081..=0x0FF) => emcys += 1,
                _ => {}
            }
        }
        if asm.client_ref().world().bus().borrow().is_busy() {
            late += 1;
        }
    }
    let el = wall.elapsed().as_secs_f64();
    let sim_s = (asm.now() - v0).as_secs_f64();
    let stats = asm.client_ref().world().bus().borrow().stats();
    let frames = stats.frames - s0.frames;
    let load = (stats.busy_ns - s0.busy_ns) as f64 / (sim_s * 1e9);
    println!(
        "bench sim: assembly {} ({} modules, {} joints, plant {}, TPDO {}), {} cycles of 1 ms",
        args.assembly,
        records.len(),
        joints.len(),
        if args.no_plant { "off" } else { "on" },
        if args.compact_tpdo {
            "position (4 B)"
        } else {
            "position + velocity (8 B)"
        },
        cycles
    );
    println!(
        "  simulated {sim_s:.3} s in {el:.4} s wall: {:.1}x faster than real time",
        sim_s / el
    );
    println!(
        "  {frames} frames ({:.1} per cycle), bus load {:.1} %, {} device polls, {:.2} us wall per cycle",
        frames as f64 / cycles as f64,
        100.0 * load,
        asm.client_ref().world().polls() - polls0,
        el * 1e6 / cycles as f64
    );
    println!(
        "  TPDOs received {tpdos} of {} expected, cycles still busy at the next SYNC {late}, EMCYs {emcys}",
        cycles * joints.len() as u64
    );
    Ok(ExitCode::SUCCESS)
}
