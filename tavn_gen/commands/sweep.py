"""``tavn-gen sweep``: experiment flights over a grid of scenario and config values."""
from __future__ import annotations

from .args import add_cluster_arguments, add_scenario_arguments, check_cluster_arguments


def add_arguments(p) -> None:
    add_scenario_arguments(p)
    p.add_argument("--grid", action="append", default=[], metavar="KEY=[V1,V2,...]",
                   help="a grid axis (repeatable): t_f, method, replan_hz, a scenario key "
                        "(wind.mean, wind.gust_std, ...) or a config key (tracker.Q.0, ...) "
                        "and a YAML list of values, e.g. --grid 'wind.mean=[[0,0,0],[2,0,0]]'")
    p.add_argument("--trials", type=int, default=1, help="trials per grid point (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of trial 0 (trial i uses seed + i)")
    p.add_argument("--jobs", type=int, default=None,
                   help="local worker processes (default: the number of cores available)")
    p.add_argument("--lib", default=None, metavar="PATH",
                   help="compiled library or generated folder of the base config (other "
                        "configs of the grid are generated into the cache)")
    p.add_argument("--out", default=None, metavar="DIR",
                   help="where sweep.csv and sweep.png go (default: results/sweep-<scenario>)")
    p.add_argument("--no-figures", action="store_true", help="skip the summary figure")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    add_cluster_arguments(p)


def run(args) -> int:
    from ..config import ConfigError, load_config
    from ..scenario import load_scenario
    from ..sweep import format_summary, parse_axis, run_sweep, sweep_figure, write_csv
    check_cluster_arguments(args)
    cfg = load_config(args.config)
    sc = load_scenario(args.scenario)
    if not args.grid:
        raise ConfigError("--grid: give at least one axis, e.g. --grid 't_f=[5.1, 7.5]'")
    axes = [parse_axis(g, cfg, sc) for g in args.grid]
    res = run_sweep(cfg, sc, axes, trials=args.trials, seed=args.seed, jobs=args.jobs,
                    scheduler=args.scheduler, retries=args.retries, worker_lib=args.worker_lib,
                    progress=not args.quiet, lib=args.lib)
    out = args.out or f"results/sweep-{sc.name}"
    where = (f"the Dask cluster {args.scheduler}" if args.scheduler else "local processes")
    print(f"Sweep {sc.name}: {res['flights']} flights on {res['workers']} worker(s) "
          f"({where}) in {res['wall_s']:.1f} s\n")
    print(format_summary(res["rows"], axes))
    print(f"\ntable: {write_csv(res['rows'], f'{out}/sweep.csv')}")
    if not args.no_figures:
        print(f"figure: {sweep_figure(res['rows'], axes, f'{out}/sweep.png')}")
    if res["failed"]:
        bad = [r for r in res["rows"] if r["status"] != "ok"]
        for r in bad:
            print(f"FAILED point {r['point']} {r['method']} t_f {r['t_f']:g} seed {r['seed']}: "
                  f"{r['error']}")
        return 4
    return 0
