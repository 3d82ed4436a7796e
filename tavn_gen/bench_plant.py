"""``tavn-gen bench plant``: wall time of the reference plant and of a closed-loop flight.

Experiments fly hundreds of runs, so the plant must run far faster than real time
(issue target: 10 s at 1 kHz in <= 0.5 s; a whole 10 s flight in <= 1 s).
"""
from __future__ import annotations

import statistics
import sys
import time

import numpy as np

from .config import load_config


def _plant_runs(cfg, repeats: int) -> list[float]:
    from .plant import Plant
    plant = Plant(cfg)
    rng = np.random.default_rng(0)
    times = []
    for _ in range(repeats):
        plant.reset([0.0, 0.0, 10.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        u = np.array([0.0, 0.0, 0.0, cfg.model.g])
        t0 = time.perf_counter()
        for _ in range(1000):   # 10 s, commands at 100 Hz, plant at 1 kHz
            u[:3] = np.clip(u[:3] + 0.01 * rng.standard_normal(3), -0.3, 0.3)
            plant.step(u, 0.01)
        times.append(time.perf_counter() - t0)
    return times


def _pct(v, q):
    return float(np.percentile(np.asarray(v), q))


def run(args) -> int:
    cfg = load_config(args.config)
    repeats = max(5, min(50, args.steps // 200))
    print(f"bench plant: {repeats} runs of 10 s at {1.0 / cfg.plant.dt:.0f} Hz "
          "(commands at 100 Hz) ...", file=sys.stderr)
    t = _plant_runs(cfg, repeats)
    print("| what | median s | p95 s | max s | real-time factor (median) |")
    print("|---|---|---|---|---|")
    print(f"| plant, 10 s flight | {statistics.median(t):.3f} | {_pct(t, 95):.3f} | {max(t):.3f} "
          f"| {10.0 / statistics.median(t):.0f}x |")
    from .flight import fly, load_controllers
    from .scenario import load_scenario
    sc = load_scenario("paper-sim")
    tracker, _ = load_controllers(cfg)
    walls = []
    for seed in range(3):
        r = fly(cfg, sc, "pbvs", 7.0, seed=seed, tracker=tracker)
        walls.append(r.wall_s / (r.t[-1] / 10.0))
    print(f"| closed-loop flight (plant + C onboard core), per 10 s | "
          f"{statistics.median(walls):.3f} | {_pct(walls, 95):.3f} | {max(walls):.3f} | "
          f"{10.0 / statistics.median(walls):.0f}x |")
    return 0
