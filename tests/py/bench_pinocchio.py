#!/usr/bin/env python3
"""Side-by-side speed: modrob's dynamics vs Pinocchio's, on the same machine, in one run.

1. `modrob bench dynamics --json` (Rust, release build: pass --modrob target/release/modrob).
2. Pinocchio in C++: bench_pinocchio.cpp compiled with g++ -O3 -march=native -DNDEBUG against the
   headers of the `pin` wheel (+ `cmeel-eigen` for Eigen's headers, `pip install cmeel-eigen`),
   header-only. Same method (256 random states, 41
   batches, median ns per call) on the model Pinocchio builds from the URDF of `modrob urdf`.
3. Pinocchio from Python: pin.rnea in a loop over pre-generated states, raw, and corrected by
   subtracting the cost of the same loop calling a Python no-op with the same five arguments
   (a lower bound of the call overhead, so the corrected figure is an upper bound of rnea).
Usage: bench_pinocchio.py --modrob PATH [--modules TOML] [--assembly I]
"""
import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import numpy as np
import pinocchio as pin


def prefix():
    import cmeel
    return os.path.join(os.path.dirname(os.path.dirname(cmeel.__file__)), "cmeel.prefix")


def median_ns(fn, states, batches=41):
    fn(0)
    t0 = time.perf_counter()
    for k in range(len(states)):
        fn(k)
    one = time.perf_counter() - t0
    passes = max(1, int(0.02 / max(one, 1e-9)))
    v = []
    for _ in range(batches):
        t = time.perf_counter_ns()
        for _ in range(passes):
            for k in range(len(states)):
                fn(k)
        v.append((time.perf_counter_ns() - t) / (passes * len(states)))
    v.sort()
    return v[batches // 2]


def main():
    here = os.path.dirname(os.path.abspath(__file__))
    ap = argparse.ArgumentParser()
    ap.add_argument("--modrob", required=True)
    ap.add_argument("--modules", default=os.path.join(here, "../../data/modules/schunk-lwa4p.toml"))
    ap.add_argument("--assembly", default="I")
    a = ap.parse_args()
    ours = json.loads(subprocess.run([a.modrob, "bench", "dynamics", "--modules", a.modules,
                                      "--assembly", a.assembly, "--json"],
                                     check=True, capture_output=True, text=True).stdout)
    with tempfile.TemporaryDirectory() as tmp:
        urdf = os.path.join(tmp, "arm.urdf")
        subprocess.run([a.modrob, "urdf", "--modules", a.modules, "--assembly", a.assembly, "-o", urdf],
                       check=True)
        model = pin.buildModelFromUrdf(urdf)
        saved = os.path.join(tmp, "arm.txt")
        model.saveToText(saved)
        p = prefix()
        cpp = {}
        # Header-only: linking against the wheel's explicit instantiations
        # (-DPINOCCHIO_ENABLE_TEMPLATE_INSTANTIATION) aborted with boost::bad_get here (ABI of the
        # joint variant differs from the wheel's build configuration), so it is not offered.
        for variant, extra in (("header-only", []),):
            exe = os.path.join(tmp, f"bench_pinocchio_{variant}")
            cmd = ["g++", "-O3", "-march=native", "-DNDEBUG", "-std=c++17", *extra,
                   "-DBOOST_MPL_CFG_NO_PREPROCESSED_HEADERS", "-DBOOST_MPL_LIMIT_LIST_SIZE=30",
                   "-DBOOST_MPL_LIMIT_VECTOR_SIZE=30", "-DBOOST_FUSION_INVOKE_MAX_ARITY=12",
                   f"-I{p}/include", f"-I{p}/include/eigen3", os.path.join(here, "bench_pinocchio.cpp"),
                   "-o", exe, f"-L{p}/lib", f"-Wl,-rpath,{p}/lib", "-lpinocchio_default", "-lboost_serialization"]
            print(f"compiling the Pinocchio C++ benchmark ({variant}) ...", file=sys.stderr)
            r = subprocess.run(cmd, capture_output=True, text=True)
            if r.returncode == 0:
                cpp[variant] = json.loads(subprocess.run([exe, saved], check=True, capture_output=True,
                                                         text=True).stdout)
            else:
                print(f"C++ build ({variant}) failed:\n" + r.stderr[-3000:], file=sys.stderr)

        data = model.createData()
        rng = np.random.default_rng(0x5EED)
        n = model.nq
        qs = [rng.uniform(-3.1, 3.1, n) for _ in range(256)]
        vs = [rng.uniform(-3.1, 3.1, n) for _ in range(256)]
        acs = [rng.uniform(-6.2, 6.2, n) for _ in range(256)]
        rnea = pin.rnea
        py_raw = median_ns(lambda k: rnea(model, data, qs[k], vs[k], acs[k]), qs)
        nop = lambda m, d, q, v, a: None
        py_floor = median_ns(lambda k: nop(model, data, qs[k], vs[k], acs[k]), qs)
        grav = pin.computeGeneralizedGravity
        py_grav = median_ns(lambda k: grav(model, data, qs[k]), qs)
        crba = pin.crba
        py_crba = median_ns(lambda k: crba(model, data, qs[k]), qs)

    h = cpp.get("header-only", {})
    hb = h.get("best_batch_ns", [None] * 4)
    ob = ours["best_batch_ns"]  # by figure name
    rows = [
        ("rnea", ours["rnea_ns"], ob["rnea"], h.get("rnea_ns"), hb[0], py_raw, py_raw - py_floor),
        ("rnea_modified", ours["rnea_modified_ns"], ob["rnea_modified"], None, None, None, None),
        ("gravity", ours["gravity_ns"], ob["gravity"], h.get("gravity_ns"), hb[1], py_grav, py_grav - py_floor),
        ("mass_matrix (crba)", ours["mass_matrix_crba_ns"], ob["mass_matrix_crba"], h.get("crba_ns"), hb[2], py_crba,
         py_crba - py_floor),
        ("forward_kinematics", ours["forward_kinematics_ns"], ob["forward_kinematics"], h.get("forward_kinematics_ns"), hb[3],
         None, None),
    ]
    f = lambda x: "-" if x is None else f"{x:.0f}"
    print(f"assembly {a.assembly}: {ours['joints']} joints, ns per call, median (fastest batch), one run on this machine")
    print(f"{'':<20} {'modrob':>14} {'pin C++ -O3':>14} {'pin py raw':>11} {'pin py - loop':>14}")
    for name, o, obest, c, cbest, pr, pc in rows:
        print(f"{name:<20} {f(o):>7} ({f(obest):>5}) {f(c):>7} ({f(cbest):>5}) {f(pr):>11} {f(pc):>14}")
    print(f"synthesis of the {ours['modules']}-module assembly: {ours['synthesis_ns'] / 1000:.1f} us")
    print(f"(Python floor: the same loop calling a Python no-op with the same 5 arguments: {py_floor:.0f} ns)")
    print(json.dumps({"modrob": ours, "pinocchio_cpp": cpp,
                      "pinocchio_python": {"rnea_raw_ns": py_raw, "loop_floor_ns": py_floor,
                                           "gravity_raw_ns": py_grav, "crba_raw_ns": py_crba}}))


if __name__ == "__main__":
    main()
