"""A foreign ROS 2 participant for `modrob ros2`: Cyclone DDS (Python binding, no ROS
installation) with the ROS 2 types of ros2_types.py on the ROS 2 topic names (`rt/...`).

Run by host/modrob/tests/ros2_bridge.rs against a running simulated arm:
  1. takes robot_description (transient-local: it was published before we joined), parses the
     URDF and checks that joint_states carries its movable joints, in its order;
  2. measures joint_states latency (publish by the loop -> here, both stamps CLOCK_REALTIME);
  3. sends a JointTrajectory beyond a joint's limit and waits for the bridge's refusal on
     diagnostics;
  4. sends a JointTrajectory moving one joint by --delta in --move-s and records joint_states
     until it has settled.
Prints one JSON line with what it saw; exits 1 with a message on any failure or time-out.

With --watch-module NAME --until lost|emcy it only watches diagnostics instead: the module's
DiagnosticStatus (name = module name) first healthy (heartbeat ok, no EMCY error), then until
its heartbeat is lost or an EMCY with an error code arrives; prints both statuses.

With --qos-check (against `modrob ros2 --namespace NS --rate HZ --sensor-qos`): joint_states
on rt/NS/ read by a best-effort reader (ROS 2 sensor-data QoS) — counted over --window-s for
the rate — and by a reliable one, which must not match the best-effort writer (DDS
request/offer: a RELIABLE request is incompatible with a BEST_EFFORT offer); a reader on the
un-namespaced rt/joint_states; then `enable` false and true (std_msgs/Bool), each followed by
the first joint's `braked` value in diagnostics.

DDS stays on this machine: loopback only, no multicast, discovery by unicast to the
127.0.0.1 peers (the same setup as `modrob ros2 --dds-interface 127.0.0.1`).
"""

import argparse
import json
import os
import sys
import time
import xml.etree.ElementTree as ET

os.environ.setdefault(
    "CYCLONEDDS_URI",
    "<CycloneDDS><Domain id='any'><General><Interfaces><NetworkInterface name='lo'/>"
    "</Interfaces><AllowMulticast>false</AllowMulticast></General><Discovery>"
    "<ParticipantIndex>auto</ParticipantIndex><MaxAutoParticipantIndex>30</MaxAutoParticipantIndex>"
    "<Peers><Peer address='127.0.0.1'/></Peers></Discovery></Domain></CycloneDDS>",
)

from cyclonedds.core import Policy, Qos  # noqa: E402
from cyclonedds.domain import DomainParticipant  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from ros2_types import (  # noqa: E402
    Bool,
    DiagnosticArray,
    Duration,
    Header,
    JointState,
    JointTrajectory,
    JointTrajectoryPoint,
    String,
    Time,
)


def fail(msg):
    print(f"ros2_peer: {msg}", file=sys.stderr)
    sys.exit(1)


def wait_take(reader, timeout_s, what, pred=lambda s: True, describe=None):
    """The first sample within timeout_s for which pred holds; on a time-out the message
    names the last sample seen (through describe)."""
    end = time.monotonic() + timeout_s
    seen = None
    while time.monotonic() < end:
        for s in reader.take(N=100):
            if type(s).__name__ == "InvalidSample":
                continue  # a writer's dispose/unregister notice, no data
            seen = s
            if pred(s):
                return s
        time.sleep(0.005)
    last = f"; last seen: {describe(seen)}" if describe and seen is not None else ""
    fail(f"no {what} within {timeout_s} s{last}")


def status_json(st):
    return {
        "level": int(st.level),
        "name": st.name,
        "message": st.message,
        "hardware_id": st.hardware_id,
        "values": {kv.key: kv.value for kv in st.values},
    }


def watch_module(diag, a):
    """Diagnostics of module --watch-module: healthy first, then --until."""

    def module(s):
        return next((st for st in s.status if st.name == a.watch_module), None)

    shown = []

    def healthy(s):
        m = module(s)
        if m is not None and [m.level, m.message] != shown:
            shown[:] = [m.level, m.message]
            print(f"ros2_peer: {a.watch_module}: {status_json(m)}", file=sys.stderr, flush=True)
        return (
            m is not None
            and m.level == 0
            and {kv.key: kv.value for kv in m.values}.get("heartbeat") == "ok"
        )

    def bad(s):
        m = module(s)
        if m is None:
            return False
        v = {kv.key: kv.value for kv in m.values}
        if a.until == "lost":
            return v.get("heartbeat") == "lost"
        return v.get("last_emcy_code", "0x0000") != "0x0000"

    def describe(s):
        m = module(s)
        return status_json(m) if m is not None else [st.name for st in s.status]

    before = wait_take(
        diag, a.timeout, f"diagnostics with {a.watch_module} healthy", healthy, describe
    )
    print("ros2_peer: module healthy, waiting", file=sys.stderr, flush=True)
    after = wait_take(
        diag, a.timeout, f"diagnostics with {a.watch_module} {a.until}", bad, describe
    )
    arm = next(st for st in after.status if "/" in st.name and st.name.count("/") == 1)
    print(
        json.dumps(
            {
                "before": status_json(module(before)),
                "after": status_json(module(after)),
                "arm": status_json(arm),
                "seen_wall_ns": time.time_ns(),
            }
        ),
        flush=True,
    )


def qos_check(dp, pre, diag, a):
    best_effort = Qos(
        Policy.Reliability.BestEffort, Policy.Durability.Volatile, Policy.History.KeepLast(5)
    )
    reliable = Qos(
        Policy.Reliability.Reliable(duration(seconds=1)),
        Policy.Durability.Volatile,
        Policy.History.KeepLast(10),
    )
    topic = Topic(dp, pre + "joint_states", JointState)
    be = DataReader(dp, topic, qos=best_effort)
    rel = DataReader(dp, topic, qos=reliable)
    root = DataReader(dp, Topic(dp, "rt/joint_states", JointState), qos=best_effort)
    enable = DataWriter(dp, Topic(dp, pre + "enable", Bool), qos=reliable)
    wait_take(be, a.timeout, "joint_states (best effort)")
    # Rate over the window, counted by this subscriber.
    be.take(N=1000)
    count = 0
    t0 = time.monotonic()
    while time.monotonic() - t0 < a.window_s:
        count += sum(1 for s in be.take(N=100) if type(s).__name__ != "InvalidSample")
        time.sleep(0.002)
    window = time.monotonic() - t0
    rel_count = sum(1 for s in rel.take(N=1000) if type(s).__name__ != "InvalidSample")
    root_count = sum(1 for s in root.take(N=1000) if type(s).__name__ != "InvalidSample")

    end = time.monotonic() + a.timeout
    while enable.get_matched_subscriptions() == [] and time.monotonic() < end:
        time.sleep(0.05)

    def braked_is(want):
        def pred(s):
            st = next((st for st in s.status if st.name.startswith("PB1.1")), None)
            if st is None:
                return False
            return {kv.key: kv.value for kv in st.values}.get("braked") == want

        return pred

    enable.write(Bool(False))
    wait_take(diag, a.timeout, "diagnostics with PB1.1 braked after disable", braked_is("true"))
    enable.write(Bool(True))
    wait_take(diag, a.timeout, "diagnostics with PB1.1 released after enable", braked_is("false"))
    print(
        json.dumps(
            {
                "best_effort_count": count,
                "window_s": window,
                "rate_hz": count / window,
                "best_effort_matched": len(be.get_matched_publications()),
                "reliable_matched": len(rel.get_matched_publications()),
                "reliable_count": rel_count,
                "root_matched": len(root.get_matched_publications()),
                "root_count": root_count,
                "disable_then_enable": "ok",
            }
        ),
        flush=True,
    )


def urdf_joints(text):
    root = ET.fromstring(text)
    return [j.get("name") for j in root.findall("joint") if j.get("type") != "fixed"]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--domain", type=int, default=0)
    ap.add_argument("--namespace", default="")
    ap.add_argument("--joint", type=int, default=0, help="joint index moved, from 0")
    ap.add_argument("--delta", type=float, default=0.2, help="rad")
    ap.add_argument("--move-s", type=float, default=2.0)
    ap.add_argument("--settle-s", type=float, default=1.5)
    ap.add_argument("--latency-samples", type=int, default=500)
    ap.add_argument("--timeout", type=float, default=30.0)
    ap.add_argument("--watch-module", help="module name: watch its diagnostics only")
    ap.add_argument("--until", choices=["lost", "emcy"], default="lost")
    ap.add_argument("--qos-check", action="store_true")
    ap.add_argument("--window-s", type=float, default=4.0)
    a = ap.parse_args()
    ns = a.namespace.strip("/")
    pre = f"rt/{ns}/" if ns else "rt/"

    reliable = Policy.Reliability.Reliable(duration(seconds=1))
    qos = Qos(reliable, Policy.Durability.Volatile, Policy.History.KeepLast(10))
    latched = Qos(reliable, Policy.Durability.TransientLocal, Policy.History.KeepLast(1))
    dp = DomainParticipant(a.domain)
    desc = DataReader(dp, Topic(dp, pre + "robot_description", String), qos=latched)
    js = DataReader(dp, Topic(dp, pre + "joint_states", JointState), qos=qos)
    diag = DataReader(dp, Topic(dp, pre + "diagnostics", DiagnosticArray), qos=qos)
    traj = DataWriter(dp, Topic(dp, pre + "joint_trajectory", JointTrajectory), qos=qos)
    if a.watch_module:
        watch_module(diag, a)
        return
    if a.qos_check:
        qos_check(dp, pre, diag, a)
        return

    urdf = wait_take(desc, a.timeout, "robot_description").data
    names = urdf_joints(urdf)
    first = wait_take(js, a.timeout, "joint_states")
    if list(first.name) != names:
        fail(f"joint_states names {list(first.name)} != URDF joints {names}")

    # Latency: stamp = when the loop published the state (wall clock of this machine).
    lat = []
    end = time.monotonic() + a.timeout
    last = first
    while len(lat) < a.latency_samples and time.monotonic() < end:
        for s in js.take(N=100):
            now = time.time_ns()
            lat.append(now - (s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec))
            last = s
        time.sleep(0.0002)
    if len(lat) < a.latency_samples:
        fail(f"only {len(lat)} joint_states within {a.timeout} s")
    lat.sort()
    q0 = list(last.position)

    # Wait until the bridge's trajectory subscription has matched our writer.
    end = time.monotonic() + a.timeout
    while traj.get_matched_subscriptions() == [] and time.monotonic() < end:
        time.sleep(0.05)

    # 1. Beyond joint 2's limits (50 rad in 1 s): refused, diagnostics say which.
    bad = list(q0)
    bad[1] += 50.0
    traj.write(
        JointTrajectory(
            Header(Time(0, 0), ""),
            names,
            [JointTrajectoryPoint(bad, [], [], [], Duration(1, 0))],
        )
    )

    def refused(s):
        return any(kv.key == "trajectory_refused" for st in s.status for kv in st.values)

    d = wait_take(diag, a.timeout, "diagnostics with a refusal", refused)
    refusal = [kv.value for st in d.status for kv in st.values if kv.key == "trajectory_refused"][0]

    # 2. Move joint --joint by --delta in --move-s (joint names reversed: the bridge reorders).
    target = list(q0)
    target[a.joint] += a.delta
    sec = int(a.move_s)
    nsec = int(round((a.move_s - sec) * 1e9))
    js.take(N=1000)
    sent = time.time_ns()
    traj.write(
        JointTrajectory(
            Header(Time(0, 0), ""),
            list(reversed(names)),
            [JointTrajectoryPoint(list(reversed(target)), [], [], [], Duration(sec, nsec))],
        )
    )
    trace = []
    end = time.monotonic() + a.move_s + a.settle_s
    while time.monotonic() < end:
        for s in js.take(N=1000):
            t = (s.header.stamp.sec * 1_000_000_000 + s.header.stamp.nanosec - sent) * 1e-9
            trace.append((t, list(s.position)))
        time.sleep(0.002)
    if not trace:
        fail("no joint_states while the trajectory ran")
    print(
        json.dumps(
            {
                "names": names,
                "q0": q0,
                "target": target,
                "refusal": refusal,
                "latency_us": {
                    "samples": len(lat),
                    "p50": lat[len(lat) // 2] / 1e3,
                    "p99": lat[int(len(lat) * 0.99)] / 1e3,
                    "max": lat[-1] / 1e3,
                },
                "trace": trace[:: max(1, len(trace) // 200)] + [trace[-1]],
            }
        ),
        flush=True,
    )


if __name__ == "__main__":
    main()
