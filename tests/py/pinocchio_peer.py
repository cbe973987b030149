#!/usr/bin/env python3
"""Pinocchio as an independent peer of modrob's model.

For the LWA-4P assemblies I, II, III (data/modules/schunk-lwa4p.toml) and a few random assemblies
(random characterization files written here, with prismatic joints, leading/trailing links), this
script exports the URDF with `modrob urdf`, loads it with `pinocchio.buildModelFromUrdf`, sets
`model.armature` to k_r^2 I_m read from the characterization file itself (URDF has no rotor
inertia), evaluates random states with `modrob dynamics` and compares:

  * tau     (dq_ref = dq)  vs  pin.rnea(q, dq, ddq)                  (rigid body, no armature)
  * gravity                vs  pin.computeGeneralizedGravity(q)
  * mass_matrix            vs  pin.crba(q) (+ armature on the diagonal)
  * tool_pose              vs  data.oMf[tool]
  * tau     (dq_ref != dq) vs  M q_dd + C(q, dq) dq_ref + g with Pinocchio's computeCoriolisMatrix
    (reported; the factorization C with Mdot - 2C skew is not unique, so it is not asserted)

Tolerance: |ours - pinocchio| <= 1e-9 * (1 + max|pinocchio|) per quantity and state; both evaluate
the same f64 model, so only round-off separates them. Exit status 0 iff every check passes.
Usage: pinocchio_peer.py --modrob PATH [--modules TOML] [--random N] [--seed S]
"""
import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import tomllib

import numpy as np
import pinocchio as pin

TOL = 1e-9


def run(cmd):
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        sys.exit(f"command failed: {' '.join(cmd)}\n{r.stderr}")
    return r.stdout


def rotor_and_types(toml_path, assembly):
    """Armature k_r^2 I_m (from the f32-rounded record values) and joint types, straight from the
    characterization file."""
    with open(toml_path, "rb") as f:
        doc = tomllib.load(f)
    mods = {m["name"]: m for m in doc["module"]}
    asm = next(a for a in doc["assembly"] if a["name"] == assembly)
    arm, types = [], []
    for name in asm["modules"]:
        m = mods[name]
        if m["kind"] == "joint":
            j = m["joint"]
            # Records store reals as f32 (protocol::record): round like the module does.
            kr, im = float(np.float32(j["gear_ratio"])), float(np.float32(j["rotor_inertia"]))
            arm.append(kr * kr * im)
            types.append(j["type"])
    return np.array(arm), types


def random_states(rng, types, count):
    def vec(scale):
        return [float(rng.uniform(-3.1, 3.1) * scale if t == "revolute" else rng.uniform(-0.2, 0.2) * scale)
                for t in types]
    return [{"q": vec(1.0), "dq": vec(0.8), "dq_ref": vec(0.8), "ddq": vec(1.5)} for _ in range(count)]


def check_assembly(modrob, toml_path, assembly, rng, tmp, label):
    urdf = os.path.join(tmp, f"{label}.urdf")
    run([modrob, "urdf", "--modules", toml_path, "--assembly", assembly, "-o", urdf])
    model = pin.buildModelFromUrdf(urdf)
    data = model.createData()
    arm, types = rotor_and_types(toml_path, assembly)
    assert model.nq == len(types), f"{label}: pinocchio nq {model.nq} vs {len(types)} joints"
    tool = model.getFrameId("tool")
    states = random_states(rng, types, 8)
    same = [dict(s, dq_ref=s["dq"]) for s in states]
    path = os.path.join(tmp, f"{label}.json")
    with open(path, "w") as f:
        json.dump(same + states, f)
    out = json.loads(run([modrob, "dynamics", "--modules", toml_path, "--assembly", assembly,
                          "--states", path]))
    worst = {"rnea": 0.0, "gravity": 0.0, "crba": 0.0, "tool_pose": 0.0}
    worst_mod = 0.0
    ok = True
    failed = set()

    def cmp(name, ours, ref):
        nonlocal ok
        ours, ref = np.asarray(ours, float), np.asarray(ref, float)
        err = float(np.max(np.abs(ours - ref))) / (1.0 + float(np.max(np.abs(ref))))
        worst[name] = max(worst[name], err)
        if not err <= TOL:
            ok = False
            if name in failed:
                return
            failed.add(name)
            print(f"FAIL {label} {name}: relative error {err:.3e}\n ours {ours}\n pin  {ref}")

    for k, s in enumerate(same + states):
        q, dq, ddq, dqr = (np.array(s[x]) for x in ("q", "dq", "ddq", "dq_ref"))
        o = out[k]
        m = pin.crba(model, data, q)
        m = np.triu(m) + np.triu(m, 1).T
        cmp("crba", o["mass_matrix"], m + np.diag(arm))
        cmp("gravity", o["gravity"], pin.computeGeneralizedGravity(model, data, q))
        pin.framesForwardKinematics(model, data, q)
        cmp("tool_pose", o["tool_pose"], data.oMf[tool].homogeneous)
        if k < len(same):
            cmp("rnea", o["tau"], pin.rnea(model, data, q, dq, ddq))
        else:
            c = pin.computeCoriolisMatrix(model, data, q, dq)
            g = pin.computeGeneralizedGravity(model, data, q)
            ref = m @ ddq + c @ dqr + g
            worst_mod = max(worst_mod, float(np.max(np.abs(np.array(o["tau"]) - ref))) / (1 + float(np.max(np.abs(ref)))))
    print(f"{label:>12}: {model.nq} joints, " + ", ".join(f"{k} {v:.1e}" for k, v in worst.items())
          + f"  (modified vs Pinocchio's C: {worst_mod:.1e}, not asserted)")
    return ok


def fmt(x):
    return repr(float(x))


def random_module_toml(rng, name, serial, kind, jtype=None):
    def length():
        return 0.0 if rng.random() < 0.3 else rng.uniform(-0.3, 0.3)

    def angle():
        r = rng.random()
        if r < 0.25:
            return 0.0
        if r < 0.5:
            return (math.pi / 2) * int(rng.integers(-1, 3))
        return rng.uniform(-3.1, 3.1)

    def mass_block():
        m = rng.uniform(0.1, 4.0)
        c = rng.uniform(-0.2, 0.2, 3)
        a, b = rng.uniform(0.001, 0.05, 2)
        cc = rng.uniform(abs(a - b) + 1e-4, a + b)
        qm, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        ic = qm @ np.diag([a, b, cc]) @ qm.T
        io = ic + m * (np.dot(c, c) * np.eye(3) - np.outer(c, c))
        rows = ", ".join("[" + ", ".join(fmt(v) for v in row) + "]" for row in io)
        return f"mass = {fmt(m)}\ncom = [{', '.join(fmt(v) for v in c)}]\ninertia = [{rows}]\n"

    s = f'[[module]]\nname = "{name}"\nkind = "{kind}"\nserial = {serial}\n'
    if kind == "joint":
        for part in ("proximal", "distal"):
            s += f"[module.{part}]\na = {fmt(length())}\nalpha = {fmt(angle())}\np = {fmt(length())}\n"
            s += f"n = {fmt(length())}\ndelta = {fmt(angle())}\n" + mass_block()
        s += (f'[module.joint]\ntype = "{jtype}"\ndelta = {fmt(angle())}\nlower_limit = -3.0\nupper_limit = 3.0\n'
              f"rotor_inertia = {fmt(rng.uniform(1e-6, 1e-4))}\ngear_ratio = {fmt(rng.uniform(1, 150))}\n"
              f"viscous_friction = {fmt(rng.uniform(0, 10))}\ncoulomb_friction = {fmt(rng.uniform(0, 5))}\n"
              f"torque_constant = 0.05\ncurrent_limit = 5.0\n")
    else:
        s += (f"[module.link]\na = {fmt(length())}\nalpha = {fmt(angle())}\np = {fmt(length())}\n"
              f"n = {fmt(length())}\ndelta_in = {fmt(angle())}\ndelta_out = {fmt(angle())}\n" + mass_block())
    return s + "\n"


def random_assembly_file(rng, path):
    text, names, serial = "", [], 5000
    nj = int(rng.integers(1, 9))
    plan = ["link"] * int(rng.integers(0, 3))
    for j in range(nj):
        plan.append("prismatic" if rng.random() < 0.25 else "revolute")
        plan += ["link"] * int(rng.integers(0, 4))
    if plan[-1] == "link" and rng.random() < 0.5:
        plan[-1] = "end_effector"
    for kind in plan:
        serial += 1
        name = f"R{serial}"
        names.append(name)
        if kind in ("revolute", "prismatic"):
            text += random_module_toml(rng, name, serial, "joint", kind)
        else:
            text += random_module_toml(rng, name, serial, kind)
    text += '[[assembly]]\nname = "R"\nmodules = [' + ", ".join(f'"{n}"' for n in names) + "]\n"
    with open(path, "w") as f:
        f.write(text)


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--modrob", required=True)
    ap.add_argument("--modules", default=os.path.join(here, "../../data/modules/schunk-lwa4p.toml"))
    ap.add_argument("--random", type=int, default=6)
    ap.add_argument("--seed", type=int, default=2026)
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    ok = True
    print(f"pinocchio {pin.__version__}; tolerance {TOL:g} relative")
    with tempfile.TemporaryDirectory() as tmp:
        for asm in ("I", "II", "III"):
            ok &= check_assembly(a.modrob, a.modules, asm, rng, tmp, f"LWA-4P {asm}")
        for k in range(a.random):
            path = os.path.join(tmp, f"random{k}.toml")
            random_assembly_file(rng, path)
            ok &= check_assembly(a.modrob, path, "R", rng, tmp, f"random {k}")
    print("pinocchio peer: all checks passed" if ok else "pinocchio peer: FAILED")
    sys.exit(0 if ok else 1)


if __name__ == "__main__":
    main()
