#!/usr/bin/env python3
"""MuJoCo as a peer of the simulated plant (issue 18 item 2).

Input (JSON file, written by host/lab/tests/mujoco_peer.rs): for each assembly the MJCF that
`modrob mjcf` writes and a list of states (q, dq, tau) with the plant's frictionless forward
dynamics ddq = M(q)^-1 (tau - C(q, dq) dq - g(q)) (sim::plant, world-frame Newton-Euler and a
Jacobian-form M, rotor inertia on the diagonal).

For every state MuJoCo computes qacc with mj_forward: qpos = q, qvel = dq, qfrc_applied = tau,
damping, springs and friction loss disabled, no contacts, no limits. Both sides are exact
rigid-body dynamics in double precision, so they must agree to round-off: the check is
max_i |ddq_mujoco - ddq_plant|_i <= 1e-8 * max(|ddq_plant|_inf, 1 rad/s^2).
Prints one line per assembly and "all checks passed"; exits 1 on any failure.
"""
import json
import sys

import numpy as np
import mujoco

TOL = 1e-8


def main() -> int:
    with open(sys.argv[1]) as f:
        data = json.load(f)
    ok = True
    for asm in data["assemblies"]:
        model = mujoco.MjModel.from_xml_string(asm["mjcf"])
        for flag in ("mjDSBL_DAMPER", "mjDSBL_SPRING", "mjDSBL_FRICTIONLOSS"):
            model.opt.disableflags |= int(getattr(mujoco.mjtDisableBit, flag))
        d = mujoco.MjData(model)
        if model.nv != len(asm["states"][0]["q"]):
            print(f"{asm['name']}: MuJoCo has {model.nv} dofs, the plant {len(asm['states'][0]['q'])}")
            return 1
        worst = 0.0
        for k, s in enumerate(asm["states"]):
            d.qpos[:] = s["q"]
            d.qvel[:] = s["dq"]
            d.qfrc_applied[:] = s["tau"]
            d.ctrl[:] = 0
            mujoco.mj_forward(model, d)
            ours = np.asarray(s["ddq"])
            err = np.max(np.abs(d.qacc - ours)) / max(np.max(np.abs(ours)), 1.0)
            worst = max(worst, err)
            if not err <= TOL:
                ok = False
                print(f"{asm['name']} state {k}: relative error {err:.3e} > {TOL:g}\n"
                      f"  q {s['q']}\n  mujoco {list(d.qacc)}\n  plant  {list(ours)}")
                break
        print(f"{asm['name']}: {len(asm['states'])} states, {model.nv} joints, "
              f"max relative error {worst:.3e} (tolerance {TOL:g})")
    if ok:
        print("all checks passed")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
