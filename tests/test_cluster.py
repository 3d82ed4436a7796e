"""Experiment flights on a two-worker Dask LocalCluster (processes, loopback only): the same
flights as a local run, a task that raises once is retried, a worker that dies as a flight
starts or in the middle of one is replaced and that flight rescheduled (never lost, never
counted twice), a flight that always fails is reported alone."""
import os
import sys
from pathlib import Path

import numpy as np
import pytest

from tavn_gen import cluster
from tavn_gen.experiment import ExperimentError, _fly_one, run_experiment
from tavn_gen.metrics import EXTRA_FIELDS, RESULT_FIELDS
from tavn_gen.scenario import from_dict

distributed = pytest.importorskip("distributed")
import cloudpickle  # noqa: E402  (a dependency of distributed)

# the fault-injecting flight functions below are defined here: ship them by value
cloudpickle.register_pickle_by_value(sys.modules[__name__])

pytestmark = [pytest.mark.compiler, pytest.mark.slow]

# the fields that do not depend on wall-clock time
EXACT = tuple(f for f in RESULT_FIELDS + EXTRA_FIELDS + ("qp_iter_max",)
              if not f.startswith("step_us"))


@pytest.fixture(scope="module")
def hop(hop_dict):
    """paper-sim with the start 2 m short of the goal: short flights (2 s + 0.5 s)."""
    return from_dict(hop_dict(extra_time=0.5, t_f_values=[2.0], trials=2))


@pytest.fixture(scope="module")
def client(tmp_path_factory):
    """Two single-threaded worker processes on 127.0.0.1; their library cache is a
    temporary folder (the workers inherit the environment when they start)."""
    mp = pytest.MonkeyPatch()
    mp.setenv("TAVN_GEN_CACHE", str(tmp_path_factory.mktemp("worker-cache")))
    with cluster.connect("local:2") as c:
        c.wait_for_workers(2, timeout=60)
        yield c
    mp.undo()


@pytest.fixture(scope="module")
def local(cfg, neo_build, hop):
    """The reference: the same experiment flown in this process."""
    return run_experiment(cfg, hop, jobs=1, lib=neo_build, progress=False)


def _same_flights(a: dict, b: dict) -> None:
    assert [(r["method"], r["t_f"], r["trials"]) for r in a["runs"]] == \
           [(r["method"], r["t_f"], r["trials"]) for r in b["runs"]]
    for ra, rb in zip(a["runs"], b["runs"]):
        assert ra["s_nom"] == rb["s_nom"]
        assert [t["seed"] for t in ra["per_trial"]] == [t["seed"] for t in rb["per_trial"]]
        for ta, tb in zip(ra["per_trial"], rb["per_trial"]):
            for k in EXACT:
                assert np.array_equal(ta[k], tb[k], equal_nan=True), k
            assert ta["status_counts"] == tb["status_counts"]
    assert a["_series"].keys() == b["_series"].keys()
    for key, sa in a["_series"].items():
        for k in ("t", "pixel_error", "position"):
            assert np.array_equal(sa[k], b["_series"][key][k], equal_nan=True), (key, k)


@pytest.mark.parametrize("worker_lib", ["ship", "build"])
def test_cluster_run_equals_local_run(cfg, neo_build, hop, client, local, worker_lib, capsys):
    res = run_experiment(cfg, hop, lib=neo_build, scheduler=client, worker_lib=worker_lib,
                         progress=True)
    assert res["jobs"] == 2
    _same_flights(local, res)
    err = capsys.readouterr().err
    assert "4/4 flights" in err and "0/4" not in err


def _tasks(hop):
    return [(m, 2.0, s, False, 0.0) for s in (0, 1) for m in ("ovs", "pbvs")]


ALL = sorted((m, s) for s in (0, 1) for m in ("ovs", "pbvs"))


def _check_against_local(flights, local, expect=ALL):
    """Every expected task once, each equal to the local flight of the same (method, seed)."""
    assert sorted((f["method"], f["seed"]) for f in flights) == expect
    for f in flights:
        run = next(r for r in local["runs"] if r["method"] == f["method"])
        ref = next(t for t in run["per_trial"] if t["seed"] == f["seed"])
        for k in EXACT:
            assert np.array_equal(f[k], ref[k], equal_nan=True), k


def raise_once(marker_dir):
    """A flight function that raises on the first attempt of (pbvs, seed 1)."""
    def fly_one(method, t_f, seed, keep_series, replan_hz=0.0):
        marker = Path(marker_dir) / f"{method}-{seed}"
        if (method, seed) == ("pbvs", 1) and not marker.exists():
            marker.write_text(str(os.getpid()))
            raise RuntimeError("injected failure")
        return _fly_one(method, t_f, seed, keep_series, replan_hz)
    return fly_one


def die_once(marker_dir):
    """A flight function whose worker process dies on the first attempt of (ovs, seed 0)."""
    def fly_one(method, t_f, seed, keep_series, replan_hz=0.0):
        marker = Path(marker_dir) / f"{method}-{seed}"
        if (method, seed) == ("ovs", 0) and not marker.exists():
            marker.write_text(str(os.getpid()))
            os._exit(1)
        return _fly_one(method, t_f, seed, keep_series, replan_hz)
    return fly_one


def die_mid_flight(marker_dir, at_tick=100):
    """A flight function that records every attempt of every flight, and whose worker
    process dies inside the first attempt of (ovs, seed 0), at the onboard core's
    ``at_tick``-th control tick (1 s into the 2.5 s flight)."""
    def fly_one(method, t_f, seed, keep_series, replan_hz=0.0):
        from tavn_gen import experiment, flight
        d = Path(marker_dir)
        with open(d / f"attempts-{method}-{seed}", "a") as fh:
            fh.write(f"{os.getpid()}\n")
        marker = d / f"{method}-{seed}"
        if (method, seed) == ("ovs", 0) and not marker.exists():
            marker.write_text(str(os.getpid()))
            onb = flight.onboard_for(experiment._W["cfg"], tracker=experiment._W["tracker"])
            tick, ticks = onb.tick, [0]

            def dying_tick(t):
                ticks[0] += 1
                if ticks[0] == at_tick:
                    (d / "died-at").write_text(f"{ticks[0]} {t!r}")
                    os._exit(1)
                return tick(t)
            onb.tick = dying_tick            # this process ends inside the flight
        return _fly_one(method, t_f, seed, keep_series, replan_hz)
    return fly_one


def always_fails(method, t_f, seed, keep_series, replan_hz=0.0):
    if (method, seed) == ("ovs", 1):
        raise RuntimeError("injected permanent failure")
    return _fly_one(method, t_f, seed, keep_series, replan_hz)


def test_task_raising_once_is_retried(cfg, neo_build, hop, client, local, tmp_path):
    flights, workers = cluster.run_experiment_tasks(client, cfg, hop, neo_build, _tasks(hop),
                                                    retries=1, fly_one=raise_once(tmp_path))
    assert (tmp_path / "pbvs-1").exists()          # it did raise once
    _check_against_local(flights, local)


def test_worker_death_is_rescheduled(cfg, neo_build, hop, client, local, tmp_path):
    pids = set(client.run(os.getpid).values())
    flights, _ = cluster.run_experiment_tasks(client, cfg, hop, neo_build, _tasks(hop),
                                              retries=0, fly_one=die_once(tmp_path))
    dead = int((tmp_path / "ovs-0").read_text())
    assert dead in pids                              # a worker process did die
    client.wait_for_workers(2, timeout=60)
    assert dead not in set(client.run(os.getpid).values())
    _check_against_local(flights, local)


def test_worker_dying_mid_flight_has_it_rescheduled_once(cfg, neo_build, hop, client, local,
                                                         tmp_path):
    """The worker dies at tick 100 of a flight (no retries allowed for raised errors): the
    scheduler reruns that flight on a live worker; every flight comes back exactly once,
    equal to the local run, and the dead flight's rerun is the only extra attempt that
    did not come from the lost worker."""
    pids = set(client.run(os.getpid).values())
    flights, _ = cluster.run_experiment_tasks(client, cfg, hop, neo_build, _tasks(hop),
                                              retries=0, fly_one=die_mid_flight(tmp_path))
    dead = int((tmp_path / "ovs-0").read_text())
    assert dead in pids
    n, t = (tmp_path / "died-at").read_text().split()
    assert int(n) == 100 and float(t) == pytest.approx(0.99)     # mid-flight: t = 99 dt
    attempts = {(m, s): (tmp_path / f"attempts-{m}-{s}").read_text().split()
                for m, s in ALL}
    assert attempts[("ovs", 0)][0] == str(dead) and len(attempts[("ovs", 0)]) == 2
    assert attempts[("ovs", 0)][1] != str(dead)                  # rerun elsewhere
    for key, pid_list in attempts.items():
        # a flight is rerun only if the worker that held it died (its result lost)
        assert len(pid_list) == 1 or pid_list[0] == str(dead), (key, pid_list)
    _check_against_local(flights, local)                         # each once, unchanged
    client.wait_for_workers(2, timeout=60)
    assert dead not in set(client.run(os.getpid).values())


def test_permanent_failure_is_reported_per_flight(cfg, neo_build, hop, client, local):
    jobs = [cluster.FlightJob(cfg, hop, cluster.worker_library(cfg, neo_build, "ship"), t)
            for t in _tasks(hop)]
    results, errors = cluster.run_flights(client, jobs, retries=1, fly_one=always_fails)
    bad = [i for i, j in enumerate(jobs) if j.task[0] == "ovs" and j.task[2] == 1]
    assert list(errors) == bad and "injected permanent failure" in errors[bad[0]]
    assert sorted(results) == [i for i in range(len(jobs)) if i not in bad]
    _check_against_local(list(results.values()), local, [p for p in ALL if p != ("ovs", 1)])
    with pytest.raises(ExperimentError, match=r"1 of 4 flights failed.*ovs t_f = 2.0 seed 1"):
        cluster.run_experiment_tasks(client, cfg, hop, neo_build, _tasks(hop), retries=0,
                                     fly_one=always_fails)


def test_bad_cluster_arguments(cfg, neo_build):
    with pytest.raises(ValueError, match="local:N"):
        cluster.parse_local("local:0")
    with pytest.raises(ValueError, match="worker_lib"):
        cluster.worker_library(cfg, neo_build, "copy")
    with pytest.raises(cluster.ClusterError, match="not a generated folder"):
        cluster.LibraryBundle.from_folder(Path(__file__).parent)


def test_sweep_on_the_cluster_equals_the_local_sweep(cfg, neo_build, hop, client):
    """A grid over a scenario value and a config value (a second library, built on the
    client and shipped): the same rows from the cluster as from local processes."""
    from tavn_gen.sweep import parse_axis, run_sweep
    q = cfg.observer.q_force
    axes = [parse_axis("wind.mean=[[0,0,0],[0,-2,0]]", cfg, hop),
            parse_axis(f"observer.q_force=[{q!r}, {2 * q!r}]", cfg, hop),
            parse_axis("method=[ovs]", cfg, hop)]
    here = run_sweep(cfg, hop, axes, seed=3, jobs=2, progress=False, lib=neo_build)
    there = run_sweep(cfg, hop, axes, seed=3, scheduler=client, progress=False, lib=neo_build)
    assert there["workers"] == 2 and here["failed"] == there["failed"] == 0
    assert len({r["config_hash"] for r in here["rows"]}) == 2
    assert len(here["rows"]) == len(there["rows"]) == 4
    for a, b in zip(here["rows"], there["rows"]):
        for k, v in a.items():
            if k not in ("plan_time_s", "flight_wall_s") and not k.startswith("step_us"):
                assert v == b[k] or (v != v and b[k] != b[k]), k
