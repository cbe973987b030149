#!/usr/bin/env python3
"""A Foxglove WebSocket client (spoken with `websockets`), as the Foxglove app speaks it, against
`modrob bus --foxglove ADDR`. The subprotocol is `foxglove.sdk.v1`: the Foxglove SDK's server
(crate `foxglove` 0.30) negotiates only `foxglove.sdk.v1` / `foxglove.sdk.v1.1` and answers HTTP
400 to the older name `foxglove.websocket.v1`; v1 keeps that protocol's messages (JSON `serverInfo`,
`advertise` with inline schemas, `subscribe`, binary `messageData`).

Connects, reads `serverInfo` and the `advertise`d channels, subscribes to `/joint_states`,
`/robot_description`, `/modrob/modules` and `/tf`, and decodes binary `messageData` frames
(opcode 0x01: u32 subscription id, u64 log time ns, payload; little-endian). JSON payloads are
parsed; `/tf` (protobuf foxglove.FrameTransforms) is only counted. Also asks for the
`/robot_description` parameter (`getParameters`).

Prints one JSON object on stdout: the channels (topic, encoding, schemaName), the joint-state
messages received (names, positions, sequence numbers), the URDF's length and joint names found
in it, the module table, the count of /tf messages, and the parameter's length. The Rust test
(host/modrob/tests/foxglove_view.rs) judges it. Exit 1 with a message on a protocol error.

Usage: foxglove_client.py --url ws://127.0.0.1:PORT [--seconds 3] [--min-states 20]
"""
import argparse
import asyncio
import json
import re
import struct
import sys
import time

import websockets

SUBPROTOCOL = "foxglove.sdk.v1"
TOPICS = ["/joint_states", "/robot_description", "/modrob/modules", "/tf"]


async def run(url, seconds, min_states):
    out = {"channels": [], "states": [], "tf_messages": 0, "urdf_len": 0, "urdf_joints": [],
           "modules": None, "parameter_len": None, "server_name": None}
    async with websockets.connect(url, subprotocols=[SUBPROTOCOL], max_size=None,
                                  open_timeout=10) as ws:
        if ws.subprotocol != SUBPROTOCOL:
            sys.exit(f"server chose subprotocol {ws.subprotocol!r}, not {SUBPROTOCOL}")
        subs = {}  # subscription id -> topic
        channels = {}
        deadline = time.monotonic() + seconds
        asked_param = False
        while time.monotonic() < deadline:
            try:
                msg = await asyncio.wait_for(ws.recv(), timeout=max(0.05, deadline - time.monotonic()))
            except asyncio.TimeoutError:
                break
            if isinstance(msg, str):
                m = json.loads(msg)
                op = m.get("op")
                if op == "serverInfo":
                    out["server_name"] = m.get("name")
                    if "parameters" in m.get("capabilities", []) and not asked_param:
                        await ws.send(json.dumps({"op": "getParameters",
                                                  "parameterNames": ["/robot_description"], "id": "urdf"}))
                        asked_param = True
                elif op == "advertise":
                    new = []
                    for c in m["channels"]:
                        channels[c["id"]] = c
                        out["channels"].append({k: c[k] for k in ("topic", "encoding", "schemaName")})
                        if c["topic"] in TOPICS:
                            sid = len(subs) + 1
                            subs[sid] = c["topic"]
                            new.append({"id": sid, "channelId": c["id"]})
                    if new:
                        await ws.send(json.dumps({"op": "subscribe", "subscriptions": new}))
                elif op == "parameterValues":
                    for p in m.get("parameters", []):
                        if p.get("name") == "/robot_description" and isinstance(p.get("value"), str):
                            out["parameter_len"] = len(p["value"])
                continue
            if len(msg) < 13 or msg[0] != 0x01:
                continue  # time (0x02) and other binary ops
            sid, log_time = struct.unpack_from("<IQ", msg, 1)
            payload = msg[13:]
            topic = subs.get(sid)
            if topic is None:
                sys.exit(f"messageData for unknown subscription {sid}")
            if topic == "/tf":
                out["tf_messages"] += 1
                continue
            data = json.loads(payload)
            if topic == "/joint_states":
                out["states"].append({"seq": data["seq"], "name": data["name"],
                                      "position": data["position"], "velocity": data["velocity"],
                                      "effort": data["effort"], "arm_state": data["arm_state"],
                                      "log_time": log_time})
            elif topic == "/robot_description":
                urdf = data["data"]
                out["urdf_len"] = len(urdf)
                out["urdf_joints"] = re.findall(r'<joint name="([^"]+)" type="(?:revolute|prismatic)"', urdf)
            elif topic == "/modrob/modules":
                out["modules"] = data["modules"]
            if (len(out["states"]) >= min_states and out["urdf_len"] and out["modules"] is not None
                    and out["tf_messages"] and out["parameter_len"] is not None):
                break
    print(json.dumps(out))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--url", required=True)
    ap.add_argument("--seconds", type=float, default=3.0)
    ap.add_argument("--min-states", type=int, default=20)
    a = ap.parse_args()
    asyncio.run(run(a.url, a.seconds, a.min_states))


if __name__ == "__main__":
    main()
