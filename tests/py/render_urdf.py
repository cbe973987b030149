#!/usr/bin/env python3
"""Picture of an arm rendered from its URDF alone: yourdfpy builds the scene of the URDF's visual
primitives (trimesh), matplotlib draws the triangles (shaded by their normal), offscreen.

Usage: render_urdf.py URDF -o OUT.png [--q Q1,...,QN] [--title TEXT]
(makes docs/urdf-lwa4p.png: modrob urdf --assembly I -o I.urdf; render_urdf.py I.urdf -o docs/urdf-lwa4p.png
 --q 0,-0.6,1.2,0,0.9,0)
Needs yourdfpy and matplotlib (pip install yourdfpy matplotlib).
"""
import argparse

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import yourdfpy
from mpl_toolkits.mplot3d.art3d import Poly3DCollection


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("urdf")
    ap.add_argument("-o", "--output", required=True)
    ap.add_argument("--q", default=None, help="joint positions, rad, comma-separated")
    ap.add_argument("--title", default=None)
    a = ap.parse_args()
    robot = yourdfpy.URDF.load(a.urdf, build_scene_graph=True, load_meshes=False)
    n = len(robot.actuated_joint_names)
    q = np.zeros(n) if a.q is None else np.array([float(x) for x in a.q.split(",")])
    if len(q) != n:
        raise SystemExit(f"--q has {len(q)} values, the URDF has {n} joints")
    robot.update_cfg(q)
    light = np.array([0.4, -0.6, 0.7])
    light /= np.linalg.norm(light)
    fig = plt.figure(figsize=(6.4, 6.4), dpi=150)
    ax = fig.add_subplot(projection="3d")
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for name, geom in robot.scene.geometry.items():
        node = robot.scene.graph.geometry_nodes[name][0]
        T, _ = robot.scene.graph.get(node)
        mesh = geom.copy()
        mesh.apply_transform(T)
        rgba = np.array(mesh.visual.face_colors[0], dtype=float) / 255.0 if hasattr(mesh.visual, "face_colors") else np.array([0.6, 0.7, 0.85, 1])
        shade = 0.45 + 0.55 * np.clip(mesh.face_normals @ light, 0, 1)
        colors = np.clip(rgba[None, :3] * shade[:, None], 0, 1)
        poly = Poly3DCollection(mesh.triangles, facecolors=colors, edgecolors="none")
        ax.add_collection3d(poly)
        lo, hi = np.minimum(lo, mesh.bounds[0]), np.maximum(hi, mesh.bounds[1])
    # The joint axes and the tool frame, from the same URDF.
    tool = robot.get_transform("tool")
    for axis, c in zip(range(3), ("tab:red", "tab:green", "tab:blue")):
        p, d = tool[:3, 3], tool[:3, axis] * 0.08
        ax.plot(*zip(p, p + d), color=c, lw=2)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2 * 1.05
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(max(0.0, centre[2] - half), max(0.0, centre[2] - half) + 2 * half)
    ax.set_box_aspect((1, 1, 1))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.view_init(elev=18, azim=-60)
    ax.set_title(a.title or f"{robot.robot.name} at q = ({', '.join(f'{v:.2f}' for v in q)}) rad", fontsize=9)
    fig.tight_layout()
    fig.savefig(a.output)
    print(f"wrote {a.output}")


if __name__ == "__main__":
    main()
