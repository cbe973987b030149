//! `modrob bench update [--bytes 110000]`: bus time of a firmware update over CAN (CiA 302-3
//! block download to 0x1F50:1) on the simulated 1 Mbit/s bus (exact bit timing, stuff bits
//! included), against the bound of its bytes at 7 per block segment.
//!
//! Method: assembly I boots with stored node-IDs (no plant); `modrob_update::update` updates node 1
//! (a joint) with an image of `--bytes` bytes (512 header bytes + program); the bus times are
//! those of the simulated bus's clock. The bound: ⌈bytes / 7⌉ segments, each a frame with 8 data
//! bytes at its unstuffed length (47 + 64 = 111 bits), plus one block acknowledgement (111 bits)
//! per 127 segments and the initiate and end exchanges (4 frames).

use std::process::ExitCode;

use anyhow::Context;
use protocol::cob::NodeId;
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, NodeIds, SimAssembly, sim_program};

use modrob_lab::sim_bus::SimBus;
use modrob_records::characterization::load_assembly;
use modrob_update::{SoftwareId, UpdateOptions, pack, update};

#[derive(Debug, clap::Args)]
pub struct BenchUpdateArgs {
    /// Characterization file.
    #[arg(long, default_value = modrob_records::BUNDLED_LWA4P_NAME)]
    pub modules: std::path::PathBuf,
    /// Image bytes (header included), 513..=155648.
    #[arg(long, default_value_t = 110_000, value_parser = crate::cli::args::int::<u32>(513, 155_648, "BYTES", "bytes"))]
    pub bytes: u32,
}

/// Bits of a classic CAN data frame with 8 data bytes, without stuff bits (11-bit identifier).
const FRAME_BITS: u64 = 47 + 64;
/// Block size of the module's SDO server.
const BLKSIZE: u64 = 127;

pub fn run(a: BenchUpdateArgs) -> anyhow::Result<ExitCode> {
    let records = load_assembly(&a.modules, "I")?;
    let mut asm = SimAssembly::new(
        &records,
        AssemblyOptions {
            node_ids: NodeIds::Stored,
            ..AssemblyOptions::default()
        },
    )
    .context("building the simulated assembly")?;
    let t = asm.now() + Duration::from_millis(20);
    asm.client().advance_until(t);
    let id = SoftwareId(0x0101_0000);
    let program = sim_program(id.0, a.bytes as usize - 512);
    let product = records[0].identity.product_code;
    let image = pack(records[0].identity.vendor_id, product, id, &program);
    let node = NodeId::new(1).context("node 1")?;
    let opts = UpdateOptions {
        boot_timeout: Duration::from_millis(2000),
        ..UpdateOptions::real_bus()
    };
    let wall = std::time::Instant::now();
    let r = update(&mut SimBus(&mut asm), node, &image, &opts, &mut |_, _| {})?;
    let wall = wall.elapsed();
    let bytes = image.len() as u64;
    let segments = bytes.div_ceil(7);
    let acks = segments.div_ceil(BLKSIZE);
    let bound_bits = (segments + acks + 4) * FRAME_BITS;
    let bound_s = bound_bits as f64 / 1e6;
    let data_only_s = (segments * FRAME_BITS) as f64 / 1e6;
    let dl = r.download_time.as_micros() as f64 / 1e6;
    let total = r.total_time.as_micros() as f64 / 1e6;
    crate::outln!(
        "firmware update of node 1 (serial {}) on the simulated 1 Mbit/s bus: {} -> {}{}",
        r.serial,
        r.old,
        r.new,
        if r.rolled_back { " (ROLLED BACK)" } else { "" }
    );
    crate::outln!(
        "image {bytes} bytes: block download {dl:.3} s bus time ({:.1} kB/s), whole update (stop, clear, download, start, install, boot-up, read-back) {total:.3} s, {} frames sent, {} received",
        bytes as f64 / dl / 1000.0,
        r.frames.0,
        r.frames.1
    );
    crate::outln!(
        "bound: {segments} segments x {FRAME_BITS} bits = {data_only_s:.3} s; with {acks} block acks and the 4 initiate/end frames {bound_s:.3} s; measured download / bound = {:.3}",
        dl / bound_s
    );
    crate::outln!(
        "simulated in {:.3} s wall ({:.1}x real time)",
        wall.as_secs_f64(),
        total / wall.as_secs_f64().max(1e-9)
    );
    Ok(ExitCode::SUCCESS)
}
