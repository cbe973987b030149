//! Firmware update over CAN (CiA 302-3) on the simulated bus, the unchanged firmware in every
//! module and the same boot decision as the board's bootloader (`firmware::update::boot`):
//! * the update reads back the new software id, the other modules keep theirs;
//! * a power cut at flash operations all along the update (download, install request, backup and
//!   install copies, trial boot, confirm): the module always boots one complete image (old or
//!   new, served at 0x1F56), never enables torque, and the retried update succeeds;
//! * a new image that never confirms is rolled back;
//! * a wrong product code and a corrupted image are refused with the old image still running;
//! * the program download is refused outside pre-operational and torque is refused while the
//!   program is stopped;
//! * over socketcand between processes: `modrob sim --socketcand` and `modrob firmware update`.

use std::cell::Cell;
use std::rc::Rc;

use firmware::od;
use modrob_canopen::bus::CanBus;
use modrob_canopen::commission::blocking::BlockingBus;
use modrob_canopen::commission::sdo::{self, SdoFailure};
use modrob_lab::sim_bus::SimBus;
use modrob_update::{SoftwareId, UpdateError, UpdateOptions, check_image, pack, update};
use protocol::cob::NodeId;
use protocol::record::ModuleRecord;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientConfig, Mode};
use protocol::time::Duration;
use sim::assembly::{
    AssemblyOptions, NodeIds, SIM_FACTORY_SOFTWARE_ID, ScheduledFault, SimAssembly, sim_program,
};
use sim::flash::CutMode;
use sim::hw::JointCell;
use sim::world::{Device, DeviceCtx};

#[path = "support/procs.rs"]
mod procs;

const NEW: SoftwareId = SoftwareId(0x0101_0000);
const OLD: u32 = SIM_FACTORY_SOFTWARE_ID;

fn records() -> Vec<ModuleRecord> {
    modrob_records::characterization::load_assembly(&modrob_records::default_modules(), "I")
        .unwrap()
}

fn assembly(recs: &[ModuleRecord]) -> SimBus<SimAssembly> {
    let mut asm = SimBus(
        SimAssembly::new(
            recs,
            AssemblyOptions {
                node_ids: NodeIds::Stored,
                ..AssemblyOptions::default()
            },
        )
        .unwrap(),
    );
    let t = asm.now() + Duration::from_millis(20);
    asm.client().advance_until(t);
    asm
}

fn opts() -> UpdateOptions {
    UpdateOptions {
        sdo: ClientConfig {
            timeout: Duration::from_millis(20),
            ..ClientConfig::default()
        },
        allow_other_product: false,
        boot_timeout: Duration::from_millis(2000),
        download_timeout: Duration::from_millis(20_000),
    }
}

fn node(n: u8) -> NodeId {
    NodeId::new(n).unwrap()
}

/// An image for product code 1 (the joints) with a program of `len` bytes.
fn image(id: SoftwareId, len: usize) -> Vec<u8> {
    pack(0xA1D, 1, id, &sim_program(id.0, len))
}

/// Sees whether a joint's power stage was ever enabled.
struct TorqueWatch {
    cell: JointCell,
    enabled: Rc<Cell<bool>>,
}

impl Device for TorqueWatch {
    fn poll(
        &mut self,
        now: protocol::time::Instant,
        _: &mut DeviceCtx<'_>,
    ) -> Option<protocol::time::Instant> {
        if self.cell.get().enabled {
            self.enabled.set(true);
        }
        Some(now + Duration::from_micros(100))
    }
}

fn watch_torque(asm: &mut SimBus<SimAssembly>, k: usize) -> Rc<Cell<bool>> {
    let seen = Rc::new(Cell::new(false));
    let cell = asm.module(k).joint.clone().expect("a joint module");
    asm.client().world_mut().add_device(
        Box::new(TorqueWatch {
            cell,
            enabled: seen.clone(),
        }),
        None,
    );
    seen
}

fn read_u32(asm: &mut SimBus<SimAssembly>, n: u8, index: u16, sub: u8) -> Result<u32, SdoFailure> {
    let mut link = BlockingBus::new(asm);
    let settle = link.now() + Duration::from_millis(2);
    link.drain_until(settle)?;
    let mut b = [0u8; 4];
    let cfg = opts().sdo;
    sdo::upload(&mut link, node(n), cfg, index, sub, Mode::Segmented, &mut b)?;
    Ok(u32::from_le_bytes(b))
}

fn write(
    asm: &mut SimBus<SimAssembly>,
    n: u8,
    index: u16,
    sub: u8,
    data: &[u8],
) -> Result<(), SdoFailure> {
    let mut link = BlockingBus::new(asm);
    sdo::download(&mut link, node(n), opts().sdo, index, sub, data).map(|_| ())
}

fn server_abort(r: Result<(), SdoFailure>) -> Option<AbortCode> {
    match r {
        Err(SdoFailure::Server { code }) => Some(code),
        _ => None,
    }
}

#[test]
fn update_of_one_joint_reads_back_the_new_version_and_leaves_the_others() {
    let recs = records();
    let mut asm = assembly(&recs);
    let img = image(NEW, 20_000);
    let mut calls = Vec::new();
    let r = update(&mut asm, node(2), &img, &opts(), &mut |s, t| {
        calls.push((s, t))
    })
    .unwrap();
    assert_eq!((r.old, r.new, r.rolled_back), (SoftwareId(OLD), NEW, false));
    assert_eq!(r.bytes, 20_512);
    assert_eq!(calls.last(), Some(&(20_512, 20_512)));
    assert!(calls.len() >= 10, "{} progress calls", calls.len());
    assert_ne!(r.flash_status & od::flash_status::UPDATED, 0);
    // Served by the module itself, and what the simulated bootloader started.
    assert_eq!(
        read_u32(&mut asm, 2, od::PROGRAM_SOFTWARE_ID, 1).unwrap(),
        NEW.0
    );
    assert_eq!(asm.module(1).snapshot().software_id, NEW.0);
    for n in [1u8, 3, 9] {
        assert_eq!(
            read_u32(&mut asm, n, od::PROGRAM_SOFTWARE_ID, 1).unwrap(),
            OLD,
            "node {n}"
        );
    }
    assert_eq!(read_u32(&mut asm, 2, od::PROGRAM_CONTROL, 1).unwrap(), 1);
}

#[test]
fn a_power_cut_during_the_update_boots_one_complete_image_without_torque_and_a_retry_succeeds() {
    let recs = records();
    let recs = &recs[..1];
    let img = image(NEW, 4000);
    // Flash operations of one uncut update.
    let total = {
        let mut asm = assembly(recs);
        let before = asm.module(0).flash.0.borrow().ops();
        update(&mut asm, node(1), &img, &opts(), &mut |_, _| {}).unwrap();
        asm.module(0).flash.0.borrow().ops() - before
    };
    assert!(total > 800, "{total} flash operations");
    let stride = (total / 500).max(1);
    let mut cuts: Vec<u64> = (0..total).step_by(stride as usize).collect();
    // The tail of the update, op by op: install copy end, marks, confirm.
    cuts.extend(total.saturating_sub(24)..total);
    cuts.sort_unstable();
    cuts.dedup();
    let (mut old_seen, mut new_seen) = (0, 0);
    for &n in &cuts {
        let mut asm = assembly(recs);
        let torque = watch_torque(&mut asm, 0);
        let now = asm.now();
        asm.schedule(vec![(
            now,
            ScheduledFault::FlashCut {
                module: 0,
                after_ops: n,
                mode: CutMode::Garbage { seed: n },
            },
        )]);
        let first = update(&mut asm, node(1), &img, &opts(), &mut |_, _| {});
        assert!(asm.module(0).flash.0.borrow().ops() > 0);
        // Power is back 1 ms after the cut; let the boot decision and the boot-up run.
        let t = asm.now() + Duration::from_millis(300);
        asm.client().advance_until(t);
        let snap = asm.module(0).snapshot();
        assert!(
            snap.powered && !snap.no_image,
            "cut after {n} ops: {snap:?} ({first:?})"
        );
        let served = read_u32(&mut asm, 1, od::PROGRAM_SOFTWARE_ID, 1)
            .unwrap_or_else(|e| panic!("cut after {n} ops: 0x1F56 not served: {e} ({first:?})"));
        assert_eq!(served, snap.software_id, "cut after {n} ops");
        match served {
            OLD => old_seen += 1,
            x if x == NEW.0 => new_seen += 1,
            x => panic!("cut after {n} ops: image {x:#x} runs"),
        }
        assert!(!torque.get(), "cut after {n} ops: torque was enabled");
        // The retry.
        let r = update(&mut asm, node(1), &img, &opts(), &mut |_, _| {})
            .unwrap_or_else(|e| panic!("retry after the cut at {n} ops: {e} (first: {first:?})"));
        assert_eq!(
            (r.new, r.rolled_back),
            (NEW, false),
            "retry after the cut at {n}"
        );
        assert!(!torque.get(), "cut after {n} ops: torque was enabled");
    }
    eprintln!(
        "{} cuts of {total} operations: old image booted after {old_seen}, new after {new_seen}",
        cuts.len()
    );
    assert!(
        old_seen > 10 && new_seen > 10,
        "old {old_seen}, new {new_seen}"
    );
}

#[test]
fn a_new_image_that_never_confirms_is_rolled_back() {
    let recs = records();
    let mut asm = assembly(&recs[..2]);
    let torque = watch_torque(&mut asm, 0);
    let bad = SoftwareId(0x0102_0000);
    asm.module(0).crash_on_boot(bad.0);
    let r = update(
        &mut asm,
        node(1),
        &image(bad, 6000),
        &opts(),
        &mut |_, _| {},
    )
    .unwrap();
    assert!(r.rolled_back);
    assert_eq!((r.old, r.new), (SoftwareId(OLD), SoftwareId(OLD)));
    assert_ne!(r.flash_status & od::flash_status::ROLLED_BACK, 0);
    let snap = asm.module(0).snapshot();
    assert_eq!((snap.software_id, snap.crashed_boots), (OLD, 1));
    assert!(!torque.get());
    // Another image installs after the rollback.
    let r = update(
        &mut asm,
        node(1),
        &image(NEW, 6000),
        &opts(),
        &mut |_, _| {},
    )
    .unwrap();
    assert_eq!((r.new, r.rolled_back), (NEW, false));
}

#[test]
fn an_image_for_another_product_code_is_refused_and_the_module_keeps_running() {
    let recs = records();
    let mut asm = assembly(&recs[..3]);
    // Node 3 is a link (product code 2); the image is for joints (1).
    let img = image(NEW, 3000);
    let e = update(&mut asm, node(3), &img, &opts(), &mut |_, _| {}).unwrap_err();
    assert!(
        matches!(
            e,
            UpdateError::Product {
                module: 2,
                image: 1,
                ..
            }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("serial 1007"), "{e}");
    assert_eq!(read_u32(&mut asm, 3, od::PROGRAM_CONTROL, 1).unwrap(), 1);
    assert_eq!(
        read_u32(&mut asm, 3, od::PROGRAM_SOFTWARE_ID, 1).unwrap(),
        OLD
    );
    // The named override flashes it.
    let mut o = opts();
    o.allow_other_product = true;
    let r = update(&mut asm, node(3), &img, &o, &mut |_, _| {}).unwrap();
    assert_eq!(r.new, NEW);
}

#[test]
fn a_corrupted_image_is_refused_by_the_host_and_by_the_module() {
    let recs = records();
    let mut asm = assembly(&recs[..1]);
    let mut img = image(NEW, 3000);
    img[512 + 100] ^= 0x01;
    // The host checks the file first, naming the bytes.
    let e = check_image(&img).unwrap_err().to_string();
    assert!(e.contains("bytes 512..3512") && e.contains("CRC-32"), "{e}");
    assert!(update(&mut asm, node(1), &img, &opts(), &mut |_, _| {}).is_err());
    // A foreign tool sending it anyway: the module refuses it after reading it back.
    write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[0]).unwrap();
    write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[3]).unwrap();
    let r = write(&mut asm, 1, od::PROGRAM_DATA, 1, &img);
    assert_eq!(server_abort(r), Some(AbortCode::CannotStore));
    let st = read_u32(&mut asm, 1, od::FLASH_STATUS, 1).unwrap();
    assert_eq!(
        (st & od::flash_status::ERROR_MASK) >> 1,
        od::flash_status::ERR_FORMAT,
        "{st:#x}"
    );
    assert_eq!(st & od::flash_status::READY, 0);
    // Start with nothing verified resumes the old program.
    write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[1]).unwrap();
    let t = asm.now() + Duration::from_millis(50);
    asm.client().advance_until(t);
    assert_eq!(asm.module(0).snapshot().warm_resets, 0);
    assert_eq!(
        read_u32(&mut asm, 1, od::PROGRAM_SOFTWARE_ID, 1).unwrap(),
        OLD
    );
    assert_eq!(read_u32(&mut asm, 1, od::PROGRAM_CONTROL, 1).unwrap(), 1);
}

#[test]
fn download_needs_pre_operational_and_a_stopped_program_refuses_torque() {
    let recs = records();
    let mut asm = assembly(&recs[..1]);
    let img = image(NEW, 1000);
    // Operational: stop and download are refused (0x0800_0022).
    let mut link = BlockingBus::new(&mut asm);
    link.nmt(0x01, Some(node(1))).unwrap();
    drop(link);
    let t = asm.now() + Duration::from_millis(5);
    asm.client().advance_until(t);
    let r = write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[0]);
    assert_eq!(server_abort(r), Some(AbortCode::CannotStoreDeviceState));
    let r = write(&mut asm, 1, od::PROGRAM_DATA, 1, &img);
    assert_eq!(server_abort(r), Some(AbortCode::CannotStoreDeviceState));
    // Pre-operational, running program: the download needs the stop first.
    let mut link = BlockingBus::new(&mut asm);
    link.nmt(0x80, Some(node(1))).unwrap();
    drop(link);
    let t = asm.now() + Duration::from_millis(5);
    asm.client().advance_until(t);
    let r = write(&mut asm, 1, od::PROGRAM_DATA, 1, &img);
    assert_eq!(server_abort(r), Some(AbortCode::CannotStoreDeviceState));
    // Stopped: switch-on is refused.
    write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[0]).unwrap();
    assert_eq!(read_u32(&mut asm, 1, od::PROGRAM_CONTROL, 1).unwrap(), 0);
    write(&mut asm, 1, 0x6040, 0, &[0x06, 0x00]).unwrap(); // shutdown: allowed
    let r = write(&mut asm, 1, 0x6040, 0, &[0x07, 0x00]); // switch on
    assert_eq!(server_abort(r), Some(AbortCode::CannotStoreDeviceState));
    // A value CiA 302-3 does not define.
    let r = write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[9]);
    assert_eq!(server_abort(r), Some(AbortCode::InvalidValue));
    // Start without a download resumes: switch-on works again.
    write(&mut asm, 1, od::PROGRAM_CONTROL, 1, &[1]).unwrap();
    write(&mut asm, 1, 0x6040, 0, &[0x07, 0x00]).unwrap();
}

#[test]
fn update_over_socketcand_between_processes() {
    let _s = procs::serial();
    let m = procs::modules();
    let dir = std::env::temp_dir().join(format!("modrob-fwupdate-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let prog = dir.join("prog.bin");
    std::fs::write(&prog, sim_program(NEW.0, 8000)).unwrap();
    let img = dir.join("fw.img");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args([
            "firmware",
            "pack",
            "--product-code",
            "1",
            "--version",
            "1.1.0",
            "-o",
        ])
        .arg(&img)
        .arg(&prog)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let (sim, port) = procs::sim_socketcand(&[
        "sim",
        "--modules",
        &m,
        "--assembly",
        "I",
        "--node-ids",
        "stored",
        "--no-plant",
        "--socketcand",
        "127.0.0.1:0",
        "--duration",
        "120",
    ]);
    let bus = format!("socketcand:127.0.0.1:{port}/can0");
    let out = std::process::Command::new(env!("CARGO_BIN_EXE_modrob"))
        .args(["firmware", "update", "--bus", &bus, "--node", "4"])
        .arg(&img)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "stdout: {stdout}\nstderr: {stderr}");
    assert!(
        stdout.contains("firmware 1.0.0 (0x01000000) -> 1.1.0 (0x01010000);"),
        "{stdout}"
    );
    assert!(
        stderr.contains("download: 100% (8512/8512 bytes)"),
        "{stderr}"
    );
    // A second client reads the software identification of node 4 and node 5.
    let mut b =
        modrob_canopen::bus::socketcand::SocketcandBus::connect("127.0.0.1", port, "can0").unwrap();
    let mut link = BlockingBus::new(&mut b);
    let cfg = ClientConfig::default();
    for (n, want) in [(4u8, NEW.0), (5, OLD)] {
        let mut v = [0u8; 4];
        sdo::upload(
            &mut link,
            node(n),
            cfg,
            od::PROGRAM_SOFTWARE_ID,
            1,
            Mode::Segmented,
            &mut v,
        )
        .unwrap();
        assert_eq!(u32::from_le_bytes(v), want, "node {n}");
    }
    let _ = b.now();
    drop(sim);
    let _ = std::fs::remove_dir_all(&dir);
}
