//! Provisioning a module on the bench: `modrob record image` and `modrob firmware image`.
//!
//! The record region image (`.bin`) is programmed into the simulator's flash model of the board
//! (512 KiB, 2 KiB pages, the record region at offset 0x7C000 = 0x0807C000) as a flasher does, the
//! unchanged firmware boots from it with the board's layout, and the record it serves over SDO
//! (0x2000) must be byte-identical to `modrob record encode`. Corrupted images must boot with
//! torque refused and the bad record reported (EMCY 0x6300, status 0x2004). The Intel HEX of the
//! same record is read by a foreign peer (Python `intelhex`) and must equal the `.bin` at
//! 0x0807C000. The firmware program image is checked against `llvm-objcopy` on the thumbv7em ELF.

mod sim_common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use firmware::od::{self as fod, status};
use protocol::emcy;
use protocol::record::ModuleRecord;
use protocol::sdo::AbortCode;
use protocol::sdo::client::{ClientError, Mode};
use protocol::time::Duration;
use sim::assembly::{AssemblyOptions, FlashGeometry, FlashImage, SimAssembly};
use sim_common::*;

fn modrob() -> Command {
    Command::new(env!("CARGO_BIN_EXE_modrob_for_tests"))
}

/// A fresh scratch directory for one test.
fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("modrob-provision-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn ok(out: &Output, what: &str) -> String {
    assert!(
        out.status.success(),
        "{what} failed: {}\n{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

fn record_image(file: &Path, module: &str, format: &str, out: &Path) -> Output {
    modrob()
        .args(["record", "image"])
        .arg(format!("{}#{module}", file.display()))
        .args(["--format", format, "-o"])
        .arg(out)
        .output()
        .unwrap()
}

fn record_encode(file: &Path, module: &str, out: &Path) -> Vec<u8> {
    let o = modrob()
        .args(["record", "encode"])
        .arg(file)
        .args(["--module", module, "-o"])
        .arg(out)
        .output()
        .unwrap();
    ok(&o, "record encode");
    std::fs::read(out).unwrap()
}

fn module_record(name: &str) -> ModuleRecord {
    let f =
        modrob_records::characterization::CharacterizationFile::load(&tests::lwa4p_path()).unwrap();
    f.module(name).unwrap().clone()
}

/// One module of the board geometry booting from `region` (programmed at the record region as a
/// flasher does), addressed by LSS as node 1.
fn boot(rec: &ModuleRecord, region: Vec<u8>, seen: &mut Seen) -> SimAssembly {
    let mut asm = SimAssembly::new(
        std::slice::from_ref(rec),
        AssemblyOptions {
            seed: 19,
            flash: FlashGeometry::Board,
            images: vec![(0, FlashImage::Region(region))],
            ..AssemblyOptions::default()
        },
    )
    .unwrap();
    run_for(&mut asm, Duration::from_millis(5), seen);
    let (assigned, _) = assign_chain(&mut asm, seen);
    assert_eq!(assigned.len(), 1, "the module was not addressed");
    run_for(&mut asm, Duration::from_millis(5), seen);
    asm
}

/// The board's flash starts at 0x08000000; the record region is where `memory.x` puts it.
#[test]
fn the_board_geometry_puts_the_record_region_at_0x0807c000() {
    assert_eq!(
        FlashGeometry::Board.layout().record_base,
        0x0807_C000 - 0x0800_0000
    );
    assert_eq!(FlashGeometry::Board.record_region_len(), 16 * 1024);
    // A region image larger than the region is refused, naming the module.
    let rec = module_record("L1");
    let e = SimAssembly::new(
        std::slice::from_ref(&rec),
        AssemblyOptions {
            flash: FlashGeometry::Board,
            images: vec![(0, FlashImage::Region(vec![0xFF; 16 * 1024 + 1]))],
            ..AssemblyOptions::default()
        },
    )
    .err()
    .map(|e| e.to_string());
    assert_eq!(
        e.as_deref(),
        Some(
            "module 0 (serial 1007): region image of 16385 bytes exceeds the 16384-byte record region"
        )
    );
}

/// Joint, link and end effector: image → flash → boot → SDO upload of 0x2000 byte-identical to
/// `modrob record encode`; status valid, torque allowed on the joint, no EMCY.
#[test]
fn record_images_boot_the_unchanged_firmware_and_serve_the_record_byte_identical() {
    let dir = scratch("boot");
    let file = tests::lwa4p_path();
    for (module, joint) in [
        ("PB1.1", true),
        ("PB3.2", true),
        ("L1", false),
        ("EE", false),
    ] {
        let bin = dir.join(format!("{module}.bin"));
        let stdout = ok(&record_image(&file, module, "bin", &bin), "record image");
        assert!(
            stdout.contains("--binary-format bin --base-address 0x0807c000"),
            "{stdout}"
        );
        let region = std::fs::read(&bin).unwrap();
        assert_eq!(region.len(), 16 * 1024, "{module}: the whole record region");
        let encoded = record_encode(&file, module, &dir.join(format!("{module}.rec")));
        let rec = module_record(module);

        let mut seen = Seen::default();
        let mut asm = boot(&rec, region, &mut seen);
        let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
        assert_eq!(
            st & status::RECORD_MASK,
            status::RECORD_VALID,
            "{module}: {st:#x}"
        );
        assert_eq!(st & status::TORQUE_REFUSED == 0, joint, "{module}: {st:#x}");
        for mode in [Mode::Block, Mode::Segmented] {
            let served = upload(&mut asm, 1, fod::RECORD, 0, mode, &mut seen).unwrap();
            assert_eq!(served, encoded, "{module}: {mode:?} upload of 0x2000");
        }
        assert!(seen.emcys().is_empty(), "{module}: {:?}", seen.emcys());
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The CRC-32 the record store uses (ISO-HDLC), computed here independently.
fn crc32(b: &[u8]) -> u32 {
    crc::Crc::<u32>::new(&crc::CRC_32_ISO_HDLC).checksum(b)
}

fn le(b: &[u8], at: usize) -> u32 {
    u32::from_le_bytes([b[at], b[at + 1], b[at + 2], b[at + 3]])
}

/// Boots a joint module from `region` and checks that the bad record is reported as today (EMCY
/// 0x6300 with the status code in its first manufacturer byte, status 0x2004) and torque refused
/// (the enable command is aborted, the power stage stays off).
fn assert_refused(rec: &ModuleRecord, region: Vec<u8>, expect: u32, what: &str) {
    let mut seen = Seen::default();
    let mut asm = boot(rec, region, &mut seen);
    let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
    assert_eq!(st & status::RECORD_MASK, expect, "{what}: status {st:#x}");
    assert_ne!(st & status::TORQUE_REFUSED, 0, "{what}: status {st:#x}");
    let e = seen.emcys();
    assert_eq!(e.len(), 1, "{what}: {e:?}");
    assert_eq!(e[0].1.error_code, emcy::code::DATA_SET, "{what}");
    assert_eq!(u32::from(e[0].1.vendor[0]), expect, "{what}");
    download(&mut asm, 1, 0x6060, 0, &[10], Mode::Segmented, &mut seen).unwrap();
    download(
        &mut asm,
        1,
        0x6040,
        0,
        &6u16.to_le_bytes(),
        Mode::Segmented,
        &mut seen,
    )
    .unwrap();
    assert_eq!(
        download(
            &mut asm,
            1,
            0x6040,
            0,
            &0x0Fu16.to_le_bytes(),
            Mode::Segmented,
            &mut seen
        ),
        Err(ClientError::ServerAbort(AbortCode::CannotStoreDeviceState)),
        "{what}: enable must be refused"
    );
    let io = asm.module(0).joint.as_ref().unwrap().get();
    assert!(!io.enabled && io.current == 0.0, "{what}: {io:?}");
}

/// Bit flips in every field the store checks, truncations and a wrong CRC: the module boots,
/// reports the record unreadable (or missing) and refuses torque. Flips in bytes the store does
/// not read (reserved header words, the padding after the data, the erased slot 1) leave the
/// record valid — checked too, so the set of "checked" offsets is not assumed.
#[test]
fn corrupted_record_images_boot_with_torque_refused() {
    let dir = scratch("corrupt");
    let file = tests::lwa4p_path();
    let bin = dir.join("pb11.bin");
    ok(&record_image(&file, "PB1.1", "bin", &bin), "record image");
    let good = std::fs::read(&bin).unwrap();
    let rec = module_record("PB1.1");
    let len = le(&good, 8) as usize;
    assert_eq!(
        len,
        record_encode(&file, "PB1.1", &dir.join("pb11.rec")).len()
    );

    for (offset, field) in [
        (0, "magic"),
        (5, "sequence number"),
        (8, "length"),
        (14, "data CRC"),
        (19, "header CRC"),
        (32, "first data byte"),
        (32 + len / 2, "middle data byte"),
        (32 + len - 1, "last data byte"),
    ] {
        for bit in [0u8, 7] {
            let mut bad = good.clone();
            bad[offset] ^= 1 << bit;
            let what = format!("bit {bit} of byte {offset} ({field}) flipped");
            assert_refused(&rec, bad, status::RECORD_UNREADABLE, &what);
        }
    }
    for cut in [16, 32 + len / 2, 32 + len - 1] {
        assert_refused(
            &rec,
            good[..cut].to_vec(),
            status::RECORD_UNREADABLE,
            &format!("truncated to {cut} bytes"),
        );
    }
    assert_refused(
        &rec,
        Vec::new(),
        status::RECORD_MISSING,
        "truncated to 0 bytes",
    );

    // A wrong data CRC under a header whose own CRC is right.
    let mut bad = good.clone();
    let wrong = le(&bad, 12) ^ 0x0000_0100;
    bad[12..16].copy_from_slice(&wrong.to_le_bytes());
    let hcrc = crc32(&bad[..16]);
    bad[16..20].copy_from_slice(&hcrc.to_le_bytes());
    assert_refused(&rec, bad, status::RECORD_UNREADABLE, "wrong data CRC");

    // Bytes the store does not read: still the valid record.
    let encoded = std::fs::read(dir.join("pb11.rec")).unwrap();
    for (offset, what) in [
        (20, "reserved header word"),
        (32 + len, "padding after the data"),
        (8 * 1024, "erased slot 1"),
    ] {
        let mut img = good.clone();
        img[offset] ^= 0x01;
        let mut seen = Seen::default();
        let mut asm = boot(&rec, img, &mut seen);
        let st = read_u32(&mut asm, 1, fod::STATUS, 0, &mut seen).unwrap();
        assert_eq!(
            st & status::RECORD_MASK,
            status::RECORD_VALID,
            "{what}: {st:#x}"
        );
        let served = upload(&mut asm, 1, fod::RECORD, 0, Mode::Block, &mut seen).unwrap();
        assert_eq!(served, encoded, "{what}");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Whether the test runs under CI (`.ci/run` exports CI=true), where a missing peer is a failure.
fn in_ci() -> bool {
    std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false")
}

/// Python with `intelhex` (tests/py/requirements.txt); pip-installs it on first use.
fn intelhex_available() -> bool {
    let importable = || {
        Command::new("python3")
            .args(["-c", "import intelhex"])
            .output()
            .is_ok_and(|o| o.status.success())
    };
    if importable() {
        return true;
    }
    let _ = Command::new("python3")
        .args(["-m", "pip", "install", "--quiet", "intelhex==2.3.0"])
        .output();
    importable()
}

/// What Python `intelhex` reads from a hex file: (lowest address, bytes to the highest, JSON).
fn intelhex_read(hex: &Path, dir: &Path) -> (u64, Vec<u8>, serde_json::Value) {
    let out_bin = dir.join(format!(
        "{}.intelhex.bin",
        hex.file_name().unwrap().to_string_lossy()
    ));
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("py/ihex_dump.py");
    let o = Command::new("python3")
        .arg(script)
        .arg(hex)
        .arg(&out_bin)
        .output()
        .unwrap();
    let stdout = ok(&o, "python intelhex");
    let v: serde_json::Value = serde_json::from_str(stdout.trim()).unwrap();
    (
        v["min"].as_u64().unwrap(),
        std::fs::read(&out_bin).unwrap(),
        v,
    )
}

/// The hex and the bin of one record agree, as read by Python `intelhex`: one segment
/// 0x0807C000..0x08080000 whose bytes are the bin's.
#[test]
fn record_hex_and_bin_agree_as_read_by_python_intelhex() {
    if !intelhex_available() {
        assert!(
            !in_ci(),
            "python3 with intelhex is required in CI (tests/py/requirements.txt)"
        );
        eprintln!("SKIPPED: python3 intelhex is not importable and pip install failed");
        return;
    }
    let dir = scratch("hex");
    let file = tests::lwa4p_path();
    for module in ["PB2.2", "L2", "EE"] {
        let bin = dir.join(format!("{module}.bin"));
        let hex = dir.join(format!("{module}.hex"));
        ok(
            &record_image(&file, module, "bin", &bin),
            "record image bin",
        );
        let stdout = ok(
            &record_image(&file, module, "hex", &hex),
            "record image hex",
        );
        assert!(stdout.contains("--binary-format hex"), "{stdout}");
        let (min, bytes, v) = intelhex_read(&hex, &dir);
        assert_eq!(min, 0x0807_C000, "{module}: {v}");
        assert_eq!(
            v["segments"],
            serde_json::json!([[0x0807_C000u32, 0x0808_0000u32]]),
            "{module}"
        );
        let bin = std::fs::read(&bin).unwrap();
        assert!(
            bytes == bin,
            "{module}: hex ≠ bin: {}",
            difference(&bytes, &bin)
        );
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// Bad input: nothing is written (an existing output file is left as it was) and the error says
/// what and where.
#[test]
fn bad_input_is_refused_naming_it_and_writes_nothing() {
    let dir = scratch("bad");
    let file = tests::lwa4p_path();
    let out = dir.join("out.hex");
    std::fs::write(&out, b"old").unwrap();
    let fails = |o: Output, want: &[&str]| {
        assert!(!o.status.success(), "should fail");
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        for w in want {
            assert!(err.contains(w), "stderr lacks {w:?}: {err}");
        }
        assert_eq!(std::fs::read(&out).unwrap(), b"old", "output touched");
    };
    fails(
        record_image(&file, "PB9.9", "hex", &out),
        &["no module named \"PB9.9\"", "PB1.1"],
    );
    fails(
        modrob()
            .args(["record", "image"])
            .arg(format!("{}#", file.display()))
            .args(["--format", "hex", "-o"])
            .arg(&out)
            .output()
            .unwrap(),
        &["empty module name after '#'"],
    );
    fails(
        modrob()
            .args(["record", "image"])
            .arg(&file)
            .args(["--format", "hex", "-o"])
            .arg(&out)
            .output()
            .unwrap(),
        &["which module?"],
    );
    fails(
        modrob()
            .args(["record", "image"])
            .arg(format!("{}#L1", file.display()))
            .args(["--format", "srec", "-o"])
            .arg(&out)
            .output()
            .unwrap(),
        &["srec"],
    );
    // An invalid record: negative mass of PB1.1's distal part.
    let text = std::fs::read_to_string(&file).unwrap();
    let mut doc: toml::Value = toml::from_str(&text).unwrap();
    let m = doc["module"]
        .as_array_mut()
        .unwrap()
        .iter_mut()
        .find(|m| m["name"].as_str() == Some("PB1.1"))
        .unwrap();
    m["distal"]["mass"] = toml::Value::Float(-1.0);
    let bad_file = dir.join("bad.toml");
    std::fs::write(&bad_file, toml::to_string(&doc).unwrap()).unwrap();
    fails(
        record_image(&bad_file, "PB1.1", "bin", &out),
        &["serial 1001", "distal.mass"],
    );
    // A missing output directory: an error naming the path.
    let nowhere = dir.join("no/such/dir/out.bin");
    let o = record_image(&file, "L1", "bin", &nowhere);
    assert!(!o.status.success());
    assert!(
        String::from_utf8_lossy(&o.stderr).contains("no/such/dir/out.bin"),
        "{}",
        String::from_utf8_lossy(&o.stderr)
    );
    // No temporary files left behind.
    let left: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    let mut left = left;
    left.sort();
    assert_eq!(left, ["bad.toml", "out.hex"]);
    let _ = std::fs::remove_dir_all(&dir);
}

/// Where two images first differ (instead of printing 100 KiB of bytes).
fn difference(a: &[u8], b: &[u8]) -> String {
    match a.iter().zip(b).position(|(x, y)| x != y) {
        Some(i) => format!(
            "first difference at offset {i:#x}: {:#04x} vs {:#04x}",
            a[i], b[i]
        ),
        None => format!("lengths {} vs {}", a.len(), b.len()),
    }
}

/// The release ELF of the board binary (what `.ci/run` builds before the tests).
fn firmware_elf() -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"),
        PathBuf::from,
    );
    target.join("thumbv7em-none-eabihf/release/firmware")
}

/// `modrob firmware image` against foreign converters on the real thumbv7em ELF: its `.bin`
/// equals `llvm-objcopy -O binary`, and its `.hex` read by Python `intelhex` equals
/// `llvm-objcopy -O ihex` read the same way (same bytes at the same addresses, same entry).
#[test]
fn firmware_image_matches_llvm_objcopy_on_the_thumbv7em_elf() {
    let elf = firmware_elf();
    let objcopy_ok = Command::new("llvm-objcopy")
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    if !elf.is_file() || !objcopy_ok || !intelhex_available() {
        let why = format!(
            "needs {} (cargo build -p firmware --release --target thumbv7em-none-eabihf), \
             llvm-objcopy (Debian llvm) and python3 intelhex; have ELF: {}, llvm-objcopy: {objcopy_ok}",
            elf.display(),
            elf.is_file()
        );
        assert!(!in_ci(), "{why}");
        eprintln!("SKIPPED: {why}");
        return;
    }
    let dir = scratch("fw");
    let (bin, hex) = (dir.join("fw.bin"), dir.join("fw.hex"));
    let run = |format: &str, out: &Path| {
        let o = modrob()
            .args(["firmware", "image"])
            .arg(&elf)
            .args(["--format", format, "-o"])
            .arg(out)
            .output()
            .unwrap();
        ok(&o, "firmware image")
    };
    let stdout = run("bin", &bin);
    assert!(
        stdout.contains("--binary-format bin --base-address 0x08008200"),
        "{stdout}"
    );
    run("hex", &hex);
    let (ref_bin, ref_hex) = (dir.join("ref.bin"), dir.join("ref.hex"));
    for (fmt, out) in [("binary", &ref_bin), ("ihex", &ref_hex)] {
        let o = Command::new("llvm-objcopy")
            .args(["-O", fmt])
            .arg(&elf)
            .arg(out)
            .output()
            .unwrap();
        ok(&o, "llvm-objcopy");
    }
    let mine = std::fs::read(&bin).unwrap();
    assert!(mine.len() > 1024, "{} bytes", mine.len());
    let reference = std::fs::read(&ref_bin).unwrap();
    let (min, bytes, v) = intelhex_read(&hex, &dir);
    let (rmin, rbytes, rv) = intelhex_read(&ref_hex, &dir);
    // llvm-objcopy 14 fills gaps between segments with 0x00 (it has no --gap-fill), modrob with
    // 0xFF (erased flash): compare inside the segments, and the gaps (none today) separately.
    assert_eq!(
        mine.len(),
        reference.len(),
        ".bin length ≠ llvm-objcopy -O binary"
    );
    let mut covered = vec![false; mine.len()];
    for seg in rv["segments"].as_array().unwrap() {
        let a = (seg[0].as_u64().unwrap() - rmin) as usize;
        let b = (seg[1].as_u64().unwrap() - rmin) as usize;
        assert!(
            mine[a..b] == reference[a..b],
            ".bin ≠ llvm-objcopy -O binary in segment {seg}: {}",
            difference(&mine[a..b], &reference[a..b])
        );
        covered[a..b].fill(true);
    }
    assert!(
        mine.iter().zip(&covered).all(|(&x, &c)| c || x == 0xFF),
        "gaps must be erased flash (0xFF)"
    );
    assert_eq!(
        min, 0x0800_8200,
        "the application links at the active slot's program"
    );
    assert_eq!((min, &v["segments"]), (rmin, &rv["segments"]));
    assert_eq!(v["start"], rv["start"], "entry point");
    assert!(
        bytes == rbytes,
        "hex ≠ llvm-objcopy -O ihex: {}",
        difference(&bytes, &rbytes)
    );
    assert!(bytes == mine, "hex ≠ bin: {}", difference(&bytes, &mine));

    // The same ELF with its first loadable segment moved onto the record region: refused, and
    // nothing written.
    let mut moved = std::fs::read(&elf).unwrap();
    let phoff = le(&moved, 0x1C) as usize;
    assert_eq!(le(&moved, phoff), 1, "first program header is PT_LOAD");
    moved[phoff + 12..phoff + 16].copy_from_slice(&0x0807_C000u32.to_le_bytes());
    let moved_elf = dir.join("moved.elf");
    std::fs::write(&moved_elf, &moved).unwrap();
    let refused = dir.join("refused.bin");
    for (input, want) in [
        (
            &moved_elf,
            "overlaps the record region 0x0807c000..0x08080000",
        ),
        (&bin, "not a 32-bit ELF file"),
    ] {
        let o = modrob()
            .args(["firmware", "image"])
            .arg(input)
            .args(["--format", "bin", "-o"])
            .arg(&refused)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success() && err.contains(want), "{err}");
        assert!(!refused.exists(), "nothing may be written");
    }
    let _ = std::fs::remove_dir_all(&dir);
}

/// The board's layout has firmware-update slots (the bootloader installs from them): a module of
/// the board geometry, provisioned with its record image, takes `modrob firmware pack`'s update
/// file over CAN. Afterwards the active slot at 0x08008000 holds exactly the file's bytes, the
/// backup slot at 0x08054000 the factory image, 0x1F56 serves the new version, and the record
/// is still the provisioned one. The update file is packed from the release ELF when it is built
/// (the program a user flashes), else from a stand-in program.
#[test]
fn a_provisioned_board_module_is_updated_over_can_into_its_slots() {
    use firmware::hal::ReadNorFlash;
    use modrob_lab::sim_bus::SimBus;
    use modrob_update::{SoftwareId, UpdateOptions, update};
    use protocol::sdo::client::ClientConfig;

    let dir = scratch("update");
    let file = tests::lwa4p_path();
    let rec = module_record("PB1.1");
    let bin = dir.join("pb11.bin");
    ok(&record_image(&file, "PB1.1", "bin", &bin), "record image");
    let mut seen = Seen::default();
    let mut asm = boot(&rec, std::fs::read(&bin).unwrap(), &mut seen);

    let elf = firmware_elf();
    let program = if elf.is_file() {
        elf
    } else {
        assert!(!in_ci(), "{} not built", elf.display());
        eprintln!(
            "note: {} not built, packing a stand-in program",
            elf.display()
        );
        let p = dir.join("prog.bin");
        std::fs::write(&p, sim::assembly::sim_program(7, 5000)).unwrap();
        p
    };
    let img_path = dir.join("fw.img");
    let o = modrob()
        .args(["firmware", "pack", "--version", "1.1.0", "--product-code"])
        .arg(rec.identity.product_code.to_string())
        .arg(&program)
        .arg("-o")
        .arg(&img_path)
        .output()
        .unwrap();
    ok(&o, "firmware pack");
    let img = std::fs::read(&img_path).unwrap();

    let opts = UpdateOptions {
        sdo: ClientConfig {
            timeout: Duration::from_millis(20),
            ..ClientConfig::default()
        },
        allow_other_product: false,
        boot_timeout: Duration::from_millis(2000),
        download_timeout: Duration::from_millis(60_000),
    };
    let n1 = protocol::cob::NodeId::new(1).unwrap();
    let r = update(&mut SimBus(&mut asm), n1, &img, &opts, &mut |_, _| {}).unwrap();
    assert_eq!(
        (r.old, r.new, r.rolled_back),
        (SoftwareId(0x0100_0000), SoftwareId(0x0101_0000), false)
    );
    let mut flash = asm.module(0).flash.clone();
    let mut active = vec![0u8; img.len()];
    flash.read(0x0800_8000 - 0x0800_0000, &mut active).unwrap();
    assert!(
        active == img,
        "the active slot differs from the update file"
    );
    let backup = firmware::update::verify_slot(
        &mut flash,
        firmware::update::Region {
            base: 0x0805_4000 - 0x0800_0000,
            len: 152 * 1024,
        },
    )
    .unwrap()
    .expect("the factory image is kept as the backup");
    assert_eq!(backup.software_id, 0x0100_0000);
    // The record region was not touched: the module still serves the provisioned record.
    let served = upload(&mut asm, 1, fod::RECORD, 0, Mode::Block, &mut seen).unwrap();
    assert_eq!(served, record_encode(&file, "PB1.1", &dir.join("pb11.rec")));
}

/// `modrob firmware pack` of the application ELF and of its `modrob firmware image --format bin`
/// output are the same file: the header, 0xFF to byte 512, then exactly the bin; the bootloader's
/// ELF (linked at 0x08000000) is refused and nothing is written.
#[test]
fn firmware_pack_takes_the_application_elf_or_its_bin_and_refuses_the_bootloader() {
    let elf = firmware_elf();
    let boot = elf.with_file_name("bootloader");
    if !elf.is_file() || !boot.is_file() {
        let why = format!(
            "needs {} and {} (cargo build -p firmware --release --target thumbv7em-none-eabihf)",
            elf.display(),
            boot.display()
        );
        assert!(!in_ci(), "{why}");
        eprintln!("SKIPPED: {why}");
        return;
    }
    let dir = scratch("pack");
    let pack = |program: &Path, out: &Path| {
        modrob()
            .args([
                "firmware",
                "pack",
                "--product-code",
                "1",
                "--version",
                "2.0.1",
            ])
            .arg(program)
            .arg("-o")
            .arg(out)
            .output()
            .unwrap()
    };
    let (bin, a, b) = (dir.join("fw.bin"), dir.join("a.img"), dir.join("b.img"));
    let o = modrob()
        .args(["firmware", "image"])
        .arg(&elf)
        .args(["--format", "bin", "-o"])
        .arg(&bin)
        .output()
        .unwrap();
    ok(&o, "firmware image");
    let stdout = ok(&pack(&elf, &a), "firmware pack ELF");
    assert!(
        stdout.contains("--binary-format bin --base-address 0x08008000"),
        "{stdout}"
    );
    ok(&pack(&bin, &b), "firmware pack bin");
    let (a, b, bin) = (
        std::fs::read(&a).unwrap(),
        std::fs::read(&b).unwrap(),
        std::fs::read(&bin).unwrap(),
    );
    assert!(
        a == b,
        "pack of the ELF ≠ pack of its bin: {}",
        difference(&a, &b)
    );
    assert_eq!(&a[..4], b"MRFW");
    assert_eq!(a.len(), 512 + bin.len());
    assert!(a[64..512].iter().all(|&x| x == 0xFF));
    assert!(
        a[512..] == bin[..],
        "the program after the header is not the bin"
    );
    // Software id 2.0.1 = 0x02000001 at bytes 16..20, product code 1 at 12..16.
    assert_eq!(&a[12..20], &[1, 0, 0, 0, 0x01, 0x00, 0x00, 0x02]);

    let c = dir.join("c.img");
    let o = pack(&boot, &c);
    assert!(!o.status.success(), "the bootloader ELF was packed");
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(
        stderr.contains("start at 0x08000000, not at the active slot's program 0x08008200"),
        "{stderr}"
    );
    assert!(!c.exists(), "a refused pack wrote {}", c.display());
}
