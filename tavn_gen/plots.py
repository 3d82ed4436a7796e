"""Figures of a single plan (``tavn-gen plan --plot``); matplotlib with the Agg backend.

Experiment figures live elsewhere; this module only draws one plan document (the JSON
written by ``tavn-gen plan``, as a dict).
"""
from __future__ import annotations

from pathlib import Path

import numpy as np


def plot_plan(doc: dict, path: str | Path) -> Path:
    """Write a PNG: 3D path with target/start/goal, pixel error (x, y) and controls vs time."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t = np.asarray(doc["t"], float)
    x = np.asarray(doc["x"], float)
    u = np.asarray(doc["u"], float)
    e = np.asarray(doc["pixel_error"], float)
    prob = doc["problem"]
    P = np.asarray(prob["target"], float)
    x0 = np.asarray(prob["x0"], float)
    xg = np.asarray(prob["goal"], float)
    base = doc.get("baseline")

    fig = plt.figure(figsize=(14, 8), layout="constrained")
    gs = fig.add_gridspec(3, 2, width_ratios=[1.15, 1.0])
    ax3 = fig.add_subplot(gs[:, 0], projection="3d")
    ax3.plot(x[:, 0], x[:, 1], x[:, 2], "-", color="C0", lw=2, label=f"{doc['method']} path")
    if base is not None:
        bx = np.asarray(base["x"], float)
        ax3.plot(bx[:, 0], bx[:, 1], bx[:, 2], "--", color="0.5", lw=1, label="PBVS poses")
    ax3.scatter(*x0[:3], color="C2", s=40, label="start")
    ax3.scatter(*xg[:3], color="C3", s=40, label="goal")
    ax3.scatter(*P, color="k", marker="s", s=50, label="target")
    # heading arrows every few nodes
    step = max(1, len(x) // 11)
    d = np.column_stack([np.cos(x[::step, 5]), np.sin(x[::step, 5]), np.zeros(len(x[::step]))])
    ax3.quiver(x[::step, 0], x[::step, 1], x[::step, 2], d[:, 0], d[:, 1], d[:, 2],
               length=0.8, color="C0", alpha=0.6)
    pts = np.vstack([x[:, :3], P[None, :]])
    lo, hi = pts.min(0), pts.max(0)
    span = max(float((hi - lo).max()), 1e-3)
    mid = 0.5 * (lo + hi)
    for setter, m in zip((ax3.set_xlim, ax3.set_ylim, ax3.set_zlim), mid):
        setter(m - 0.55 * span, m + 0.55 * span)   # equal scale on all axes
    ax3.set_box_aspect((1, 1, 1))
    ax3.set_xlabel("x [m]")
    ax3.set_ylabel("y [m]")
    ax3.set_zlabel("z [m]")
    ax3.legend(loc="upper left", fontsize=8)
    sv = doc.get("solver", {})
    ax3.set_title(f"{prob['scenario']}  t_f = {prob['t_f']:g} s  (s_nom {prob['s_nom']:.2f} m/s)\n"
                  f"{doc['method']} via {sv.get('name')}: {sv.get('status')}", fontsize=10)

    ax = fig.add_subplot(gs[0, 1])
    ax.plot(t, e[:, 0], color="C0", label="e_x")
    ax.plot(t, e[:, 1], color="C1", label="e_y")
    if base is not None:
        be = np.asarray(base["pixel_error"], float)
        ax.plot(t, be[:, 0], "--", color="C0", alpha=0.5, lw=1, label="e_x PBVS poses")
        ax.plot(t, be[:, 1], "--", color="C1", alpha=0.5, lw=1, label="e_y PBVS poses")
    ax.axhline(0.0, color="0.7", lw=0.8)
    s = doc["summary"]
    ax.set_title(f"pixel error: avg {s['avg_px']:.1f} px, max {s['max_px']:.1f} px", fontsize=10)
    ax.set_ylabel("[px]")
    ax.legend(fontsize=8, ncol=2)
    ax.grid(alpha=0.3)

    tu = t[:-1]
    ax = fig.add_subplot(gs[1, 1], sharex=ax)
    ax.step(tu, np.degrees(u[:, 0]), where="post", label="roll cmd")
    ax.step(tu, np.degrees(u[:, 1]), where="post", label="pitch cmd")
    ax.plot(t, np.degrees(x[:, 3]), ":", color="C0", label="roll")
    ax.plot(t, np.degrees(x[:, 4]), ":", color="C1", label="pitch")
    ax.set_ylabel("[deg]")
    axr = ax.twinx()
    axr.step(tu, u[:, 2], where="post", color="C2", label="yaw rate cmd")
    axr.set_ylabel("yaw rate [rad/s]", color="C2")
    lines = ax.get_legend_handles_labels()
    lines2 = axr.get_legend_handles_labels()
    ax.legend(lines[0] + lines2[0], lines[1] + lines2[1], fontsize=8, ncol=3)
    ax.grid(alpha=0.3)

    ax = fig.add_subplot(gs[2, 1], sharex=ax)
    ax.step(tu, u[:, 3], where="post", color="C3", label="thrust cmd")
    ax.set_ylabel("T [m/s²]")
    ax.set_xlabel("t [s]")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)

    path = Path(path)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
