//! `memory.x` (what the linker places) agrees with `firmware::layout` (what the firmware, the host's
//! provisioning images and the simulator use): the `RECORD` region is exactly the record region,
//! and no other region overlaps it, so the program can never be linked over the record.

use std::collections::BTreeMap;

use firmware::layout::{FLASH_BASE, FLASH_SIZE, RECORD_LEN, RECORD_START};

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
