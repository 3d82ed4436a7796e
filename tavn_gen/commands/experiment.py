"""``tavn-gen experiment``: the paper-sim experiment, the paper's tables and figures."""
from __future__ import annotations

from .args import (add_cluster_arguments, add_plan_latency_argument, add_scenario_arguments,
                   check_cluster_arguments)


def add_arguments(p) -> None:
    add_scenario_arguments(p)
    p.add_argument("--trials", type=int, default=None,
                   help="trials per (method, t_f) (default: the scenario's, 10 for paper-sim)")
    p.add_argument("--tf", type=float, nargs="+", default=None, metavar="S",
                   help="final times (default: the scenario's t_f_values)")
    p.add_argument("--jobs", type=int, default=None,
                   help="worker processes (default: the number of cores available)")
    p.add_argument("--seed", type=int, default=0, help="seed of trial 0 (trial i uses seed + i)")
    add_plan_latency_argument(p)
    p.add_argument("--runner", choices=("inprocess", "process"), default="inprocess",
                   help="inprocess: the onboard core through ctypes (default); process: every "
                        "flight through tavn_runner on loopback UDP in lockstep (MAVLink)")
    p.add_argument("--lib", default=None, metavar="PATH",
                   help="compiled library or generated folder (default: generated/<name>)")
    p.add_argument("--replan", type=float, nargs="+", default=None, metavar="HZ",
                   help="beyond the paper: also fly every trial with online re-planning at "
                        "these rates (Hz) and print plan once vs re-planning (same seeds)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="where results.json and the figures go (default: results/<scenario>)")
    p.add_argument("--no-figures", action="store_true", help="skip the figures")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_arguments(p)


def run(args) -> int:
    from ..config import load_config
    from ..experiment import run_experiment, write_results
    from ..flight import check_replan_hz
    from ..report import experiment_figures, format_replan_table, format_tables, replan_figures
    from ..scenario import load_scenario
    from .args import check_int, check_out_dir, check_seed, check_tf
    hz = [0.0] + [check_replan_hz(h) for h in (args.replan or [])]   # ConfigError: exit 2
    check_int("--trials", args.trials, 1, 100_000)
    check_int("--jobs", args.jobs, 1, 1024)
    check_seed(args.seed)
    if args.tf is not None:
        args.tf = [check_tf("--tf", t) for t in args.tf]
    if args.out is not None:
        check_out_dir("--out", args.out)
    check_cluster_arguments(args)
    cfg = load_config(args.config)
    cfg.require("plant", "`tavn-gen experiment`")
    cfg.require("sensors", "`tavn-gen experiment`")
    sc = load_scenario(args.scenario)
    from ..feasibility import check_min_tf
    for t_f in (sc.t_f_values if args.tf is None else args.tf):   # exit 2 below the bound
        check_min_tf(cfg, sc.x0, sc.goal(cfg, None)[0], float(t_f), f"t_f {float(t_f):g}")
    out = args.out or f"results/{sc.name}"
    res = run_experiment(cfg, sc, t_f_values=args.tf, trials=args.trials, jobs=args.jobs,
                         seed=args.seed, lib=args.lib, progress=not args.quiet,
                         replan_values=hz, scheduler=args.scheduler, retries=args.retries,
                         worker_lib=args.worker_lib, plan_latency=args.plan_latency,
                         runner=args.runner)
    print(f"Experiment {sc.name}: {len(res['runs'])} runs × {res['trials']} trial(s) on "
          f"{res['jobs']} worker(s) in {res['wall_s']:.1f} s\n")
    if not sc.moving:     # the paper's tables (a moving target is not the paper's setup)
        print(format_tables(res))
    if len(res["replan_values"]) > 1 or sc.moving:
        if not sc.moving:
            print()
        print(format_replan_table(res))
    path = write_results(res, out)
    print(f"\nresults: {path}")
    if not args.no_figures:
        for f in experiment_figures(res, out) + replan_figures(res, out):
            print(f"figure: {f}")
    bad = [(r["method"], r["t_f"]) for r in res["runs"]
           if max(t["final_pos_err"] for t in r["per_trial"]) > 0.2
           or sum(t["tracker_failures"] for t in r["per_trial"]) > 0]
    if bad:
        print(f"WARNING: goal not reached within 0.2 m or tracker failures in {bad}")
        return 4
    return 0
