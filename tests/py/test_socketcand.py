#!/usr/bin/env python3
"""python-can against modrob's socketcand server (sim::socketcand).

Run by sim/tests/bus_python.rs, which starts the server (a simulated bus with one node, id 5,
that answers 0x605 with 0x585 and sends a 0x705 heartbeat every 50 ms) and passes its port.

  test_socketcand.py live HOST PORT   two python-can buses exchange frames through the server
  test_socketcand.py log FILE         read a candump log with can.CanutilsLogReader, print JSON

Exit code 0 and a last line "OK" on success; anything else is a failure with a message.
"""
import json
import sys
import time

import can


def wait_for(bus, pred, timeout=3.0):
    """Frames received until one satisfies pred (returned last); fails on timeout."""
    got = []
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        msg = bus.recv(timeout=max(0.0, end - time.monotonic()))
        if msg is None:
            break
        got.append(msg)
        if pred(msg):
            return got
    raise AssertionError(f"timed out; received {[hex(m.arbitration_id) for m in got]}")


def live(host, port):
    a = can.Bus(interface="socketcand", channel="can0", host=host, port=port)
    b = can.Bus(interface="socketcand", channel="can0", host=host, port=port)
    try:
        time.sleep(0.05)  # both past the handshake grace before anything is sent
        req = can.Message(arbitration_id=0x605, is_extended_id=False,
                          data=[0x40, 0x00, 0x10, 0x00, 0, 0, 0, 0])
        a.send(req)
        got_a = wait_for(a, lambda m: m.arbitration_id == 0x585)
        assert bytes(got_a[-1].data) == bytes(req.data), got_a[-1]
        assert all(m.arbitration_id != 0x605 for m in got_a), "own frame echoed back"
        got_b = wait_for(b, lambda m: m.arbitration_id == 0x585)
        seen_req = [m for m in got_b if m.arbitration_id == 0x605]
        assert seen_req and bytes(seen_req[0].data) == bytes(req.data), got_b
        # Heartbeat of the simulated node: exactly 1 byte 0x05 (contiguous-hex parsing).
        hb = wait_for(b, lambda m: m.arbitration_id == 0x705)[-1]
        assert bytes(hb.data) == b"\x05", hb
        # An extended frame from b reaches a intact.
        b.send(can.Message(arbitration_id=0x1ABCDEF0, is_extended_id=True, data=[1, 2, 3]))
        ext = wait_for(a, lambda m: m.arbitration_id == 0x1ABCDEF0)[-1]
        assert ext.is_extended_id and bytes(ext.data) == b"\x01\x02\x03", ext
    finally:
        a.shutdown()
        b.shutdown()
    print("OK")


def log(path):
    out = []
    for m in can.CanutilsLogReader(path):
        out.append([round(m.timestamp * 1e6), m.arbitration_id, m.is_extended_id,
                    m.channel, bytes(m.data).hex().upper()])
    print(json.dumps(out))
    print("OK")


if __name__ == "__main__":
    if sys.argv[1] == "live":
        live(sys.argv[2], int(sys.argv[3]))
    elif sys.argv[1] == "log":
        log(sys.argv[2])
    else:
        sys.exit(f"unknown mode {sys.argv[1]!r}")
