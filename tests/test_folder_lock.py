"""Two processes building the same config into the library cache at once: one generates
and compiles under the folder's lock, the other waits and finds it built; both load a
valid library (tavn_gen.folder_lock around tavn_gen.flight.library_path)."""
import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from tavn_gen.flight import cache_dir

pytestmark = pytest.mark.compiler

# One builder: waits for the common start time, records every generate/compile it runs
# (enter and leave times), then loads the library it got and checks it was made from
# this config (flight.checked_library) and that its tracker runs one step.
BUILDER = textwrap.dedent("""
    import json, sys, time
    from tavn_gen import codegen, flight
    from tavn_gen.config import load_config
    start, record = float(sys.argv[1]), sys.argv[2]
    calls = []
    def traced(name, f):
        def g(*a, **k):
            t0 = time.time()
            try:
                return f(*a, **k)
            finally:
                calls.append((name, t0, time.time()))
        return g
    codegen.generate = traced("generate", codegen.generate)
    codegen.compile_library = traced("compile", codegen.compile_library)
    cfg = load_config("neo")
    while time.time() < start:
        time.sleep(0.001)
    path = flight.library_path(cfg)
    L = flight.checked_library(cfg, path)
    from tavn_gen.binding import Tracker
    tr = Tracker(L)
    tr.init()
    x = [0.0, 0.0, 2.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # hovering at its reference
    tr.set_references([x] * (tr.N + 1), [[0.0, 0.0, 0.0, cfg.model.g]] * tr.N)
    st, u = tr.step_status(x)
    json.dump({"path": str(path), "calls": calls, "status": int(st),
               "u": [float(v) for v in u]}, open(record, "w"))
""")


def test_two_processes_building_one_config_both_get_a_valid_library(cfg, tmp_path):
    env = dict(os.environ, TAVN_GEN_CACHE=str(tmp_path / "cache"))
    start = time.time() + 3.0                       # both past their imports by then
    procs = [subprocess.Popen([sys.executable, "-c", BUILDER, repr(start),
                               str(tmp_path / f"rec{i}.json")], cwd=tmp_path, env=env,
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for i in range(2)]
    for p in procs:
        out, err = p.communicate(timeout=600)
        assert p.returncode == 0, err[-3000:]
    recs = [json.loads((tmp_path / f"rec{i}.json").read_text()) for i in range(2)]
    os.environ["TAVN_GEN_CACHE"], old = str(tmp_path / "cache"), os.environ.get("TAVN_GEN_CACHE")
    try:
        folder = cache_dir(cfg)
    finally:
        if old is None:
            del os.environ["TAVN_GEN_CACHE"]
        else:
            os.environ["TAVN_GEN_CACHE"] = old
    # both got the cache folder's library (cwd has no generated/neo), and it works
    for r in recs:
        assert os.path.dirname(r["path"]) == str(folder)
        assert r["status"] == 0
        # hover at the reference: the command is level hover thrust g (no tilt, no yaw rate)
        assert r["u"] == pytest.approx([0.0, 0.0, 0.0, cfg.model.g], abs=1e-6)
    assert recs[0]["u"] == recs[1]["u"]
    # exactly one generated the folder: the other waited for the lock and found it built
    gens = [c for r in recs for c in r["calls"] if c[0] == "generate"]
    assert len(gens) == 1
    # no two builds of the folder overlapped in time
    spans = sorted((c[1], c[2]) for r in recs for c in r["calls"])
    assert len(spans) == 3
    assert all(a[1] <= b[0] for a, b in zip(spans, spans[1:])), spans
    assert (folder.parent / (folder.name + ".lock")).is_file()
