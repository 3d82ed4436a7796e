"""``tavn-gen fly``: one closed-loop flight with the compiled tracker, metrics, logs, plots."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from .args import add_config_argument, add_plan_latency_argument


def add_arguments(p) -> None:
    add_config_argument(p)
    p.add_argument("--method", choices=("ovs", "pbvs"), default="ovs",
                   help="OVS plan (paper eq. 4) or PBVS interpolation (default: ovs)")
    p.add_argument("--tf", type=float, default=6.6, metavar="S",
                   help="final time t_f of the manoeuvre in s, in [0.01, 50] (default: 6.6)")
    p.add_argument("--scenario", default="paper-sim", metavar="NAME|FILE",
                   help="built-in scenario name or scenario YAML (default: paper-sim)")
    p.add_argument("--seed", type=int, default=0, help="seed of detection/sensor/gust noise")
    p.add_argument("--replan", type=float, default=0.0, metavar="HZ",
                   help="online re-planning rate in Hz: a fresh detection, a constant-velocity "
                        "prediction of the target and a warm-started re-plan at that rate "
                        "(0 = plan once at the start, as the paper; default: 0)")
    add_plan_latency_argument(p)
    p.add_argument("--runner", choices=("inprocess", "process"), default="inprocess",
                   help="inprocess: the onboard core through ctypes (default); process: "
                        "tavn_runner started on loopback UDP, the plant plays the autopilot "
                        "over MAVLink (pymavlink)")
    p.add_argument("--lockstep", action="store_true",
                   help="with --runner process: the runner's clock is the state messages' "
                        "time stamp (deterministic, faster than real time); default: wall clock")
    p.add_argument("--rt", action="store_true",
                   help="with --runner process (wall clock): start tavn_runner with --rt "
                        "(SCHED_FIFO and mlockall; it exits when that is not permitted)")
    p.add_argument("--lib", default=None, metavar="PATH",
                   help="compiled library or generated folder (default: generated/<name>, "
                        "built when missing or stale)")
    p.add_argument("--json", default=None, metavar="FILE", help="write the flight summary as JSON")
    p.add_argument("--log", default=None, metavar="FILE.mcap",
                   help="write an MCAP log (Foxglove) and a CSV beside it")
    p.add_argument("--plot", default=None, metavar="DIR", help="write flight figures (PNG) to DIR")


def _fmt(v) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def run(args) -> int:
    from ..config import load_config
    from ..flight import check_replan_hz, fly
    from ..scenario import load_scenario
    from .args import check_out_dir, check_out_file, check_seed, check_tf
    replan = check_replan_hz(args.replan)        # ConfigError: exit 2 before any work
    args.tf = check_tf("--tf", args.tf)
    check_seed(args.seed)
    if args.json:
        check_out_file("--json", args.json)
    if args.log:
        check_out_file("--log", args.log)
    if args.plot:
        check_out_dir("--plot", args.plot)
    cfg = load_config(args.config)
    cfg.require("plant", "`tavn-gen fly`")
    cfg.require("sensors", "`tavn-gen fly`")
    sc = load_scenario(args.scenario)
    from ..feasibility import check_min_tf
    check_min_tf(cfg, sc.x0, sc.goal(cfg, None)[0], float(args.tf), "--tf")   # exit 2 below it
    if args.runner == "process":
        from ..flight import ConfigError
        from ..sil import fly_process
        if args.log or args.lib:
            raise ConfigError("--log and --lib are not available with --runner process")
        res = fly_process(cfg, sc, args.method, args.tf, seed=args.seed, replan_hz=replan,
                          lockstep=args.lockstep, plan_latency=args.plan_latency,
                          runner_args=["--rt"] if args.rt else [])
    elif args.lockstep or args.rt:
        from ..flight import ConfigError
        raise ConfigError("--lockstep and --rt apply to --runner process only")
    else:
        res = fly(cfg, sc, args.method, args.tf, seed=args.seed, lib=args.lib, log=args.log,
                  replan_hz=replan, plan_latency=args.plan_latency)
    m = res.metrics
    if res.plan_info.get("fallback_from"):
        print(f"tavn-gen fly: note: the OVS plan failed ({res.plan_info['fallback_from']}) "
              f"for t_f = {res.t_f:g} s: flying the PBVS fallback", file=sys.stderr)
    print(f"{res.method.upper()} flight, scenario {sc.name}, t_f = {res.t_f:g} s, "
          f"s_nom = {res.s_nom:.2f} m/s, seed {res.seed}: {res.t.size} ticks in "
          f"{res.wall_s:.2f} s wall (plan: {res.plan_info['solver']}"
          + (f", {res.plan_info['solve_time_s'] * 1e3:.0f} ms)"
             if math.isfinite(res.plan_info['solve_time_s']) else ")"))
    print(f"  pixel error (to p_i = {res.p_i.round(1).tolist()}) over [0, t_f]: "
          f"avg {m['avg_px']:.1f} px, max {m['max_px']:.1f} px "
          f"(x {m['avg_px_x']:.1f}, y {m['avg_px_y']:.1f}); in view {100 * m['in_view_frac']:.1f}% "
          f"of ticks ({m['n_behind']} behind the camera, excluded from the pixel stats)")
    print(f"  RMS commands: thrust {m['rms_thrust']:.2f} m/s², roll {m['rms_roll_deg']:.2f}°, "
          f"pitch {m['rms_pitch_deg']:.2f}°, yaw rate {m['rms_yawrate']:.3f} rad/s")
    print(f"  final error: position {m['final_pos_err']:.3f} m, yaw {math.degrees(m['final_yaw_err']):.2f}°"
          f" (vs the true goal {m['final_pos_err_true']:.3f} m)")
    if sc.moving:
        v = sc.target.velocity
        print(f"  moving target: {list(v)} m/s, yaw rate {sc.target.yaw_rate:g} rad/s; "
              f"final error to the true moving goal {m['final_pos_err_true']:.3f} m")
    if res.replan_hz > 0:
        print(f"  re-planning at {res.replan_hz:g} Hz: {m['n_replans']} re-plans, "
              f"{m['replan_failed']} failed (previous plan kept), {m['replan_not_visible']} "
              f"times the tag was not in view; planner {m['replan_solve_ms_median']:.2f} ms "
              f"median, {m['replan_solve_ms_max']:.2f} ms max")
    print(f"  tracker: {m['tracker_failures']} failure ticks; step {m['step_us_median']:.0f} µs median, "
          f"{m['step_us_p99']:.0f} µs p99; statuses {res.status_counts}")
    if "runner" in m:
        r = m["runner"]
        drops = ", ".join(f"{k} {v}" for k, v in r["drops"].items() if v) or "none"
        print(f"  tavn_runner ({r['clock']} clock): {r['ticks']} ticks, tick {r['tick_us_median']:.0f} µs "
              f"median, {r['tick_us_p99']:.0f} µs p99, {r['deadline_misses']} deadline misses; "
              f"frames in {r['frames_in']}, out {r['frames_out']}; dropped: {drops}; plans made "
              f"{r['plans_made']}, failed {r['plans_failed']}, fallen back {r['plans_fallback']}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        from ..experiment import json_safe
        Path(args.json).write_text(json.dumps(json_safe(res.summary()), indent=2) + "\n")
        print(f"  summary: {args.json}")
    if args.log:
        print(f"  logs: {args.log} (MCAP), {Path(args.log).with_suffix('.csv')} (CSV)")
    if args.plot:
        from ..report import plot_flight
        for f in plot_flight(cfg, res, args.plot):
            print(f"  figure: {f}")
    if abs(res.p_i - cfg.planner.pixel_target).max() > 1.0:
        print(f"  note: the scenario's desired pixel {res.p_i.round(1).tolist()} (from d_T^C) differs "
              f"from the planner's p_i {list(cfg.planner.pixel_target)}; metrics use the former")
    ok = m["final_pos_err"] <= 0.2 and m["tracker_failures"] == 0
    if not ok:
        print("  WARNING: the goal was not reached within 0.2 m or the tracker reported failures")
    return 0 if ok else 4
