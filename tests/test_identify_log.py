"""Identification from flight logs: step-response flights of our plant written as a PX4
ULog (our own writer, read back through pyulog), ROS 2 and ROS 1 bags (rosbags' writers)
and the documented CSV; the fits recover known parameters; bad logs give one-line errors."""
import math
import subprocess
import sys

import numpy as np
import pytest
import yaml

import logsynth
from tavn_gen.config import default_dict, load_config
from tavn_gen.identify import ModelPlant, excited_windows, identify_log, with_model
from tavn_gen.logs import LogError, ned_frd_to_enu_flu_euler, read_log
from tavn_gen.plant import Plant, Sensors

TRUE = dict(tau_roll=0.2, k_roll=0.9, tau_pitch=0.3, k_pitch=0.85, drag_kd=0.03)


@pytest.fixture(scope="module")
def neo():
    return load_config("neo")


@pytest.fixture(scope="module")
def plant_flight(neo):
    return logsynth.fly_steps(neo, Plant(neo), Sensors(neo, seed=3))


@pytest.fixture(scope="module")
def logs(tmp_path_factory, neo, plant_flight):
    d = tmp_path_factory.mktemp("logs")
    return {"ulog": logsynth.write_ulog(d / "flight.ulg", plant_flight),
            "ros2": logsynth.write_bag(d / "flight_ros2", plant_flight, neo.plant.mass),
            "ros1": logsynth.write_bag(d / "flight.bag", plant_flight, neo.plant.mass, ros1=True),
            "csv": logsynth.write_csv(d / "flight.csv", plant_flight)}


def _yaw_loop(cfg):
    """The plant's yaw loop about hover: ṙ = kp(r_ref − r) − D·r, D = c_d ρ² ΣΩ / Jz, so
    gain kp/(kp + D) and lag 1/(kp + D) (a first-order response of r to r_ref)."""
    pc = cfg.plant
    p = Plant(cfg)
    rho2 = np.mean(np.square(p._rx) + np.square(p._ry))
    D = pc.rotor_drag * rho2 * p.n_rotors * p.hover_speed / pc.inertia[2]
    kp = pc.attitude.kp_yaw_rate
    return kp / (kp + D), 1.0 / (kp + D)


def test_ned_frd_conversion_matches_closed_form(rng):
    """PX4 quaternions (NED/FRD, built with SciPy in the test writer) give back the ENU/FLU
    Euler angles, and φ = φ_FRD, θ = −θ_FRD, ψ = π/2 − ψ_NED."""
    from scipy.spatial.transform import Rotation
    e = np.column_stack([rng.uniform(-0.6, 0.6, 50), rng.uniform(-0.6, 0.6, 50),
                         rng.uniform(-3.1, 3.1, 50)])
    q = np.array([logsynth._ned_quat(*row) for row in e])
    back = ned_frd_to_enu_flu_euler(q)
    dyaw = (back[:, 2] - e[:, 2] + np.pi) % (2 * np.pi) - np.pi
    assert np.allclose(back[:, :2], e[:, :2], atol=1e-12) and np.abs(dyaw).max() < 1e-12
    ned = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_euler("ZYX")     # yaw, pitch, roll (FRD/NED)
    assert np.allclose(ned[:, 2], e[:, 0], atol=1e-12)
    assert np.allclose(ned[:, 1], -e[:, 1], atol=1e-12)
    assert np.allclose((ned[:, 0] - (np.pi / 2 - e[:, 2]) + np.pi) % (2 * np.pi) - np.pi, 0,
                       atol=1e-12)


def test_excited_windows_find_steps():
    h = 0.01
    u = np.zeros(2000)
    u[300:500] = 0.2                      # a step at 3 s, back at 5 s
    u[1500:1520] = 0.01                   # below the threshold
    w = excited_windows(u, h, math.radians(2.0))
    assert len(w) == 1
    k0, k1 = w[0]
    # the 0.5 s moving-range windows that straddle a step start at 2.51-2.99 s and
    # 4.51-4.99 s; the window opens 0.5 s before the first and closes 3 s after the last ends
    assert k0 * h == pytest.approx(2.51 - 0.5, abs=1e-9)
    assert k1 * h == pytest.approx(4.99 + 0.5 + 3.0, abs=1e-9)
    assert excited_windows(np.zeros(500), h, 0.01) == []


def test_model_plant_csv_recovers_known_parameters(tmp_path, neo):
    """The controller model itself with known τ, k, K_D flies the steps (configured sensor
    noise); through the CSV (throttle = C0 + C1·T) the fit recovers them: attitude within
    5 standard errors and 1%, K_D within 2%, the thrust map c0 within 0.002, c1 within 0.5%,
    and the yaw rate gain 1, lag 0 of ψ̇ = ψ̇_cmd (gain within 0.5%, lag < 5 ms)."""
    mc = with_model(neo, **TRUE)
    fl = logsynth.fly_steps(mc, ModelPlant(mc), Sensors(neo, seed=5))
    r = identify_log(read_log(logsynth.write_csv(tmp_path / "m.csv", fl)), neo.model.g)
    for f in (r.roll, r.pitch):
        for name, val, se in (("tau", f.tau, f.tau_se), ("k", f.k, f.k_se)):
            true = TRUE[f"{name}_{f.axis}"]
            assert abs(val - true) < max(5 * se, 1e-4) and abs(val - true) < 0.01 * true, \
                (f.axis, name, val, true, se)
    assert r.drag.kd == pytest.approx(TRUE["drag_kd"], rel=0.02)
    assert r.thrust.mode == "affine"
    assert r.thrust.c0 == pytest.approx(logsynth.C0, abs=0.002)
    assert r.thrust.c1 == pytest.approx(logsynth.C1, rel=0.005)
    assert r.yaw.gain == pytest.approx(1.0, rel=0.005) and r.yaw.lag < 0.005
    assert r.yaw.r2_model > 0.999


@pytest.mark.parametrize("kind", ["ulog", "ros2", "ros1", "csv"])
def test_plant_logs_recover_the_plant(kind, logs, neo):
    """Every format read back from the NEO plant's step flight gives the plant's
    identified model (neo.yaml's model: block, from `tavn-gen identify`) within τ 1%,
    k 0.5%, K_D 2%; the yaw-rate response of the plant's yaw loop within 2%; and the
    thrust map: hover command within 0.1% (c1 within 1% and c0 within 0.003 for the
    throttle logs; the bags log metric thrust, their map is ~identity)."""
    log = read_log(logs[kind])
    assert log.fmt == ("bag" if kind.startswith("ros") else kind)
    r = identify_log(log, neo.model.g, mass=neo.plant.mass)
    m = neo.model
    assert r.roll.tau == pytest.approx(m.tau_roll, rel=0.01)
    assert r.pitch.tau == pytest.approx(m.tau_pitch, rel=0.01)
    assert r.roll.k == pytest.approx(m.k_roll, rel=0.005)
    assert r.pitch.k == pytest.approx(m.k_pitch, rel=0.005)
    assert r.drag.kd == pytest.approx(m.drag_kd, rel=0.02)
    assert min(r.roll.r2, r.pitch.r2, r.drag.r2) > 0.99
    gain, lag = _yaw_loop(neo)
    assert r.yaw.gain == pytest.approx(gain, rel=0.02) and r.yaw.lag == pytest.approx(lag, rel=0.02)
    assert r.yaw.r2 > 0.999 and r.yaw.r2_model < 0.5      # the model's ψ̇ = ψ̇_cmd is poor here
    if kind in ("ulog", "csv"):
        assert r.thrust.unit == "throttle"
        assert r.thrust.hover == pytest.approx(logsynth.C0 + logsynth.C1 * neo.model.g, rel=0.001)
        assert r.thrust.c1 == pytest.approx(logsynth.C1, rel=0.01)
        assert r.thrust.c0 == pytest.approx(logsynth.C0, abs=0.003)
    else:
        assert r.thrust.unit == "newton"
        assert r.thrust.hover == pytest.approx(neo.model.g, rel=0.001)
    for axis in ("roll", "pitch", "drag", "yaw"):
        assert r.windows[axis]


def test_from_to_limit_the_windows(logs, neo):
    """--from/--to: every window inside the limits (roll steps 2-16 s, pitch 16-30 s, yaw
    rate 30-40 s: cut off, so not fitted); without the pitch steps, a clear error."""
    r = identify_log(read_log(logs["csv"]), neo.model.g, t_from=1.0, t_to=29.5)
    assert r.yaw is None and "yaw-rate response not fitted" in r.table()
    for ws in r.windows.values():
        for a, b in ws:
            assert 1.0 - 1e-9 <= a < b <= 29.5 + 1e-9
    assert r.roll.tau == pytest.approx(neo.model.tau_roll, rel=0.02)
    with pytest.raises(LogError, match=r"no pitch excitation in \[1\.00, 14\.00\] s"):
        identify_log(read_log(logs["csv"]), neo.model.g, t_from=1.0, t_to=14.0)


def _cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "tavn_gen.cli", "identify", *args],
                          capture_output=True, text=True, cwd=cwd)


def test_cli_identify_log_writes_config_and_figures(logs, tmp_path, neo):
    out = tmp_path / "id.yaml"
    r = _cli("--log", str(logs["ulog"]), "--write", str(out), "--figures", str(tmp_path / "fig"),
             cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    for word in ("tau_roll", "drag_kd", "thrust c0", "hover command", "yaw-rate gain", "R²",
                 "windows [s]"):
        assert word in r.stdout
    new = yaml.safe_load(out.read_text())
    assert new["model"]["tau_roll"] == pytest.approx(neo.model.tau_roll, rel=0.01)
    old = default_dict()
    assert {k: v for k, v in new.items() if k != "model"} == \
        {k: v for k, v in old.items() if k != "model"}
    assert "c0 = " in out.read_text() and "c1 = " in out.read_text()
    for axis in ("roll", "pitch", "yaw", "drag", "thrust"):
        assert (tmp_path / "fig" / f"identify_{axis}.png").stat().st_size > 10_000


# ------------------------------------------------------------------ bad logs
def _hover_flight(neo):
    return logsynth.fly_steps(neo, Plant(neo), Sensors(neo, seed=1), sched=[(12.0, 0, 0, 0, 0)])


def _truncated_ulog(path, src):
    data = src.read_bytes()
    path.write_bytes(data[:150])          # inside the definitions section
    return path


@pytest.mark.parametrize("make,words", [
    (lambda d, L, n: (d / "e.ulg").write_bytes(b"") and None or d / "e.ulg", ["empty file"]),
    (lambda d, L, n: (d / "e.csv").write_text("") and None or d / "e.csv", ["empty CSV"]),
    (lambda d, L, n: (d / "e.bag").write_bytes(b"") and None or d / "e.bag", ["empty file"]),
    (lambda d, L, n: _truncated_ulog(d / "t.ulg", L["ulog"]), ["t.ulg", "no logged data"]),
    (lambda d, L, n: (d / "h.csv").write_text(L["csv"].read_text().splitlines()[1] + "\n")
     and None or d / "h.csv", ["no data rows"]),
    (lambda d, L, n: (d / "c.csv").write_text(L["csv"].read_text().replace(",vz", ",vzz", 1))
     and None or d / "c.csv", ["no column(s) vz"]),
    (lambda d, L, n: (d / "x.ulg").write_bytes(b"not a ulog at all, really not") and None
     or d / "x.ulg", ["not a readable ULog"]),
    (lambda d, L, n: logsynth.write_ulog(d / "m.ulg", _hover_flight(n),
                                         topics=["vehicle_attitude", "vehicle_local_position"]),
     ["no topic 'vehicle_attitude_setpoint'", "vehicle_attitude"]),
    (lambda d, L, n: logsynth.write_bag(d / "two", _hover_flight(n), n.plant.mass,
                                        extra_odom_topic="/other/odometry"),
     ["several nav_msgs/msg/Odometry topics", "--odom-topic"]),
    (lambda d, L, n: logsynth.write_ulog(d / "hover.ulg", _hover_flight(n)),
     ["no roll excitation", "fly roll steps"]),
    (lambda d, L, n: d / "missing.ulg", ["no such file"]),
])
def test_bad_logs_one_line_exit_2(make, words, logs, neo, tmp_path):
    path = make(tmp_path, logs, neo)
    with pytest.raises(LogError) as e:
        identify_log(read_log(path), neo.model.g, mass=neo.plant.mass)
    for w in words:
        assert w in str(e.value), str(e.value)
    r = _cli("--log", str(path), "--no-figures", cwd=tmp_path)
    lines = r.stderr.strip().splitlines()
    assert r.returncode == 2 and len(lines) == 1 and words[0] in lines[0], r.stderr


def test_bag_thrust_needs_a_mass(logs, neo):
    with pytest.raises(LogError, match="thrust is in N: give the vehicle mass"):
        identify_log(read_log(logs["ros2"]), neo.model.g)


def test_bag_topic_options(logs, neo):
    log = read_log(logs["ros2"], cmd_topic="/neo/command/roll_pitch_yawrate_thrust",
                   odom_topic="/neo/odometry")
    assert len(log.t_cmd) == len(log.t_state) == 5000
    with pytest.raises(LogError, match=r"no topic '/odom' \(--odom-topic\)"):
        read_log(logs["ros2"], odom_topic="/odom")
