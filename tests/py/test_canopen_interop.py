#!/usr/bin/env python3
"""The real peer: python `canopen` (2.4.1) against the simulated modules of `modrob sim`.

Usage: test_canopen_interop.py MODROB_BINARY MODULES_TOML ASSEMBLY WORKDIR [--socketcan IFACE]

With `--socketcan IFACE` the modules are put on the kernel CAN interface instead
(`modrob sim --socketcan IFACE`) and python-can's `socketcan` interface is used: the same checks
over the kernel, exactly as against a real bus.

Starts `modrob sim --socketcand 127.0.0.1:0 --node-ids stored` in the background (the bound
address is read from its first output line), then for every module of the assembly, in chain
order (node-ID k = k-th module):
  * expected bytes: `modrob record encode`; expected identity: `modrob record decode --json`;
  * EDS: `modrob eds`, loaded with `net.add_node(k, eds_path)`;
  * reads 0x1018 (sub 1..4), 0x2000 by segmented upload and by block upload, and objects by
    their EDS names ("Identity"/"Serial number", "Module record CRC", "Manufacturer device name");
  * compares everything with the expected values, byte for byte.
Exits 0 and prints one line per module when all agree; raises on the first mismatch.
"""

import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

import canopen


def run(cmd):
    return subprocess.run(cmd, check=True, capture_output=True, text=True).stdout


def main():
    modrob, toml_path, assembly, workdir = sys.argv[1:5]
    iface = None
    if sys.argv[5:6] == ["--socketcan"]:
        iface = sys.argv[6]
    work = Path(workdir)
    work.mkdir(parents=True, exist_ok=True)
    spec = tomllib.loads(Path(toml_path).read_text())
    names = next(a["modules"] for a in spec["assembly"] if a["name"] == assembly)

    expected = []
    for name in names:
        rec = work / f"{name}.bin"
        eds = work / f"{name}.eds"
        run([modrob, "record", "encode", toml_path, "--module", name, "-o", str(rec)])
        run([modrob, "eds", "--modules", toml_path, "--module", name, "-o", str(eds)])
        ident = json.loads(run([modrob, "record", "decode", str(rec), "--json"]))
        expected.append((name, rec.read_bytes(), eds, ident))

    # No plant over the kernel bus: SDO needs no physics, and it would not keep up with real time
    # in an emulated guest.
    serve = ["--socketcan", iface, "--no-plant"] if iface else ["--socketcand", "127.0.0.1:0"]
    sim = subprocess.Popen(
        [modrob, "sim", "--modules", toml_path, "--assembly", assembly,
         *serve, "--node-ids", "stored", "--duration", "120"],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        line = sim.stdout.readline()
        if ("socketcan " + iface if iface else "socketcand") not in line:
            raise RuntimeError(f"modrob sim did not start: {line!r} {sim.stderr.read()}")
        net = canopen.Network()
        if iface:
            net.connect(interface="socketcan", channel=iface)
        else:
            addr = line.split("socketcand ")[1].split()[0]
            host, port = addr.rsplit(":", 1)
            net.connect(interface="socketcand", channel="can0", host=host, port=int(port),
                        tcp_tune=True)
        time.sleep(0.2)
        try:
            for k, (name, want, eds, ident) in enumerate(expected, start=1):
                node = net.add_node(k, str(eds))
                node.sdo.RESPONSE_TIMEOUT = 1.0
                got_id = [node.sdo.upload(0x1018, s) for s in (1, 2, 3, 4)]
                got_id = [int.from_bytes(b, "little") for b in got_id]
                want_id = [ident["vendor_id"], ident["product_code"], ident["revision"],
                           ident["serial"]]
                assert got_id == want_id, (name, got_id, want_id)
                seg = node.sdo.upload(0x2000, 0)
                assert seg == want, (name, "segmented", seg.hex(), want.hex())
                with node.sdo.open(0x2000, 0, "rb", block_transfer=True) as f:
                    blk = f.read()
                assert blk == want, (name, "block", blk.hex(), want.hex())
                # Objects by their EDS names.
                serial = node.sdo["Identity"]["Serial number"].raw
                assert serial == ident["serial"], (name, serial)
                crc = node.sdo["Module record CRC"].raw
                assert crc == int.from_bytes(want[-4:], "little"), (name, hex(crc))
                dev_name = node.sdo["Manufacturer device name"].raw
                assert dev_name == name, (name, dev_name)
                domain = node.sdo["Module record"].raw
                assert domain == want, (name, "domain by name")
                print(f"node {k} {name}: 0x1018 {got_id}, record {len(want)} bytes "
                      f"segmented == block == encode, EDS names OK", flush=True)
        finally:
            net.disconnect()
    finally:
        sim.terminate()
        try:
            sim.wait(timeout=10)
        except subprocess.TimeoutExpired:
            sim.kill()
    print(f"OK: {len(expected)} modules of assembly {assembly}")


if __name__ == "__main__":
    main()
