"""Tables and figures of the experiment laid out like the paper's (matplotlib, Agg).

* :func:`format_tables`: table I (avg and max pixel error) and table II (control effort),
  ours beside the paper's, with the OVS/PBVS ratios of both;
* :func:`experiment_figures`: pixel error x and y over time, OVS vs PBVS at s_nom ≈ 3.10
  (t_f 6.6, paper fig. 4); OVS at the four speeds (fig. 5); the two 3D trajectories
  with the target (fig. 3);
* :func:`plot_flight`: the same views of a single flight (``tavn-gen fly --plot``);
* beyond the paper, :func:`format_replan_table` and :func:`replan_figures`: plan once vs
  online re-planning (``tavn-gen experiment --replan HZ ...``), same seeds.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .experiment import PAPER, run_of


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _f(v, nd=1) -> str:
    return "—" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _ratio(a, b) -> str:
    if a is None or b is None or not (math.isfinite(a) and math.isfinite(b)) or b == 0:
        return "—"
    return f"{a / b:.2f}"


def _paper(tf: float):
    for k, v in PAPER.items():
        if abs(k - tf) < 1e-9:
            return v
    return None


def format_tables(results: dict) -> str:
    """The two paper-style tables as plain text (ours | paper, and OVS/PBVS ratios)."""
    t_fs = sorted({r["t_f"] for r in results["runs"]}, reverse=True)
    lines = []
    n = results["trials"]
    lines.append(f"Table I — image error (px), mean over {n} trial(s), t ∈ [0, t_f]; "
                 "ratio = OVS/PBVS")
    hdr = (f"{'t_f':>5} {'s_nom':>5} | {'avg OVS':>8} {'PBVS':>7} {'ratio':>5} | "
           f"{'paper':>6} {'PBVS':>6} {'ratio':>5} || {'max OVS':>8} {'PBVS':>7} {'ratio':>5} | "
           f"{'paper':>6} {'PBVS':>7} {'ratio':>5}")
    lines += [hdr, "-" * len(hdr)]
    for tf in t_fs:
        o, p = run_of(results, "ovs", tf), run_of(results, "pbvs", tf)
        pp = _paper(tf) or {}
        g = pp.get
        lines.append(
            f"{tf:5.1f} {o['s_nom']:5.2f} | {_f(o['avg_px']):>8} {_f(p['avg_px']):>7} "
            f"{_ratio(o['avg_px'], p['avg_px']):>5} | {_f(g('ovs_avg_px')):>6} "
            f"{_f(g('pbvs_avg_px')):>6} {_ratio(g('ovs_avg_px'), g('pbvs_avg_px')):>5} || "
            f"{_f(o['max_px']):>8} {_f(p['max_px']):>7} {_ratio(o['max_px'], p['max_px']):>5} | "
            f"{_f(g('ovs_max_px')):>6} {_f(g('pbvs_max_px')):>7} "
            f"{_ratio(g('ovs_max_px'), g('pbvs_max_px')):>5}")
    lines.append("")
    lines.append("Table II — control effort (RMS of the commands over [0, t_f]); thrust in m/s², "
                 "roll/pitch in deg, yaw rate in rad/s; (paper) in brackets")
    hdr2 = (f"{'t_f':>5} {'s_nom':>5} | {'thrust OVS':>16} {'PBVS':>16} | {'roll OVS':>14} "
            f"{'PBVS':>14} | {'pitch OVS':>14} {'PBVS':>14} | {'yaw rate OVS':>14} {'PBVS':>14}")
    lines += [hdr2, "-" * len(hdr2)]
    for tf in t_fs:
        o, p = run_of(results, "ovs", tf), run_of(results, "pbvs", tf)
        g = (_paper(tf) or {}).get

        def cell(v, key, nd):
            return f"{_f(v, nd)} ({_f(g(key), nd)})"
        lines.append(
            f"{tf:5.1f} {o['s_nom']:5.2f} | {cell(o['rms_thrust'], 'ovs_rms_thrust', 2):>16} "
            f"{cell(p['rms_thrust'], 'pbvs_rms_thrust', 2):>16} | "
            f"{cell(o['rms_roll_deg'], 'ovs_rms_roll_deg', 2):>14} "
            f"{cell(p['rms_roll_deg'], 'pbvs_rms_roll_deg', 2):>14} | "
            f"{cell(o['rms_pitch_deg'], 'ovs_rms_pitch_deg', 2):>14} "
            f"{cell(p['rms_pitch_deg'], 'pbvs_rms_pitch_deg', 2):>14} | "
            f"{cell(o['rms_yawrate'], 'ovs_rms_yawrate', 2):>14} "
            f"{cell(p['rms_yawrate'], 'pbvs_rms_yawrate', 2):>14}")
    lines.append("")
    lines.append("Flight checks (means over trials): in view, final position error, tracker "
                 "failure ticks, tracker step time")
    for tf in t_fs:
        for m in ("ovs", "pbvs"):
            r = run_of(results, m, tf)
            worst = max((t["final_pos_err"] for t in r["per_trial"]), default=float("nan"))
            fails = sum(int(t["tracker_failures"]) for t in r["per_trial"])
            qpmax = max(int(t.get("qp_iter_max", -1)) for t in r["per_trial"])
            lines.append(f"  {m:4} t_f {tf:4.1f}: in view {100 * r['in_view_frac']:5.1f}%, "
                         f"final pos err {r['final_pos_err']:.3f} m (worst {worst:.3f}), "
                         f"yaw {math.degrees(r['final_yaw_err']):.2f}°, failure ticks {fails} "
                         f"(QP iterations max {qpmax}), "
                         f"step {r['step_us_median']:.0f} µs median / {r['step_us_p99']:.0f} p99")
    return "\n".join(lines)


def _label(method: str, hz: float) -> str:
    return f"{method.upper():4} {'plan once' if hz == 0 else f're-plan {hz:g} Hz'}"


def format_replan_table(results: dict) -> str:
    """Plan once vs online re-planning, per t_f and method (means over the same trials)."""
    hzs = results.get("replan_values", [0.0])
    t_fs = sorted({r["t_f"] for r in results["runs"]}, reverse=True)
    methods = [m for m in ("pbvs", "ovs") if any(r["method"] == m for r in results["runs"])]
    n = results["trials"]
    moving = results.get("moving_target", False)
    lines = [f"Plan once vs online re-planning — {results['scenario']}"
             f"{' (moving target)' if moving else ''}, mean over {n} trial(s) (same seeds); "
             "pixel error over [0, t_f]; final error at the last tick to the true "
             f"{'moving ' if moving else ''}goal"]
    hdr = (f"{'t_f':>5} | {'method':<22} | {'avg px':>7} {'max px':>7} {'in view':>8} | "
           f"{'final err m':>11} {'worst':>6} | {'re-plans':>8} {'failed':>6} "
           f"{'plan ms med':>11} {'max':>6} | {'thrust':>6}")
    lines += [hdr, "-" * len(hdr)]
    for tf in t_fs:
        for m in methods:
            for hz in hzs:
                try:
                    r = run_of(results, m, tf, hz)
                except KeyError:
                    continue
                worst = max((t["final_pos_err_true"] for t in r["per_trial"]),
                            default=float("nan"))
                failed = sum(int(t.get("replan_failed", 0)) for t in r["per_trial"])
                lines.append(
                    f"{tf:5.1f} | {_label(m, hz):<22} | {_f(r['avg_px']):>7} {_f(r['max_px']):>7} "
                    f"{_f(100 * r['in_view_frac']):>7}% | {_f(r['final_pos_err_true'], 3):>11} "
                    f"{_f(worst, 3):>6} | {_f(r.get('n_replans', 0.0)):>8} {failed:>6} "
                    f"{_f(r.get('replan_solve_ms_median'), 2):>11} "
                    f"{_f(r.get('replan_solve_ms_max'), 2):>6} | {_f(r['rms_thrust'], 2):>6}")
    lines.append("(re-plans: mean solved per flight; failed: total kept-previous-plan re-plans; "
                 "plan ms: the C planner call, median / max over the flights)")
    return "\n".join(lines)


# ----------------------------------------------------------------------------- figures
def _pixel_axes(plt, title):
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharex=True)
    for ax, lab in zip(axes, ("x", "y")):
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"pixel error {lab} (px)")
        ax.axhline(0.0, color="k", lw=0.5)
        ax.grid(True, alpha=0.3)
    fig.suptitle(title)
    return fig, axes


def _plot_3d(plt, ax, pos, target, goal, label, color):
    ax.plot(pos[:, 0], pos[:, 1], pos[:, 2], color=color, label=label)
    ax.scatter(*pos[0], color=color, marker="o", s=20)
    ax.scatter(*goal[:3], color=color, marker="x", s=40)
    ax.scatter(*target, color="k", marker="s", s=60, label="target")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")


def experiment_figures(results: dict, out_dir: str | Path, tf_compare: float = 6.6) -> list[Path]:
    """The paper's figures from the first trial of each run; returns the written files."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    S = {k: v for k, v in results.get("_series", {}).items() if len(k) == 2}   # plan once
    files = []
    tfs = sorted({tf for (_, tf) in S}, reverse=True)
    if not tfs:
        return files
    tfc = min(tfs, key=lambda t: abs(t - tf_compare))
    if ("ovs", tfc) in S and ("pbvs", tfc) in S:
        s_nom = run_of(results, "ovs", tfc)["s_nom"]
        fig, axes = _pixel_axes(plt, f"Pixel error, OVS vs PBVS, s_nom = {s_nom:.2f} m/s "
                                     f"(t_f = {tfc:g} s)")
        for m, c in (("ovs", "tab:blue"), ("pbvs", "tab:red")):
            s = S[(m, tfc)]
            for i, ax in enumerate(axes):
                ax.plot(s["t"], s["pixel_error"][:, i], color=c, label=m.upper())
        for ax in axes:
            ax.axvline(tfc, color="gray", ls="--", lw=0.8)
            ax.legend()
        files.append(out / "pixel_error_ovs_vs_pbvs.png")
        fig.savefig(files[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)
    ovs = [tf for tf in tfs if ("ovs", tf) in S]
    if ovs:
        fig, axes = _pixel_axes(plt, "OVS pixel error at the four nominal speeds")
        for tf in ovs:
            s = S[("ovs", tf)]
            s_nom = run_of(results, "ovs", tf)["s_nom"]
            for i, ax in enumerate(axes):
                ax.plot(s["t"], s["pixel_error"][:, i], label=f"s_nom {s_nom:.2f} m/s")
        for ax in axes:
            ax.legend()
        files.append(out / "pixel_error_ovs_speeds.png")
        fig.savefig(files[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)
    if ("ovs", tfc) in S and ("pbvs", tfc) in S:
        fig = plt.figure(figsize=(12, 5))
        allp = np.vstack([S[(m, tfc)]["position"] for m in ("pbvs", "ovs")]
                         + [S[("ovs", tfc)]["target_world"][None, :]])
        lo, hi = allp.min(axis=0) - 0.5, allp.max(axis=0) + 0.5
        for j, (m, c) in enumerate((("pbvs", "tab:red"), ("ovs", "tab:blue"))):
            ax = fig.add_subplot(1, 2, j + 1, projection="3d")
            s = S[(m, tfc)]
            _plot_3d(plt, ax, s["position"], s["target_world"], s["x_goal"], m.upper(), c)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.set_zlim(lo[2], hi[2])
            ax.set_box_aspect(tuple(hi - lo))      # metres equal on all three axes
            ax.view_init(elev=20, azim=-150)      # from behind the start, the tag ahead
            ax.xaxis.set_major_locator(plt.MaxNLocator(3))
            ax.set_title(f"({'ab'[j]}) {m.upper()}, t_f = {tfc:g} s (o start, x goal)")
            ax.legend(loc="upper left")
        files.append(out / "trajectories_3d.png")
        fig.savefig(files[-1], dpi=120, bbox_inches="tight")
        plt.close(fig)
    return files


def plot_flight(cfg, res, out_dir: str | Path) -> list[Path]:
    """Figures of one flight: pixel error x/y, commands, 3D path with the target."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    stem = f"{res.method}_tf{res.t_f:g}_seed{res.seed}"
    e = res.pixel_error(cfg)
    fig, axes = _pixel_axes(plt, f"{res.method.upper()} pixel error, t_f = {res.t_f:g} s "
                                 f"(s_nom {res.s_nom:.2f} m/s)")
    for i, ax in enumerate(axes):
        ax.plot(res.t, e[:, i])
        ax.axvline(res.t_f, color="gray", ls="--", lw=0.8)
    files = [out / f"{stem}_pixel_error.png"]
    fig.savefig(files[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig, axes = plt.subplots(4, 1, figsize=(8, 8), sharex=True)
    labels = ("roll cmd (deg)", "pitch cmd (deg)", "yaw rate cmd (rad/s)", "thrust cmd (m/s²)")
    scale = (180 / np.pi, 180 / np.pi, 1.0, 1.0)
    for i, ax in enumerate(axes):
        ax.plot(res.t, res.u[:, i] * scale[i])
        ax.set_ylabel(labels[i], fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[-1].set_xlabel("t (s)")
    files.append(out / f"{stem}_commands.png")
    fig.savefig(files[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    fig = plt.figure(figsize=(6, 5))
    ax = fig.add_subplot(1, 1, 1, projection="3d")
    _plot_3d(plt, ax, res.x_true[:, :3], res.target_world, res.x_goal, res.method.upper(),
             "tab:blue")
    ax.plot(res.plan.x[:, 0], res.plan.x[:, 1], res.plan.x[:, 2], "k--", lw=0.8, label="reference")
    ax.legend(loc="upper left")
    files.append(out / f"{stem}_trajectory_3d.png")
    fig.savefig(files[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    return files


def replan_figures(results: dict, out_dir: str | Path) -> list[Path]:
    """Pixel error norm over time and the top view of the paths (with the moving tag),
    plan once vs re-planning, first trial of the longest t_f kept in the series."""
    plt = _plt()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    S = results.get("_series", {})
    items = {(k[0], k[1], k[2] if len(k) == 3 else 0.0): v for k, v in S.items()}
    tfs = sorted({k[1] for k in items}, reverse=True)
    if not tfs or len({k[2] for k in items}) < 2:
        return []
    tf = tfs[0]
    sel = sorted((k for k in items if k[1] == tf), key=lambda k: (k[0], k[2]))
    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(13, 4.5))
    for k in sel:
        s = items[k]
        ax.plot(s["t"], np.linalg.norm(s["pixel_error"], axis=1), label=_label(k[0], k[2]))
        ax2.plot(s["position"][:, 0], s["position"][:, 1], label=_label(k[0], k[2]))
    s0 = items[sel[0]]
    tp = s0.get("target_path")
    tp = np.asarray(s0["target_world"])[None, :] if tp is None else np.asarray(tp)
    ax2.plot(tp[:, 0], tp[:, 1], "k-", lw=2, label="tag (true)")
    ax2.scatter(tp[0, 0], tp[0, 1], color="k", marker="s")
    ax.axvline(tf, color="gray", ls="--", lw=0.8)
    ax.set_xlabel("t (s)")
    ax.set_ylabel("pixel error (px)")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    ax2.set_xlabel("x (m)")
    ax2.set_ylabel("y (m)")
    ax2.set_aspect("equal", adjustable="datalim")
    ax2.grid(True, alpha=0.3)
    ax2.legend(fontsize=8)
    fig.suptitle(f"{results['scenario']}: plan once vs online re-planning, t_f = {tf:g} s")
    files = [out / "replan_pixel_error_and_paths.png"]
    fig.savefig(files[-1], dpi=120, bbox_inches="tight")
    plt.close(fig)
    return files
