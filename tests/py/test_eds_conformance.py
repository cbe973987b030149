#!/usr/bin/env python3
"""CiA 301 / 402 conformance of the simulated modules, walked with python `canopen` (2.4.1).

Usage: test_eds_conformance.py MODROB_BINARY MODULES_TOML ASSEMBLY WORKDIR

1. EDS lint (`eds_lint.py`, CiA 306) of `modrob eds` for every module of MODULES_TOML (every
   module kind the file has).
2. Starts `modrob sim --socketcand 127.0.0.1:0 --node-ids stored --no-plant` for ASSEMBLY and
   connects python-can's socketcand interface. For every node k (the k-th module), with its EDS
   loaded by `net.add_node(k, eds)`:
   * every object / sub-index of the EDS is uploaded: readable ones must answer with exactly the
     size of the declared data type (strings: ASCII; DOMAIN: any length) and decode with the EDS
     type; `const` ones must read their EDS default; write-only ones must abort 0x06010001;
   * every `ro`/`const` entry is downloaded to (the type's size of zeros) and must abort
     0x06010002;
   * the CiA 301 objects a module needs: 0x1001 (U8), 0x1005 = 0x80, 0x1014 = 0x80 + k,
     0x1017 (U16), 0x1018:0..4 (sub 0 = 4); 0x1005 accepts 0x80 and 0x80000080 and refuses a
     SYNC producer (0x40000080) with 0x06090030; 0x1014 takes bit 31 (EMCY off) and refuses another
     CAN-ID with 0x06090030;
   * a joint is a CiA 402 drive: 0x1000 = 0x00020192, 0x6502 = 0x200 (bit 9, cyclic synchronous
     torque), its EDS lists 0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076,
     0x6077, 0x6502; a link or end effector is not: 0x1000 = 0, no object 0x6000..0x9FFF in its EDS
     and 0x6040 / 0x6502 abort 0x06020000 on the bus, no PDOs (NrOfRXPDO = NrOfTXPDO = 0).
Expected values here are CiA 301 / 402 numbers written by hand, not taken from modrob's code.
Prints one line per module and `OK: N modules of assembly A, M entries walked`; raises on the
first mismatch, naming node, module, object and sub-index.
"""

import struct
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import canopen
from canopen.objectdictionary import ODArray, ODRecord, ODVariable

sys.path.insert(0, str(Path(__file__).parent))
import eds_lint  # noqa: E402

SIZES = {0x0001: 1, 0x0002: 1, 0x0003: 2, 0x0004: 4, 0x0005: 1, 0x0006: 2, 0x0007: 4,
         0x0008: 4, 0x0011: 8, 0x0015: 8, 0x001B: 8}
VISIBLE_STRING, DOMAIN = 0x0009, 0x000F
READ_ONLY, WRITE_ONLY, NO_OBJECT, INVALID_VALUE = 0x06010002, 0x06010001, 0x06020000, 0x06090030
DRIVE_OBJECTS = [0x6040, 0x6041, 0x6060, 0x6061, 0x6064, 0x606C, 0x6071, 0x6072, 0x6076, 0x6077,
                 0x6502]


def run(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def abort_code(fn):
    """The SDO abort code `fn()` raises, or None if it succeeds."""
    try:
        fn()
    except canopen.SdoAbortedError as e:
        return e.code
    return None


def entries(od):
    """Every entry of the EDS's objects (not the dummy data types 0x0002..0x0007 python-canopen
    adds for [DummyUsage]: they are mapping placeholders, not SDO objects)."""
    for obj in od.values():
        if obj.index < 0x1000:
            continue
        if isinstance(obj, (ODRecord, ODArray)):
            yield from obj.values()
        elif isinstance(obj, ODVariable):
            yield obj


def u32(node, index, sub=0):
    return struct.unpack("<I", node.sdo.upload(index, sub))[0]


def walk(node, k, name, kind, od):
    where = f"node {k} ({name}, {kind})"
    n = 0
    for var in entries(od):
        n += 1
        at = f"{where} {var.index:#06x}:{var.subindex}"
        acc = var.access_type
        if acc == "wo":
            code = abort_code(lambda: node.sdo.upload(var.index, var.subindex))
            assert code == WRITE_ONLY, f"{at}: reading write-only gave {code and hex(code)}"
            continue
        try:
            data = node.sdo.upload(var.index, var.subindex)
        except canopen.SdoAbortedError as e:
            raise AssertionError(f"{at} ({var.name}, {acc}): upload aborted {e.code:#010x}") from e
        size = SIZES.get(var.data_type)
        if size is not None:
            assert len(data) == size, (f"{at}: {len(data)} bytes for data type "
                                       f"{var.data_type:#06x} ({size} bytes)")
            var.decode_raw(data)
        elif var.data_type == VISIBLE_STRING:
            data.decode("ascii")
        else:
            assert var.data_type == DOMAIN, f"{at}: unexpected data type {var.data_type:#06x}"
        if acc == "const" and var.default is not None:
            assert var.decode_raw(data) == var.default, (f"{at}: const reads "
                                                         f"{var.decode_raw(data)}, EDS default "
                                                         f"{var.default}")
        if acc in ("ro", "const"):
            zeros = bytes(size or 1)
            code = abort_code(lambda: node.sdo.download(var.index, var.subindex, zeros))
            assert code == READ_ONLY, f"{at}: writing {acc} gave {code and hex(code)}"
    return n


def cia301(node, k, name):
    where = f"node {k} ({name})"
    assert len(node.sdo.upload(0x1001, 0)) == 1, f"{where}: 0x1001 is not U8"
    assert len(node.sdo.upload(0x1017, 0)) == 2, f"{where}: 0x1017 is not U16"
    assert node.sdo.upload(0x1018, 0) == b"\x04", f"{where}: 0x1018:0 is not 4"
    for s in (1, 2, 3, 4):
        assert len(node.sdo.upload(0x1018, s)) == 4, f"{where}: 0x1018:{s} is not U32"
    assert u32(node, 0x1005) == 0x80, f"{where}: 0x1005 = {u32(node, 0x1005):#x}"
    assert u32(node, 0x1014) == 0x80 + k, f"{where}: 0x1014 = {u32(node, 0x1014):#x}"
    # SYNC: a consumer; bit 31 is don't-care, bit 30 (producer) is refused.
    code = abort_code(lambda: node.sdo.download(0x1005, 0, struct.pack("<I", 0x4000_0080)))
    assert code == INVALID_VALUE, f"{where}: 0x1005 ← SYNC producer gave {code and hex(code)}"
    node.sdo.download(0x1005, 0, struct.pack("<I", 0x8000_0080))
    assert u32(node, 0x1005) == 0x8000_0080, f"{where}: 0x1005 did not keep bit 31"
    node.sdo.download(0x1005, 0, struct.pack("<I", 0x80))
    # EMCY: bit 31 switches it off; another CAN-ID is refused.
    code = abort_code(lambda: node.sdo.download(0x1014, 0, struct.pack("<I", 0x100)))
    assert code == INVALID_VALUE, f"{where}: 0x1014 ← 0x100 gave {code and hex(code)}"
    node.sdo.download(0x1014, 0, struct.pack("<I", 0x8000_0000 | (0x80 + k)))
    assert u32(node, 0x1014) == 0x8000_0000 | (0x80 + k), f"{where}: 0x1014 bit 31 not kept"
    node.sdo.download(0x1014, 0, struct.pack("<I", 0x80 + k))
    assert u32(node, 0x1014) == 0x80 + k, f"{where}: 0x1014 not restored"


def profile(node, k, name, kind, od, eds_text):
    where = f"node {k} ({name}, {kind})"
    device_type = u32(node, 0x1000)
    in_eds = sorted(i for i in od.indices if 0x6000 <= i <= 0x9FFF)
    if kind == "joint":
        assert device_type == 0x0002_0192, f"{where}: device type {device_type:#x}"
        assert u32(node, 0x6502) == 0x200, f"{where}: 0x6502 = {u32(node, 0x6502):#x}"
        missing = [hex(i) for i in DRIVE_OBJECTS if i not in od.indices]
        assert not missing, f"{where}: EDS lacks CiA 402 objects {missing}"
    else:
        assert device_type == 0, f"{where}: device type {device_type:#x} claims a profile"
        assert not in_eds, f"{where}: EDS lists profile objects {[hex(i) for i in in_eds]}"
        for i in (0x6040, 0x6502):
            code = abort_code(lambda: node.sdo.upload(i, 0))
            assert code == NO_OBJECT, f"{where}: {i:#06x} gave {code and hex(code)}"
        for key in ("NrOfRXPDO=0", "NrOfTXPDO=0"):
            assert key in eds_text, f"{where}: EDS does not say {key}"


# Each mutation of a good EDS must draw a finding naming it (the lint can fail).
LINT_MUTATIONS = [
    ("SubNumber=5", "SubNumber=6", "SubNumber=6 but 5"),
    ("[1000]\r\nParameterName=Device type\r\nObjectType=0x7\r\nDataType=0x0007",
     "[1000]\r\nParameterName=Device type\r\nObjectType=0x7\r\nDataType=0x0017",
     "[1000] DataType"),
    ("AccessType=ro", "AccessType=readonly", "AccessType"),
    ("2=0x1001", "2=0x1002", "0x1001 not listed as mandatory"),
    ("NrOfRXPDO=1", "NrOfRXPDO=2", "NrOfRXPDO=2 but 1"),
    ("ObjectType=0x9", "ObjectType=0x5", "ObjectType"),
    ("DefaultValue=0x4", "DefaultValue=0x104", "DefaultValue"),
    ("[2000]\r\nParameterName=Module record\r\nObjectType=0x2\r\nDataType=0x000F",
     "[2000]\r\nParameterName=Module record\r\nObjectType=0x2\r\nDataType=0x0007",
     "DOMAIN object"),
    ("[FileInfo]\r\nFileName=", "[FileInfo]\r\nFile=", "FileName missing"),
]


def lint_can_fail(text, name):
    for old, new, want in LINT_MUTATIONS:
        assert old in text, f"lint self-check: {old!r} not in the EDS of {name}"
        found = eds_lint.lint(text.replace(old, new, 1))
        assert any(want in f for f in found), (f"lint missed {new!r} (want {want!r}): {found}")


def main():
    modrob, toml_path, assembly, workdir = sys.argv[1:5]
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    spec = tomllib.loads(Path(toml_path).read_text())
    kinds = {m["name"]: m["kind"] for m in spec["module"]}
    eds = {}
    for name, kind in kinds.items():
        path = work / f"{name}.eds"
        run([modrob, "eds", "--modules", toml_path, "--module", name, "-o", str(path)])
        text = path.read_bytes().decode("latin-1")  # keep the CR LF line ends
        found = eds_lint.lint(text)
        assert not found, f"EDS of {name} ({kind}) fails the CiA 306 lint:\n" + "\n".join(found)
        eds[name] = (path, text)
        print(f"lint {name} ({kind}): OK", flush=True)
    joint = next(n for n, k in kinds.items() if k == "joint")
    lint_can_fail(eds[joint][1], joint)
    print(f"lint self-check: {len(LINT_MUTATIONS)} broken variants of {joint}.eds all found",
          flush=True)
    names = next(a["modules"] for a in spec["assembly"] if a["name"] == assembly)

    sim = subprocess.Popen(
        [modrob, "sim", "--modules", toml_path, "--assembly", assembly,
         "--socketcand", "127.0.0.1:0", "--no-plant", "--node-ids", "stored",
         "--duration", "300"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    total = 0
    try:
        line = sim.stdout.readline()
        if "socketcand" not in line:
            raise RuntimeError(f"modrob sim did not start: {line!r} {sim.stderr.read()}")
        addr = line.split("socketcand ")[1].split()[0]
        host, port = addr.rsplit(":", 1)
        net = canopen.Network()
        net.connect(interface="socketcand", channel="can0", host=host, port=int(port),
                    tcp_tune=True)
        time.sleep(0.2)
        try:
            for k, name in enumerate(names, start=1):
                kind = kinds[name]
                path, text = eds[name]
                node = net.add_node(k, str(path))
                node.sdo.RESPONSE_TIMEOUT = 1.0
                n = walk(node, k, name, kind, node.object_dictionary)
                cia301(node, k, name)
                profile(node, k, name, kind, node.object_dictionary, text)
                total += n
                print(f"node {k} {name} ({kind}): {n} entries read back with their EDS type and "
                      f"access, read-only writes abort 0x06010002, CiA 301/402 objects OK",
                      flush=True)
        finally:
            net.disconnect()
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
    print(f"OK: {len(names)} modules of assembly {assembly}, {total} entries walked")


if __name__ == "__main__":
    main()
