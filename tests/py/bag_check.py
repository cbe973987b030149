"""Reads a ROS 2 bag in MCAP written by `modrob experiment --record` with `rosbags` (its own
MCAP reader, the message types registered from the bag's own ros2msg schemas, CDR decoded by
rosbags) and checks every message against the run's CSV (`--out DIR` writes run.csv):
/joint_states = q, dq, tau; /modrob/reference = q_d, dq_d, tau_model; /modrob/commanded_torque
= tau (to the 10 digits run.csv prints); stamps minus the first = t_s; /robot_description is a URDF with the joint names.
Prints one JSON line of counts; exits 1 naming the first mismatch.
"""

import argparse
import csv
import json
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

from rosbags.rosbag2.storage_mcap import McapReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore


def fail(msg):
    print(f"bag_check: {msg}", file=sys.stderr)
    sys.exit(1)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--bag", required=True)
    ap.add_argument("--csv", required=True)
    a = ap.parse_args()

    with open(a.csv, newline="") as f:
        rows = list(csv.reader(f))
    header, rows = rows[0], [[float(x) if x else float("nan") for x in r] for r in rows[1:]]
    col = {name: i for i, name in enumerate(header)}
    n = sum(1 for h in header if h.startswith("q") and h.endswith("_rad") and not h.startswith("q_d"))

    def cols(prefix, unit):
        return [col[f"{prefix}{j}_{unit}"] for j in range(1, n + 1)]

    expect = {
        "/joint_states": (cols("q", "rad"), cols("dq", "rad_per_s"), cols("tau", "Nm")),
        "/modrob/reference": (cols("q_d", "rad"), cols("dq_d", "rad_per_s"), cols("tau_model", "Nm")),
        "/modrob/commanded_torque": (None, None, cols("tau", "Nm")),
    }

    reader = McapReader(Path(a.bag))
    reader.open()
    store = get_typestore(Stores.EMPTY)
    for c in reader.connections:
        if c.msgdef.format.name != "MSG":
            fail(f"topic {c.topic}: schema encoding {c.msgdef.format}, not ros2msg")
        store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
    types = {c.topic: c.msgtype for c in reader.connections}
    counts = {}
    seen = {t: 0 for t in expect}
    first_stamp = None
    urdf = None
    joint_names = None
    for conn, ts, raw in reader.messages(reader.connections):
        msg = store.deserialize_cdr(raw, conn.msgtype)
        counts[conn.topic] = counts.get(conn.topic, 0) + 1
        if conn.topic == "/robot_description":
            urdf = msg.data
        if conn.topic not in expect:
            continue
        k = seen[conn.topic]
        seen[conn.topic] += 1
        if k >= len(rows):
            fail(f"{conn.topic}: more messages than CSV rows ({len(rows)})")
        row = rows[k]
        stamp = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        if first_stamp is None:
            first_stamp = stamp
        # run.csv prints 10 significant digits ({:.9e}): 1 ns slack on the stamps, 1e-9
        # relative on the values.
        if abs((stamp - first_stamp) - round((row[0] - rows[0][0]) * 1e9)) > 1:
            fail(f"{conn.topic} message {k}: stamp {stamp - first_stamp} ns, CSV t_s {row[0]}")
        if ts != stamp:
            fail(f"{conn.topic} message {k}: log time {ts} != header stamp {stamp}")
        if joint_names is None:
            joint_names = list(msg.name)
        for field, idx in zip(("position", "velocity", "effort"), expect[conn.topic]):
            got = list(getattr(msg, field))
            if idx is None:
                if got:
                    fail(f"{conn.topic} message {k}: {field} should be empty, is {got}")
                continue
            want = [row[i] for i in idx]
            if len(got) != len(want) or any(
                abs(g - w) > 1e-9 * abs(w) for g, w in zip(got, want)
            ):
                fail(f"{conn.topic} message {k} (CSV row {k + 2}): {field} {got} != {want}")
    for t, c in seen.items():
        if c != len(rows):
            fail(f"{t}: {c} messages, CSV has {len(rows)} rows")
    if urdf is None:
        fail("no /robot_description")
    urdf_joints = [
        j.get("name") for j in ET.fromstring(urdf).findall("joint") if j.get("type") != "fixed"
    ]
    if urdf_joints != joint_names:
        fail(f"URDF joints {urdf_joints} != joint_states names {joint_names}")
    print(json.dumps({"counts": counts, "types": types, "rows": len(rows), "joints": joint_names}))


if __name__ == "__main__":
    main()
