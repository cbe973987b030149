#!/usr/bin/env python3
"""A CiA 306 (EDS, DS 306 v1.3) lint, written independently of modrob's EDS writer.

Usage: eds_lint.py FILE.eds [FILE.eds ...]   — prints every finding as `FILE: [SECTION] KEY: what`
and exits 1 if there is any, else prints `FILE: OK` per file and exits 0. As a module:
`lint(text) -> list[str]`.

Checks:
  * sections [FileInfo], [DeviceInfo], [MandatoryObjects], [OptionalObjects],
    [ManufacturerObjects] present with the keys CiA 306 requires; no duplicate section or key;
  * each object list: `SupportedObjects=N` and keys 1..N, each a 16-bit hex index with its own
    [XXXX] section; mandatory objects 0x1000, 0x1001, 0x1018 listed as mandatory; optional objects
    in 0x1000..0x1FFF or 0x6000..0xFFFF, manufacturer objects in 0x2000..0x5FFF; every object
    section is listed exactly once;
  * every object: ParameterName, ObjectType one of 0x2 (DOMAIN), 0x7 (VAR), 0x8 (ARRAY),
    0x9 (RECORD); a VAR/DOMAIN entry has a known DataType code, an AccessType of
    ro/wo/rw/rwr/rww/const, PDOMapping 0 or 1 (1 only for a fixed-size type), a DefaultValue that
    parses for its type (integers in range, `$NODEID+…` allowed); a DOMAIN object has DataType
    0x000F; an ARRAY/RECORD has SubNumber equal to its [XXXXsubN] sections, a sub-index 0 of
    type UNSIGNED8 whose default is the highest sub-index present (a PDO mapping's: any count);
    no [XXXXsubN] without [XXXX];
  * [DeviceInfo] NrOfRXPDO / NrOfTXPDO equal the RPDO (0x1400..0x15FF) / TPDO (0x1800..0x19FF)
    communication objects present, and each has its mapping object (0x1600.. / 0x1A00..).
"""

import re
import sys

# CiA 301 data type codes with their size in bytes (None: variable length).
DATA_TYPES = {
    0x0001: ("BOOLEAN", 1), 0x0002: ("INTEGER8", 1), 0x0003: ("INTEGER16", 2),
    0x0004: ("INTEGER32", 4), 0x0005: ("UNSIGNED8", 1), 0x0006: ("UNSIGNED16", 2),
    0x0007: ("UNSIGNED32", 4), 0x0008: ("REAL32", 4), 0x0009: ("VISIBLE_STRING", None),
    0x000A: ("OCTET_STRING", None), 0x000B: ("UNICODE_STRING", None),
    0x000F: ("DOMAIN", None), 0x0010: ("INTEGER24", 3), 0x0011: ("REAL64", 8),
    0x0012: ("INTEGER40", 5), 0x0013: ("INTEGER48", 6), 0x0014: ("INTEGER56", 7),
    0x0015: ("INTEGER64", 8), 0x0016: ("UNSIGNED24", 3), 0x0018: ("UNSIGNED40", 5),
    0x0019: ("UNSIGNED48", 6), 0x001A: ("UNSIGNED56", 7), 0x001B: ("UNSIGNED64", 8),
}
SIGNED = {0x0002, 0x0003, 0x0004, 0x0010, 0x0012, 0x0013, 0x0014, 0x0015}
UNSIGNED = {0x0001, 0x0005, 0x0006, 0x0007, 0x0016, 0x0018, 0x0019, 0x001A, 0x001B}
REALS = {0x0008, 0x0011}
ACCESS = {"ro", "wo", "rw", "rwr", "rww", "const"}
OBJECT_TYPES = {0x2: "DOMAIN", 0x7: "VAR", 0x8: "ARRAY", 0x9: "RECORD"}

FILE_INFO_KEYS = ["FileName", "FileVersion", "FileRevision", "EDSVersion", "Description",
                  "CreationTime", "CreationDate", "CreatedBy"]
DEVICE_INFO_KEYS = ["VendorName", "VendorNumber", "ProductName", "ProductNumber",
                    "RevisionNumber", "OrderCode"] + [
    f"BaudRate_{b}" for b in (10, 20, 50, 125, 250, 500, 800, 1000)] + [
    "SimpleBootUpMaster", "SimpleBootUpSlave", "Granularity", "DynamicChannelsSupported",
    "GroupMessaging", "NrOfRXPDO", "NrOfTXPDO", "LSS_Supported"]
LISTS = ["MandatoryObjects", "OptionalObjects", "ManufacturerObjects"]


def parse(text, findings):
    """INI sections in file order: {name: {key: value}}; duplicates are findings."""
    sections = {}
    cur = None
    for n, raw in enumerate(text.splitlines(), start=1):
        line = raw.strip()
        if not line or line.startswith(";"):
            continue
        m = re.fullmatch(r"\[(.+)\]", line)
        if m:
            cur = m.group(1)
            if cur.lower() in (s.lower() for s in sections):
                findings.append(f"line {n}: duplicate section [{cur}]")
            sections.setdefault(cur, {})
            continue
        if cur is None:
            findings.append(f"line {n}: {line!r} before any section")
            continue
        if "=" not in line:
            findings.append(f"line {n}: [{cur}] {line!r} is not KEY=VALUE")
            continue
        k, v = line.split("=", 1)
        k, v = k.strip(), v.strip()
        if k in sections[cur]:
            findings.append(f"line {n}: [{cur}] duplicate key {k}")
        sections[cur][k] = v
    return sections


def parse_int(s):
    """A CiA 306 integer: 0x hex, leading-0 octal, or decimal (signed). None if it does not parse."""
    s = s.strip()
    try:
        neg = s.startswith("-")
        body = s[1:] if neg else s
        if body.lower().startswith("0x"):
            v = int(body[2:], 16)
        elif len(body) > 1 and body.startswith("0"):
            v = int(body[1:], 8)
        else:
            v = int(body, 10)
        return -v if neg else v
    except ValueError:
        return None


def check_default(where, dt, value, findings):
    if dt in (0x0009, 0x000A, 0x000B, 0x000F):
        return
    v = value.strip()
    if v.upper().startswith("$NODEID"):
        rest = v[len("$NODEID"):].strip()
        if rest and (not rest.startswith("+") or parse_int(rest[1:]) is None):
            findings.append(f"{where} DefaultValue: {value!r} is not $NODEID+integer")
        elif dt not in UNSIGNED:
            findings.append(f"{where} DefaultValue: $NODEID in a non-unsigned type {dt:#06x}")
        return
    if dt in REALS:
        try:
            float(v)
        except ValueError:
            findings.append(f"{where} DefaultValue: {value!r} is not a real number")
        return
    x = parse_int(v)
    if x is None:
        findings.append(f"{where} DefaultValue: {value!r} is not an integer")
        return
    size = DATA_TYPES[dt][1]
    bits = 1 if dt == 0x0001 else 8 * size
    lo, hi = ((-(1 << (bits - 1)), (1 << (bits - 1)) - 1) if dt in SIGNED else (0, (1 << bits) - 1))
    if not lo <= x <= hi:
        findings.append(f"{where} DefaultValue: {value} outside {DATA_TYPES[dt][0]} ({lo}..{hi})")


def check_entry(where, keys, findings, is_domain_object=False):
    """The keys of a VAR/DOMAIN object or of a sub-index section."""
    for k in ("ParameterName", "DataType", "AccessType"):
        if k not in keys:
            findings.append(f"{where}: no {k}")
    dt = parse_int(keys.get("DataType", ""))
    if "DataType" in keys and dt not in DATA_TYPES:
        findings.append(f"{where} DataType: {keys['DataType']!r} is not a CiA 301 data type")
        dt = None
    if is_domain_object and dt is not None and dt != 0x000F:
        findings.append(f"{where} DataType: a DOMAIN object (ObjectType=0x2) must be 0x000F")
    acc = keys.get("AccessType")
    if acc is not None and acc.lower() not in ACCESS:
        findings.append(f"{where} AccessType: {acc!r} is not one of {sorted(ACCESS)}")
    pdo = keys.get("PDOMapping", "0")
    if pdo not in ("0", "1"):
        findings.append(f"{where} PDOMapping: {pdo!r} is not 0 or 1")
    elif pdo == "1" and dt is not None and DATA_TYPES[dt][1] is None:
        findings.append(f"{where} PDOMapping=1 for variable-length {DATA_TYPES[dt][0]}")
    if dt is not None and "DefaultValue" in keys:
        check_default(where, dt, keys["DefaultValue"], findings)
    return dt


def lint(text):
    findings = []
    s = parse(text, findings)
    for name, required in (("FileInfo", FILE_INFO_KEYS), ("DeviceInfo", DEVICE_INFO_KEYS)):
        if name not in s:
            findings.append(f"[{name}] missing")
            continue
        for k in required:
            if k not in s[name]:
                findings.append(f"[{name}] {k} missing")
    if s.get("FileInfo", {}).get("EDSVersion") not in (None, "4.0"):
        findings.append(f"[FileInfo] EDSVersion: {s['FileInfo']['EDSVersion']!r}, expected 4.0")
    for k in ("BaudRate_1000", "SimpleBootUpSlave", "LSS_Supported"):
        v = s.get("DeviceInfo", {}).get(k)
        if v is not None and v not in ("0", "1"):
            findings.append(f"[DeviceInfo] {k}: {v!r} is not 0 or 1")

    object_sections = {k.upper(): k for k in s if re.fullmatch(r"[0-9A-Fa-f]{4}", k)}
    sub_sections = {}
    for k in s:
        m = re.fullmatch(r"([0-9A-Fa-f]{4})sub([0-9A-Fa-f]{1,2})", k)
        if m:
            sub_sections.setdefault(int(m.group(1), 16), {})[int(m.group(2), 16)] = k
    listed = {}
    for lst in LISTS:
        if lst not in s:
            findings.append(f"[{lst}] missing")
            continue
        keys = s[lst]
        n = parse_int(keys.get("SupportedObjects", ""))
        if n is None:
            findings.append(f"[{lst}] SupportedObjects missing or not a number")
            continue
        extra = set(keys) - {"SupportedObjects"} - {str(i) for i in range(1, n + 1)}
        if extra:
            findings.append(f"[{lst}] keys {sorted(extra)} beyond SupportedObjects={n}")
        for i in range(1, n + 1):
            v = keys.get(str(i))
            if v is None:
                findings.append(f"[{lst}] {i} missing (SupportedObjects={n})")
                continue
            idx = parse_int(v)
            if idx is None or not 0 <= idx <= 0xFFFF:
                findings.append(f"[{lst}] {i}: {v!r} is not an object index")
                continue
            if idx in listed:
                findings.append(f"[{lst}] {i}: {idx:#06x} already listed in [{listed[idx]}]")
            listed[idx] = lst
            if f"{idx:04X}" not in object_sections:
                findings.append(f"[{lst}] {i}: {idx:#06x} has no [{idx:04X}] section")
            ok = {"MandatoryObjects": lambda x: True,
                  "OptionalObjects": lambda x: 0x1000 <= x <= 0x1FFF or x >= 0x6000,
                  "ManufacturerObjects": lambda x: 0x2000 <= x <= 0x5FFF}[lst]
            if not ok(idx):
                findings.append(f"[{lst}] {i}: {idx:#06x} does not belong in this list")
    for idx in (0x1000, 0x1001, 0x1018):
        if listed.get(idx) != "MandatoryObjects":
            findings.append(f"[MandatoryObjects] {idx:#06x} not listed as mandatory")
    for sec in object_sections.values():
        idx = int(sec, 16)
        if idx not in listed and idx >= 0x1000:
            findings.append(f"[{sec}] is in no object list")

    for sec in object_sections.values():
        idx = int(sec, 16)
        keys = s[sec]
        where = f"[{sec}]"
        if "ParameterName" not in keys:
            findings.append(f"{where}: no ParameterName")
        ot = parse_int(keys.get("ObjectType", "0x7"))
        if ot not in OBJECT_TYPES:
            findings.append(f"{where} ObjectType: {keys.get('ObjectType')!r} is not 0x2/0x7/0x8/0x9")
            continue
        subs = sub_sections.get(idx, {})
        if ot in (0x2, 0x7):
            if subs:
                findings.append(f"{where}: a {OBJECT_TYPES[ot]} has sub-index sections {sorted(subs)}")
            check_entry(where, keys, findings, is_domain_object=ot == 0x2)
            continue
        n = parse_int(keys.get("SubNumber", ""))
        if n is None:
            findings.append(f"{where}: {OBJECT_TYPES[ot]} without SubNumber")
        elif n != len(subs):
            findings.append(f"{where} SubNumber={n} but {len(subs)} [{sec}subN] sections")
        if 0 not in subs:
            findings.append(f"{where}: {OBJECT_TYPES[ot]} without sub-index 0")
        for sub, subsec in sorted(subs.items()):
            dt = check_entry(f"[{subsec}]", s[subsec], findings)
            if sub == 0:
                if dt != 0x0005:
                    findings.append(f"[{subsec}] DataType: sub-index 0 must be UNSIGNED8 (0x0005)")
                hi = parse_int(s[subsec].get("DefaultValue", ""))
                # (A PDO mapping's sub-index 0 is the number of mapped objects instead.)
                mapping = 0x1600 <= idx <= 0x17FF or 0x1A00 <= idx <= 0x1BFF
                if hi is not None and not mapping and hi != max(subs):
                    findings.append(f"[{subsec}] DefaultValue={hi} but the highest sub-index "
                                    f"present is {max(subs)}")
    for idx, subs in sub_sections.items():
        if f"{idx:04X}" not in object_sections:
            findings.append(f"[{next(iter(subs.values()))}] without its object [{idx:04X}]")

    dev = s.get("DeviceInfo", {})
    for key, lo, hi, map_base in (("NrOfRXPDO", 0x1400, 0x15FF, 0x1600),
                                  ("NrOfTXPDO", 0x1800, 0x19FF, 0x1A00)):
        comm = [i for i in listed if lo <= i <= hi]
        want = parse_int(dev.get(key, ""))
        if want is not None and want != len(comm):
            findings.append(f"[DeviceInfo] {key}={want} but {len(comm)} PDO communication "
                            f"objects ({lo:#06x}..{hi:#06x}) are listed")
        for c in comm:
            m = map_base + (c - lo)
            if m not in listed:
                findings.append(f"[{c:04X}] PDO communication object without mapping {m:#06x}")
    return findings


def main(paths):
    bad = 0
    for p in paths:
        with open(p, encoding="latin-1", newline="") as f:
            text = f.read()
        found = lint(text)
        for x in found:
            print(f"{p}: {x}")
        if found:
            bad += 1
        else:
            print(f"{p}: OK")
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
