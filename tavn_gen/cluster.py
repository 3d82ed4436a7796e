"""Experiment flights on a Dask distributed cluster (``--scheduler ADDRESS``).

The unit of work is the experiment's per-flight worker function
(:func:`tavn_gen.experiment._fly_one`): one Dask task per flight, so that what a flight
runs on can change without touching this module.  A worker process keeps the library,
tracker, observer and planner of each (config, scenario, library) it has seen, as the
experiment's process-pool workers do, and flies one flight at a time (a lock: the
loaded C objects are not shared between threads, so start workers with
``--nthreads 1`` and as many processes as cores).

The library reaches the workers in one of two ways (``worker_lib``):

* ``"ship"`` (default): the generated C sources of the client's library (the folder
  :func:`tavn_gen.flight.library_path` resolves, build products left out) are sent
  once to every worker as a :class:`LibraryBundle` and compiled there with its
  Makefile, into ``<cache>/shipped-<digest>`` (``TAVN_GEN_CACHE`` or
  ``~/.cache/tavn-gen`` on the worker);
* ``"build"``: every worker generates the library from the config itself, in the
  per-config-hash cache folder (:func:`tavn_gen.flight.cache_dir`).

Either way a file lock serialises the build between the worker processes of one
machine.  Same sources, compiler and flags give the same library, and a flight's
randomness comes only from its seed, so a cluster run gives the same flights as a
local one.

Failures: a task that raises is retried ``retries`` times (on any worker); a task whose
worker dies is rescheduled by the scheduler (up to its ``allowed-failures``, then
``KilledWorker``).  Every flight ends as exactly one result or one error, keyed by its
index: nothing is lost or counted twice.

``scheduler``: a scheduler address (``tcp://host:8786``, ``host:8786``), or ``local``
/ ``local:N`` for a LocalCluster of N worker processes on the loopback interface
(default N = 2).
"""
from __future__ import annotations

import contextlib
import hashlib
from asyncio import CancelledError
import os
import threading
import uuid
from dataclasses import dataclass
from pathlib import Path

from .config import ConfigError
from .folder_lock import folder_lock

BUILD_SUFFIXES = (".o", ".a", ".so", ".dylib", ".dll")
WORKER_LIBS = ("ship", "build")


class ClusterError(RuntimeError):
    """The cluster could not be reached or set up."""


@dataclass(frozen=True)
class LibraryBundle:
    """The generated sources of one library (build products left out), to compile on a
    worker: ``files`` is ((name, bytes), ...) sorted by name, ``digest`` their SHA-256."""
    config_hash: str
    digest: str
    files: tuple

    @classmethod
    def from_folder(cls, path) -> "LibraryBundle":
        p = Path(path)
        folder = p if p.is_dir() else p.parent
        files = tuple(sorted((f.name, f.read_bytes()) for f in folder.iterdir()
                             if f.is_file() and f.suffix not in BUILD_SUFFIXES))
        import json
        man = [b for n, b in files if n.endswith("_manifest.json")]
        if not man or "Makefile" not in {n for n, _ in files}:
            raise ClusterError(f"{folder}: not a generated folder (no manifest or Makefile)")
        h = hashlib.sha256()
        for n, b in files:
            h.update(n.encode() + b"\0" + hashlib.sha256(b).digest())
        return cls(json.loads(man[0]).get("config_hash", ""), h.hexdigest(), files)

    def install(self, root) -> Path:
        """Write the sources under ``root/shipped-<digest>`` and compile them there (once per
        machine, under a file lock); returns the shared library's path."""
        from . import codegen
        out = Path(root) / f"shipped-{self.digest[:16]}"
        with folder_lock(out):
            stamp = out / ".digest"
            if not (stamp.is_file() and stamp.read_text() == self.digest):
                out.mkdir(parents=True, exist_ok=True)
                for name, data in self.files:
                    (out / name).write_bytes(data)
                stamp.write_text(self.digest)
            return codegen.compile_library(out)


def _cache_root() -> Path:
    return Path(os.environ.get("TAVN_GEN_CACHE") or Path.home() / ".cache" / "tavn-gen")


# --------------------------------------------------------------------------- worker side
_LOADED: dict = {}               # (config hash, scenario hash, library key) -> experiment._W
_FLIGHT_LOCK = threading.Lock()


def _library_on_worker(cfg, lib) -> str:
    """The compiled library for ``lib``: a bundle (compiled here), a local path, or None
    (generated here from the config, :func:`tavn_gen.flight.library_path`)."""
    from .flight import library_path
    if isinstance(lib, LibraryBundle):
        return str(lib.install(_cache_root()))
    return str(library_path(cfg, lib))      # lib None: built under the cache folder's lock


def run_flight(cfg, scenario, lib, task: tuple, fly_one=None) -> dict:
    """Fly one experiment task ``(method, t_f, seed, keep_series, replan_hz)`` in this
    process with the controllers of (cfg, scenario, lib), loaded once per process.
    ``fly_one``: the per-flight function (default :func:`tavn_gen.experiment._fly_one`)."""
    from . import experiment
    lib_key = lib.digest if isinstance(lib, LibraryBundle) else str(lib)
    key = (cfg.hash(), scenario.hash(), lib_key)
    with _FLIGHT_LOCK:
        if key not in _LOADED:
            experiment._init_worker(cfg, scenario, _library_on_worker(cfg, lib))
            _LOADED[key] = dict(experiment._W)
        experiment._W.clear()
        experiment._W.update(_LOADED[key])
        return (fly_one or experiment._fly_one)(*task)


# --------------------------------------------------------------------------- client side
def parse_local(scheduler: str):
    """N for ``local`` / ``local:N`` (a LocalCluster), else None (a scheduler address)."""
    s = str(scheduler)
    if s == "local":
        return 2
    if s.startswith("local:"):
        try:
            n = int(s[6:])
        except ValueError:
            n = 0
        if not 1 <= n <= 256:
            raise ConfigError(f"scheduler = {s!r}: local:N needs 1 <= N <= 256 workers")
        return n
    return None


def check_retries(retries) -> int:
    if isinstance(retries, bool) or not isinstance(retries, int) or not 0 <= retries <= 100:
        raise ConfigError(f"retries = {retries!r} is out of range; allowed [0, 100]")
    return retries


@contextlib.contextmanager
def connect(scheduler):
    """A ``distributed.Client`` for a scheduler address or ``local[:N]`` (a LocalCluster of
    N single-threaded worker processes on 127.0.0.1, closed on exit); a Client passes
    through."""
    try:
        from distributed import Client, LocalCluster
    except ImportError as e:        # pragma: no cover - a pinned dependency
        raise ClusterError(f"--scheduler needs dask[distributed]: {e}") from None
    if isinstance(scheduler, Client):
        yield scheduler
        return
    n = parse_local(scheduler)
    if n is not None:
        with LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                          host="127.0.0.1", dashboard_address=None) as lc, Client(lc) as c:
            yield c
        return
    try:
        c = Client(str(scheduler), timeout="20s")
    except (OSError, TimeoutError) as e:
        raise ClusterError(f"scheduler {scheduler!r}: cannot connect ({e})") from None
    try:
        yield c
    finally:
        c.close()


def n_workers(client) -> int:
    return len(client.scheduler_info().get("workers", {}))


@dataclass
class FlightJob:
    """One flight to run: its configuration, scenario, library and experiment task."""
    cfg: object
    scenario: object
    lib: object                 # LibraryBundle, a local path (str) or None (build)
    task: tuple                 # (method, t_f, seed, keep_series, replan_hz)


def worker_library(cfg, so, worker_lib: str):
    """What the workers get for a library built locally at ``so``: a bundle or None."""
    if worker_lib not in WORKER_LIBS:
        raise ConfigError(f"worker_lib = {worker_lib!r}: allowed {', '.join(WORKER_LIBS)}")
    return LibraryBundle.from_folder(so) if worker_lib == "ship" else None


def run_flights(client, jobs: list[FlightJob], progress=None, retries: int = 1,
             fly_one=None, note=None) -> tuple[dict, dict]:
    """Run the jobs on the cluster; returns ``(results, errors)``, both keyed by the job's
    index, together covering every job exactly once.  ``progress``: an
    :class:`~tavn_gen.experiment.Progress` updated as flights finish (``note(job,
    result)`` its text).  Library bundles are scattered once to every worker."""
    from distributed import as_completed
    check_retries(retries)
    scattered = {}
    for j in jobs:
        if isinstance(j.lib, LibraryBundle) and j.lib.digest not in scattered:
            scattered[j.lib.digest] = client.scatter(j.lib, broadcast=True, hash=False)
    run = uuid.uuid4().hex[:12]
    futures = {}
    for i, j in enumerate(jobs):
        lib = scattered[j.lib.digest] if isinstance(j.lib, LibraryBundle) else j.lib
        f = client.submit(run_flight, j.cfg, j.scenario, lib, j.task, fly_one,
                          key=f"tavn-flight-{run}-{i}", retries=retries, pure=False)
        futures[f.key] = (i, f)
    results, errors = {}, {}
    try:
        for f in as_completed([f for _, f in futures.values()]):
            i, _ = futures[f.key]
            if i in results or i in errors:          # never counted twice
                raise ClusterError(f"flight {i} completed twice")
            # result() rather than the status at this instant: a finished flight whose
            # worker dies before its result is fetched is recomputed by the scheduler, and
            # result() waits for that; it raises only for a flight that finally failed
            try:
                results[i] = f.result()
            except (Exception, CancelledError) as exc:  # noqa: BLE001 - reported per flight
                errors[i] = f"{type(exc).__name__}: {exc}"
            if progress is not None:
                progress.update(note=note(jobs[i], results.get(i)) if note else "")
    finally:
        for _, f in futures.values():
            if not f.done():
                f.cancel()
    missing = set(range(len(jobs))) - set(results) - set(errors)
    if missing:                                      # pragma: no cover - as_completed covers all
        raise ClusterError(f"flights {sorted(missing)} returned nothing")
    return results, errors


def _flight_note(job: FlightJob, result) -> str:
    m, tf, hz = job.task[0], job.task[1], job.task[4]
    return f"({m} t_f {tf:g}" + (f", re-plan {hz:g} Hz)" if hz > 0 else ")")


def run_experiment_tasks(scheduler, cfg, scenario, so, tasks, progress=None, retries: int = 1,
                         worker_lib: str = "ship", fly_one=None) -> tuple[list, int]:
    """The experiment's tasks flown on a cluster: (flight dicts in task order, number of
    workers).  Failed flights raise one ExperimentError naming each of them, after
    every other flight has finished."""
    from .experiment import ExperimentError
    lib = worker_library(cfg, so, worker_lib)
    with connect(scheduler) as client:
        workers = n_workers(client)
        results, errors = run_flights(client, [FlightJob(cfg, scenario, lib, t) for t in tasks],
                                      progress, retries, fly_one, note=_flight_note)
    if errors:
        lines = [f"{tasks[i][0]} t_f = {tasks[i][1]} seed {tasks[i][2]} re-plan "
                 f"{tasks[i][4]:g} Hz: {errors[i]}" for i in sorted(errors)]
        raise ExperimentError(f"{len(errors)} of {len(tasks)} flights failed on the cluster: "
                              + "; ".join(lines))
    return [results[i] for i in range(len(tasks))], workers
