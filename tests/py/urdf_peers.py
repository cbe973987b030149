#!/usr/bin/env python3
"""`modrob urdf` checked by three independent URDF readers.

For the LWA-4P assemblies I, II and III (the characterization file given, read here with tomllib
for the expected module names and limits):

  * urdfdom's `check_urdf` accepts the file (skipped, saying so, when `check_urdf` is not on PATH);
  * Pinocchio (`pin.buildModelFromUrdf`) and yourdfpy load it; at random q, every body frame and the
    tool frame of yourdfpy's forward kinematics equal Pinocchio's (1e-9 m / rad), and the tool pose
    of `modrob dynamics` equals Pinocchio's;
  * link and joint names name the modules: body k is `body<k>_` + the modules it is made of
    (body 0: leading links + joint 1; body k: joint k, the links after it, joint k+1), joint k is
    `joint<k>_<MODULE>` (names sanitized to [A-Za-z0-9_]);
  * every body link has visual and collision geometry; at random q each joint has a cylinder
    (a box if prismatic) centred on its axis point and aligned with its axis as Pinocchio places
    the joint, and the link tubes of body k end at joint k+1's axis point (the last body: at the
    tool frame) — so the primitives follow the kinematics;
  * the limits are the records': position, velocity and effort; a velocity limit the file does not
    give (the characterization default) is marked in a comment;
  * the <ros2_control> block names each joint with command interface effort and state interfaces
    position and velocity.

Usage: urdf_peers.py --modrob PATH --modules TOML
Exit status 0 iff every check passes; prints "all checks passed".
"""
import argparse
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import tomllib
import xml.etree.ElementTree as ET

import numpy as np
import pinocchio as pin
import yourdfpy

TOL = 1e-9
FAILURES = []


def check(cond, what):
    if not cond:
        FAILURES.append(what)
        print("FAIL:", what, flush=True)


def run(cmd, stdin=None):
    r = subprocess.run(cmd, capture_output=True, text=True, input=stdin)
    if r.returncode != 0:
        sys.exit(f"command failed: {' '.join(cmd)}\n{r.stderr}")
    return r.stdout


def sanitize(name):
    return re.sub(r"[^A-Za-z0-9_]", "_", name)


def expected_bodies(doc, assembly):
    """Module names per body from the characterization file: body 0 = leading links + joint 1,
    body k = joint k + following links + joint k+1."""
    mods = {m["name"]: m for m in doc["module"]}
    asm = next(a for a in doc["assembly"] if a["name"] == assembly)
    bodies, joints = [[]], []
    for name in asm["modules"]:
        bodies[-1].append(name)
        if mods[name]["kind"] == "joint":
            joints.append(mods[name])
            bodies.append([name])
    return bodies, joints


def check_assembly(modrob, toml_path, doc, assembly, rng, tmp):
    label = f"assembly {assembly}"
    urdf = os.path.join(tmp, f"{assembly}.urdf")
    run([modrob, "urdf", "--modules", toml_path, "--assembly", assembly, "-o", urdf])
    text = open(urdf).read()

    if shutil.which("check_urdf"):
        r = subprocess.run(["check_urdf", urdf], capture_output=True, text=True)
        check(r.returncode == 0 and "Successfully Parsed XML" in r.stdout,
              f"{label}: check_urdf refused it: {r.stdout}{r.stderr}")
        checked = "check_urdf ok"
    else:
        checked = "check_urdf SKIPPED (not on PATH; Debian: apt-get install liburdfdom-tools)"

    bodies, joint_mods = expected_bodies(doc, assembly)
    n = len(joint_mods)
    body_names = [f"body{k}_" + "_".join(sanitize(m) for m in b) for k, b in enumerate(bodies)]
    joint_names = [f"joint{k + 1}_{sanitize(m['name'])}" for k, m in enumerate(joint_mods)]

    model = pin.buildModelFromUrdf(urdf)
    data = model.createData()
    robot = yourdfpy.URDF.load(urdf, build_scene_graph=True, load_meshes=False)
    check(model.nq == n, f"{label}: pinocchio nq {model.nq}, want {n}")
    check(list(robot.actuated_joint_names) == joint_names,
          f"{label}: joints {robot.actuated_joint_names}, want {joint_names}")
    pin_joint_names = [model.names[i] for i in range(1, model.njoints)]
    check(pin_joint_names == joint_names, f"{label}: pinocchio joints {pin_joint_names}")
    links = {l.name: l for l in robot.robot.links}
    for b in body_names:
        check(b in links, f"{label}: no link {b} (links: {sorted(links)})")
        if b in links:
            check(len(links[b].visuals) > 0 and len(links[b].collisions) == len(links[b].visuals),
                  f"{label}: {b}: {len(links[b].visuals)} visuals, {len(links[b].collisions)} collisions")

    # Limits: the records' values (f32 as the module stores them).
    f32 = lambda v: float(np.float32(v))
    ujoints = {j.name: j for j in robot.robot.joints}
    for name, m in zip(joint_names, joint_mods):
        j, lim = m["joint"], ujoints[name].limit
        want_v = j.get("velocity_limit")
        want_e = j.get("torque_limit", f32(j["torque_constant"]) * f32(j["gear_ratio"]) * f32(j["current_limit"]))
        check(abs(lim.lower - f32(j["lower_limit"])) < 1e-12 and abs(lim.upper - f32(j["upper_limit"])) < 1e-12,
              f"{label}: {name}: position limits {lim.lower}, {lim.upper}")
        check(abs(lim.effort - f32(want_e)) <= 1e-6 * abs(want_e), f"{label}: {name}: effort {lim.effort} vs {want_e}")
        flagged = re.search(rf"joint {joint_names.index(name) + 1}: velocity limit [^ ]+ is the characterization file's default", text)
        if want_v is None:
            check(flagged is not None, f"{label}: {name}: default velocity limit not marked")
        else:
            check(abs(lim.velocity - f32(want_v)) < 1e-12, f"{label}: {name}: velocity {lim.velocity} vs {want_v}")
            check(flagged is None, f"{label}: {name}: a given velocity limit marked as default")

    # ros2_control block.
    root = ET.parse(urdf).getroot()
    rc = root.findall("ros2_control")
    check(len(rc) == 1 and rc[0].get("type") == "system", f"{label}: ros2_control block missing")
    if rc:
        rj = {j.get("name"): j for j in rc[0].findall("joint")}
        check(list(rj) == joint_names, f"{label}: ros2_control joints {list(rj)}")
        for name, j in rj.items():
            cmd = [c.get("name") for c in j.findall("command_interface")]
            st = [s.get("name") for s in j.findall("state_interface")]
            check(cmd == ["effort"] and st == ["position", "velocity"],
                  f"{label}: ros2_control {name}: command {cmd}, state {st}")

    # Kinematics: yourdfpy vs Pinocchio at random q, every body frame and the tool; the tool pose
    # of `modrob dynamics` vs Pinocchio; joint primitives and tube ends vs Pinocchio's joints.
    lo = np.array([ujoints[j].limit.lower for j in joint_names])
    hi = np.array([ujoints[j].limit.upper for j in joint_names])
    qs = [rng.uniform(lo, hi) for _ in range(6)]
    states = [{"q": [float(x) for x in q]} for q in qs]
    dyn = json.loads(run([modrob, "dynamics", "--modules", toml_path, "--assembly", assembly,
                          "--states", "-"], stdin=json.dumps(states)))
    worst_fk, worst_tool, worst_geo = 0.0, 0.0, 0.0
    for q, d in zip(qs, dyn):
        pin.forwardKinematics(model, data, q)
        pin.updateFramePlacements(model, data)
        robot.update_cfg(q)
        for frame in body_names + [f"dh{k}" for k in range(1, n + 1)] + ["tool"]:
            want = data.oMf[model.getFrameId(frame)].homogeneous
            got = robot.get_transform(frame)
            worst_fk = max(worst_fk, np.abs(got - want).max())
        tool = data.oMf[model.getFrameId("tool")].homogeneous
        worst_tool = max(worst_tool, np.abs(np.array(d["tool_pose"]) - tool).max())
        for k in range(1, n + 1):
            oMi = data.oMi[k].homogeneous  # joint k's frame: origin on the axis, z = the axis
            link = links[body_names[k]]
            prim = [v for v in link.visuals if v.geometry.cylinder is not None or v.geometry.box is not None]
            W = robot.get_transform(body_names[k]) @ prim[0].origin
            # The joint primitive: centred on the joint's axis point, its local z along the axis.
            worst_geo = max(worst_geo, np.abs(W[:3, 3] - oMi[:3, 3]).max(),
                            np.abs(W[:3, 2] - oMi[:3, 2]).max())
            # Tube ends: the chain of tubes of body k reaches joint k+1's axis point (or the tool).
            target = data.oMi[k + 1].translation if k < n else tool[:3, 3]
            ends = []
            for v in prim[1:]:
                c = v.geometry.cylinder
                Wt = robot.get_transform(body_names[k]) @ v.origin
                for s in (-0.5, 0.5):
                    ends.append(Wt[:3, 3] + s * c.length * Wt[:3, 2])
            dist = min(np.abs(e - target).max() for e in ends) if ends else 0.0
            worst_geo = max(worst_geo, dist)
    check(worst_fk <= TOL, f"{label}: yourdfpy vs pinocchio frames differ by {worst_fk:.1e}")
    check(worst_tool <= TOL, f"{label}: modrob tool pose vs pinocchio differs by {worst_tool:.1e}")
    check(worst_geo <= 1e-6, f"{label}: geometry off the joints by {worst_geo:.1e} m")
    print(f"  {label}: {n} joints, links {', '.join(body_names)}; yourdfpy vs pinocchio {worst_fk:.1e}, "
          f"modrob tool {worst_tool:.1e}, geometry {worst_geo:.1e} m; {checked}", flush=True)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--modrob", required=True)
    ap.add_argument("--modules", required=True)
    ap.add_argument("--seed", type=int, default=7)
    a = ap.parse_args()
    with open(a.modules, "rb") as f:
        doc = tomllib.load(f)
    rng = np.random.default_rng(a.seed)
    print(f"pinocchio {pin.__version__}, yourdfpy {yourdfpy.__version__}", flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        for asm in ("I", "II", "III"):
            check_assembly(a.modrob, a.modules, doc, asm, rng, tmp)
    if FAILURES:
        sys.exit(f"{len(FAILURES)} check(s) failed")
    print("urdf peers: all checks passed")


if __name__ == "__main__":
    main()
