//! The linker scripts (what the linker places) agree with `firmware::layout` (what the firmware,
//! the bootloader, the host's provisioning and update images and the simulator use): `memory.x`
//! (the application) has its `FLASH` exactly the active slot's program and `RECORD` exactly the
//! record region, `memory-bootloader.x` has its `FLASH` exactly the bootloader region, and no
//! linked region overlaps another region of the layout. The layout itself is checked against the
//! literal map (README, `firmware/src/layout.rs`), and the release ELFs, when built, against the
//! regions they must stay in.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use firmware::layout::{
    ACTIVE_START, APP_LEN, APP_START, BACKUP_START, BOARD_LAYOUT, BOARD_UPDATE_LAYOUT, BOOT_LEN,
    BOOT_START, DFU_START, FLASH_BASE, FLASH_PAGE, FLASH_SIZE, RAM_LEN, RAM_START, RECORD_LEN,
    RECORD_START, RESUME_ADDR, SLOT_LEN, STATE_LEN, STATE_START,
};
use firmware::update::{IMAGE_OFFSET, Region as Slot};

/// A `MEMORY` region of a linker script: origin and length, bytes.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Region {
    origin: u64,
    length: u64,
}

/// Evaluates a linker-script expression of numbers (decimal, 0x hex, K/M suffixes), `+ - * /`,
/// parentheses and `ORIGIN(NAME)` / `LENGTH(NAME)` of regions defined before.
struct Expr<'a> {
    s: &'a [u8],
    i: usize,
    regions: &'a BTreeMap<String, Region>,
}

impl Expr<'_> {
    fn ws(&mut self) {
        while self.i < self.s.len() && self.s[self.i].is_ascii_whitespace() {
            self.i += 1;
        }
    }
    fn sum(&mut self) -> Result<u64, String> {
        let mut v = self.product()?;
        loop {
            self.ws();
            match self.s.get(self.i) {
                Some(b'+') => {
                    self.i += 1;
                    v = v.checked_add(self.product()?).ok_or("overflow")?;
                }
                Some(b'-') => {
                    self.i += 1;
                    v = v.checked_sub(self.product()?).ok_or("negative")?;
                }
                _ => return Ok(v),
            }
        }
    }
    fn product(&mut self) -> Result<u64, String> {
        let mut v = self.atom()?;
        loop {
            self.ws();
            match self.s.get(self.i) {
                Some(b'*') => {
                    self.i += 1;
                    v = v.checked_mul(self.atom()?).ok_or("overflow")?;
                }
                Some(b'/') => {
                    self.i += 1;
                    v = v.checked_div(self.atom()?).ok_or("division by zero")?;
                }
                _ => return Ok(v),
            }
        }
    }
    fn atom(&mut self) -> Result<u64, String> {
        self.ws();
        let rest = &self.s[self.i..];
        if rest.first() == Some(&b'(') {
            self.i += 1;
            let v = self.sum()?;
            self.ws();
            if self.s.get(self.i) != Some(&b')') {
                return Err(format!("missing ')' at byte {}", self.i));
            }
            self.i += 1;
            return Ok(v);
        }
        for (func, pick) in [("ORIGIN", true), ("LENGTH", false)] {
            if rest.starts_with(func.as_bytes()) {
                let open = self.i + func.len();
                let close = self.s[open..]
                    .iter()
                    .position(|&b| b == b')')
                    .ok_or(format!("unclosed {func}("))?
                    + open;
                let name = std::str::from_utf8(&self.s[open + 1..close])
                    .map_err(|e| e.to_string())?
                    .trim();
                let r = self
                    .regions
                    .get(name)
                    .ok_or(format!("{func}({name}) of an unknown region"))?;
                self.i = close + 1;
                return Ok(if pick { r.origin } else { r.length });
            }
        }
        let len = rest
            .iter()
            .position(|b| !b.is_ascii_alphanumeric())
            .unwrap_or(rest.len());
        let tok = std::str::from_utf8(&rest[..len]).map_err(|e| e.to_string())?;
        self.i += len;
        let (digits, scale) = match tok.as_bytes().last() {
            Some(b'K' | b'k') => (&tok[..tok.len() - 1], 1024),
            Some(b'M' | b'm') => (&tok[..tok.len() - 1], 1024 * 1024),
            _ => (tok, 1),
        };
        let v = match digits.strip_prefix("0x").or(digits.strip_prefix("0X")) {
            Some(hex) => u64::from_str_radix(hex, 16),
            None => digits.parse(),
        }
        .map_err(|e| format!("number {tok:?}: {e}"))?;
        Ok(v * scale)
    }
}

fn eval(expr: &str, regions: &BTreeMap<String, Region>) -> Result<u64, String> {
    let mut e = Expr {
        s: expr.as_bytes(),
        i: 0,
        regions,
    };
    let v = e.sum()?;
    e.ws();
    if e.i != e.s.len() {
        return Err(format!("unexpected {:?}", &expr[e.i..]));
    }
    Ok(v)
}

fn strip_comments(s: &str) -> String {
    let mut out = String::new();
    let mut rest = s;
    while let Some(start) = rest.find("/*") {
        out.push_str(&rest[..start]);
        match rest[start..].find("*/") {
            Some(end) => rest = &rest[start + end + 2..],
            None => return out,
        }
    }
    out.push_str(rest);
    out
}

/// The regions of the `MEMORY { … }` block: `NAME (attr) : ORIGIN = expr, LENGTH = expr`.
fn memory_regions(script: &str) -> Result<BTreeMap<String, Region>, String> {
    let script = strip_comments(script);
    let start = script.find("MEMORY").ok_or("no MEMORY block")?;
    let open = script[start..].find('{').ok_or("MEMORY without '{'")? + start;
    let close = script[open..].find('}').ok_or("MEMORY without '}'")? + open;
    let mut regions = BTreeMap::new();
    for line in script[open + 1..close].lines() {
        let line = line.trim();
        if line.is_empty() {
            continue;
        }
        let (name, def) = line
            .split_once(':')
            .ok_or(format!("region line without ':': {line:?}"))?;
        let name = name.split('(').next().unwrap_or(name).trim().to_string();
        let mut origin = None;
        let mut length = None;
        for part in def.split(',') {
            let (key, value) = part
                .split_once('=')
                .ok_or(format!("region {name}: {part:?} has no '='"))?;
            let v = eval(value.trim(), &regions).map_err(|e| format!("region {name}: {e}"))?;
            match key.trim() {
                "ORIGIN" | "org" | "o" => origin = Some(v),
                "LENGTH" | "len" | "l" => length = Some(v),
                other => return Err(format!("region {name}: unknown key {other:?}")),
            }
        }
        let (Some(origin), Some(length)) = (origin, length) else {
            return Err(format!("region {name}: ORIGIN or LENGTH missing"));
        };
        regions.insert(name, Region { origin, length });
    }
    Ok(regions)
}

const MEMORY_X: &str = include_str!("../memory.x");
const MEMORY_BOOTLOADER_X: &str = include_str!("../memory-bootloader.x");

#[test]
fn memory_x_record_region_is_the_layout_constant() {
    let regions = memory_regions(MEMORY_X).unwrap_or_else(|e| panic!("memory.x: {e}"));
    let record = regions
        .get("RECORD")
        .unwrap_or_else(|| panic!("memory.x has no RECORD region: {regions:?}"));
    assert_eq!(
        (record.origin, record.length),
        (u64::from(RECORD_START), u64::from(RECORD_LEN)),
        "memory.x RECORD (origin {:#x}, length {:#x}) differs from firmware::layout \
         (RECORD_START {RECORD_START:#x}, RECORD_LEN {RECORD_LEN:#x})",
        record.origin,
        record.length
    );
    let flash_end = u64::from(FLASH_BASE) + u64::from(FLASH_SIZE);
    assert!(
        record.origin >= u64::from(FLASH_BASE) && record.origin + record.length <= flash_end,
        "RECORD lies outside the flash"
    );
    for (name, r) in &regions {
        if name == "RECORD" {
            continue;
        }
        let overlaps =
            r.origin < record.origin + record.length && record.origin < r.origin + r.length;
        assert!(
            !overlaps,
            "memory.x region {name} ({:#x}..{:#x}) overlaps RECORD ({:#x}..{:#x})",
            r.origin,
            r.origin + r.length,
            record.origin,
            record.origin + record.length
        );
    }
}

#[test]
fn the_parser_reads_what_memory_x_may_say() {
    let regions = memory_regions(
        "/* c */ MEMORY {\n FLASH (rx) : ORIGIN = 0x08000000, LENGTH = 512K - 16K\n \
         SLOT : ORIGIN = ORIGIN(FLASH) + 2 * (8K), LENGTH = 1M / 4\n}",
    )
    .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        regions["FLASH"],
        Region {
            origin: 0x0800_0000,
            length: 496 * 1024
        }
    );
    assert_eq!(
        regions["SLOT"],
        Region {
            origin: 0x0800_4000,
            length: 256 * 1024
        }
    );
    // A RECORD region at another address is told apart.
    let moved = MEMORY_X.replace("0x0807C000", "0x0807A000");
    let r = memory_regions(&moved).unwrap_or_else(|e| panic!("{e}"));
    assert_ne!(r["RECORD"].origin, u64::from(RECORD_START));
}

fn regions_of(name: &str, script: &str) -> BTreeMap<String, Region> {
    memory_regions(script).unwrap_or_else(|e| panic!("{name}: {e}"))
}

fn region(name: &str, regions: &BTreeMap<String, Region>, r: &str) -> (u64, u64) {
    let x = regions
        .get(r)
        .unwrap_or_else(|| panic!("{name} has no {r} region: {regions:?}"));
    (x.origin, x.length)
}

/// The map as the README and `firmware/src/layout.rs` state it (literal addresses).
#[test]
fn the_board_layout_is_the_documented_map() {
    assert_eq!((BOOT_START, BOOT_LEN), (0x0800_0000, 32 * 1024));
    assert_eq!(SLOT_LEN, 152 * 1024);
    assert_eq!(
        (ACTIVE_START, DFU_START, BACKUP_START),
        (0x0800_8000, 0x0802_E000, 0x0805_4000)
    );
    assert_eq!((STATE_START, STATE_LEN), (0x0807_A000, 4096));
    assert_eq!((APP_START, APP_LEN), (0x0800_8200, 152 * 1024 - 0x200));
    assert_eq!((RECORD_START, RECORD_LEN), (0x0807_C000, 16 * 1024));
    // The firmware's update slots are these addresses as flash-driver offsets.
    let u = BOARD_LAYOUT
        .update
        .expect("the board layout has update slots");
    assert_eq!(u, BOARD_UPDATE_LAYOUT);
    let abs = |s: Slot| (FLASH_BASE + s.base, s.len);
    assert_eq!(abs(u.active), (0x0800_8000, 152 * 1024));
    assert_eq!(abs(u.dfu), (0x0802_E000, 152 * 1024));
    assert_eq!(abs(u.backup), (0x0805_4000, 152 * 1024));
    assert_eq!(abs(u.state), (0x0807_A000, 4096));
    assert_eq!(BOARD_LAYOUT.record_base, 0x7_C000);
}

/// Every region of the layout: inside the flash, page-aligned, no two overlapping; the program
/// starts 512-byte aligned (VTOR) after the image header.
#[test]
fn layout_regions_are_page_aligned_inside_the_flash_and_disjoint() {
    let u = BOARD_UPDATE_LAYOUT;
    let regions: [(&str, u64, u64); 6] = [
        ("bootloader", BOOT_START.into(), BOOT_LEN.into()),
        (
            "active",
            (FLASH_BASE + u.active.base).into(),
            u.active.len.into(),
        ),
        ("dfu", (FLASH_BASE + u.dfu.base).into(), u.dfu.len.into()),
        (
            "backup",
            (FLASH_BASE + u.backup.base).into(),
            u.backup.len.into(),
        ),
        (
            "state",
            (FLASH_BASE + u.state.base).into(),
            u.state.len.into(),
        ),
        ("record", RECORD_START.into(), RECORD_LEN.into()),
    ];
    let (lo, hi) = (
        u64::from(FLASH_BASE),
        u64::from(FLASH_BASE) + u64::from(FLASH_SIZE),
    );
    for (i, &(n, a, l)) in regions.iter().enumerate() {
        assert!(
            a >= lo && a + l <= hi,
            "{n} {a:#x}+{l:#x} outside the flash"
        );
        let page = u64::from(FLASH_PAGE);
        assert!(
            a % page == 0 && l % page == 0,
            "{n} {a:#x}+{l:#x} not page-aligned"
        );
        for &(m, b, k) in &regions[i + 1..] {
            assert!(
                a + l <= b || b + k <= a,
                "{n} {a:#x}..{:#x} overlaps {m} {b:#x}..{:#x}",
                a + l,
                b + k
            );
        }
    }
    assert_eq!(
        APP_START % 512,
        0,
        "VTOR needs the vector table 512-byte aligned"
    );
    assert_eq!(APP_START, ACTIVE_START + IMAGE_OFFSET);
    assert!(u.capacity() == APP_LEN);
}

/// `memory.x` links the application exactly at the active slot's program, `memory-bootloader.x`
/// the bootloader exactly at its region; both link the same RAM, which does not hold the
/// node-ID resume words.
#[test]
fn linker_scripts_are_the_layout() {
    let app = regions_of("memory.x", MEMORY_X);
    let boot = regions_of("memory-bootloader.x", MEMORY_BOOTLOADER_X);
    assert_eq!(
        region("memory.x", &app, "FLASH"),
        (u64::from(APP_START), u64::from(APP_LEN)),
        "memory.x FLASH differs from firmware::layout APP_START/APP_LEN"
    );
    assert_eq!(
        region("memory-bootloader.x", &boot, "FLASH"),
        (u64::from(BOOT_START), u64::from(BOOT_LEN)),
        "memory-bootloader.x FLASH differs from firmware::layout BOOT_START/BOOT_LEN"
    );
    let ram = (u64::from(RAM_START), u64::from(RAM_LEN));
    assert_eq!(region("memory.x", &app, "RAM"), ram);
    assert_eq!(region("memory-bootloader.x", &boot, "RAM"), ram);
    let resume = u64::from(RESUME_ADDR);
    assert!(
        !(ram.0..ram.0 + ram.1).contains(&resume)
            && !(ram.0..ram.0 + ram.1).contains(&(resume + 7)),
        "the resume words {resume:#x} lie in the linked RAM"
    );
    // The bootloader's script has nothing but its flash and the RAM.
    assert_eq!(boot.keys().collect::<Vec<_>>(), ["FLASH", "RAM"]);
}

/// The allocated sections of an ELF32: (name, address, size, has contents in the file).
fn elf_sections(path: &Path) -> Vec<(String, u64, u64, bool)> {
    let elf = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(elf.len() > 52 && &elf[..4] == b"\x7fELF" && elf[4] == 1 && elf[5] == 1);
    let u16at = |o: usize| u64::from(u16::from_le_bytes([elf[o], elf[o + 1]]));
    let u32at = |o: usize| {
        u64::from(u32::from_le_bytes([
            elf[o],
            elf[o + 1],
            elf[o + 2],
            elf[o + 3],
        ]))
    };
    let (shoff, shentsize, shnum, shstrndx) = (
        u32at(0x20) as usize,
        u16at(0x2E) as usize,
        u16at(0x30) as usize,
        u16at(0x32) as usize,
    );
    let sh = |i: usize, f: usize| u32at(shoff + i * shentsize + 4 * f);
    let strtab = sh(shstrndx, 4) as usize;
    let mut out = Vec::new();
    for i in 0..shnum {
        let (name, typ, flags, addr, size) =
            (sh(i, 0) as usize, sh(i, 1), sh(i, 2), sh(i, 3), sh(i, 5));
        if flags & 0x2 == 0 || size == 0 {
            continue; // not allocated
        }
        let start = strtab + name;
        let end = start + elf[start..].iter().position(|&b| b == 0).unwrap_or(0);
        let name = String::from_utf8_lossy(&elf[start..end]).into_owned();
        out.push((name, addr, size, typ != 8));
    }
    out
}

fn release_elf(name: &str) -> PathBuf {
    let target = std::env::var_os("CARGO_TARGET_DIR").map_or_else(
        || Path::new(env!("CARGO_MANIFEST_DIR")).join("../target"),
        PathBuf::from,
    );
    target.join("thumbv7em-none-eabihf/release").join(name)
}

/// The built release ELFs (`cargo build -p firmware --release --target thumbv7em-none-eabihf`):
/// every flash section of the application lies in the active slot's program area and its
/// vector table starts there; the bootloader's in the bootloader region, table at 0x08000000.
/// Skipped (with a note) when the ELFs are not built; in CI (`CI` set) a missing ELF fails.
#[test]
fn the_release_elfs_stay_in_their_regions() {
    let ci = std::env::var("CI").is_ok_and(|v| !v.is_empty() && v != "false");
    for (bin, start, len) in [
        ("firmware", APP_START, APP_LEN),
        ("bootloader", BOOT_START, BOOT_LEN),
    ] {
        let elf = release_elf(bin);
        if !elf.is_file() {
            assert!(!ci, "{} not built", elf.display());
            eprintln!("SKIPPED: {} not built", elf.display());
            continue;
        }
        let (lo, hi) = (u64::from(start), u64::from(start) + u64::from(len));
        let mut flash_bytes = 0;
        let mut table = None;
        for (name, addr, size, contents) in elf_sections(&elf) {
            let in_flash =
                (u64::from(FLASH_BASE)..u64::from(FLASH_BASE + FLASH_SIZE)).contains(&addr);
            if name == ".vector_table" {
                table = Some(addr);
            }
            if in_flash && contents {
                assert!(
                    addr >= lo && addr + size <= hi,
                    "{bin}: section {name} {addr:#x}..{:#x} outside {lo:#x}..{hi:#x}",
                    addr + size
                );
                flash_bytes += size;
            }
        }
        assert_eq!(table, Some(lo), "{bin}: .vector_table not at {lo:#x}");
        eprintln!(
            "{bin}: {flash_bytes} flash bytes of {len} ({:.1} %)",
            100.0 * flash_bytes as f64 / f64::from(len)
        );
    }
}
