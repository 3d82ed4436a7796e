"""Software-in-the-loop through tavn_runner in lockstep: the host plant plays the autopilot
over loopback MAVLink (pymavlink); the flights equal the in-process ones (the same core,
the same seeds, float32 on the wire)."""
import shutil

import pytest

from tavn_gen import sil
from tavn_gen.flight import fly
from tavn_gen.scenario import load_scenario

pytestmark = [pytest.mark.compiler,
              pytest.mark.skipif(shutil.which("make") is None, reason="needs make")]





@pytest.mark.parametrize("method", ["ovs", "pbvs"])
def test_lockstep_flight_reaches_the_goal_as_in_process(runner_exe, neo_build, cfg, method):
    sc = load_scenario("paper-sim")
    a = fly(cfg, sc, method, 5.1, seed=3, lib=neo_build)
    b = sil.fly_process(cfg, sc, method, 5.1, seed=3, exe=runner_exe, lockstep=True)
    mb = b.metrics
    assert mb["final_pos_err"] < 0.2 and mb["tracker_failures"] == 0
    assert mb["mask_errors"] == 0
    r = mb["runner"]
    assert r["clock"] == "lockstep" and r["ticks"] == b.t.size and r["missions"] == 1
    assert r["plans_made"] == 1 and r["plans_fallback"] == 0
    assert sum(r["drops"].values()) == 0
    for k in ("avg_px", "max_px", "rms_thrust", "rms_roll_deg", "rms_pitch_deg"):
        assert abs(mb[k] - a.metrics[k]) <= 0.02 * abs(a.metrics[k]), (k, mb[k], a.metrics[k])
    assert abs(b.x_true[-1] - a.x_true[-1]).max() < 0.02


def test_ardupilot_mask_and_guided_mode(runner_exe, cfg):
    sc = load_scenario("paper-sim")
    b = sil.fly_process(cfg, sc, "pbvs", 5.1, seed=1, exe=runner_exe, autopilot="ardupilot")
    assert b.metrics["mask_errors"] == 0            # type_mask 0, zero roll/pitch rates
    assert b.metrics["final_pos_err"] < 0.2 and b.metrics["runner"]["missions"] == 1


def test_experiment_cli_through_the_runner(runner_exe, tmp_path, capsys, monkeypatch):
    from tavn_gen import cli
    monkeypatch.setattr(sil, "runner_for", lambda cfg: runner_exe)
    args = ["--tf", "6.6", "--trials", "1", "--jobs", "1", "--quiet", "--no-figures"]
    assert cli.main(["experiment", "paper-sim", *args, "--runner", "process",
                     "--out", str(tmp_path / "p")]) == 0
    proc = capsys.readouterr().out
    assert cli.main(["experiment", "paper-sim", *args, "--out", str(tmp_path / "i")]) == 0
    inproc = capsys.readouterr().out

    def table(text):
        return [ln for ln in text.splitlines() if ln.lstrip().startswith("6.6")]
    assert table(proc) and len(table(proc)) == len(table(inproc))
    import json
    p = json.loads((tmp_path / "p" / "results.json").read_text())
    i = json.loads((tmp_path / "i" / "results.json").read_text())
    assert p["runner"] == "process"
    for rp, ri in zip(p["runs"], i["runs"]):
        assert (rp["method"], rp["t_f"]) == (ri["method"], ri["t_f"])
        for k in ("avg_px", "max_px"):
            assert abs(rp[k] - ri[k]) <= 0.02 * ri[k], (k, rp[k], ri[k])


def test_wall_clock_flight_reaches_the_goal(runner_exe, cfg):
    """The real-time path: the runner on its own clock, the plant sending at 100 Hz."""
    sc = load_scenario("paper-sim")
    b = sil.fly_process(cfg, sc, "pbvs", 5.1, seed=4, exe=runner_exe, lockstep=False)
    r = b.metrics["runner"]
    assert r["clock"] == "wall" and r["missions"] == 1 and r["plans_made"] == 1
    assert abs(r["ticks"] - b.t.size) <= 0.05 * b.t.size          # 100 Hz on both sides
    assert b.metrics["final_pos_err"] < 0.2 and b.metrics["mask_errors"] == 0
