"""The onboard core's yaw-rate response compensator (``onboard.yaw_rate``), against
independent NumPy references: the vehicle's first-order yaw-rate response simulated in
NumPy (exact and by fine RK4) under the C compensator's commands follows the tracker's
command with exactly ``tau_closed``; the clipped command, the observer's error poles, bad
parameters and bad inputs (status codes, finite commands in the limits); the config field's
validation (exit 2 naming the field); the generated header; and, on the reference plant,
the yaw rate that the compensated command gives against the ideal first order."""
import math
import subprocess
import sys

import numpy as np
import pytest

from tavn_gen import binding, codegen
from tavn_gen.binding import Onboard, YawRateCompensator
from tavn_gen.config import ConfigError, default_dict, from_dict, load_config
from tavn_gen.plant import Plant

pytestmark = pytest.mark.compiler

K, TAU, TAU_C, DT = 0.683, 0.683, 0.2, 0.01
U_MAX = 1.5


def _plant_step(r, u, k=K, tau=TAU, dt=DT):
    """Exact first-order response over dt to a held u (NumPy reference)."""
    a = math.exp(-dt / tau)
    return a * r + (1.0 - a) * k * u


def _rk4_step(r, u, k=K, tau=TAU, dt=DT, n=50):
    """The same by RK4 with n substeps (independent of the exponential)."""
    f = lambda x: (k * u - x) / tau   # noqa: E731
    h = dt / n
    for _ in range(n):
        k1 = f(r)
        k2 = f(r + 0.5 * h * k1)
        k3 = f(r + 0.5 * h * k2)
        k4 = f(r + h * k3)
        r += h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return r


def test_closed_loop_is_first_order_with_tau_closed(neo_build, rng):
    """Random smooth tracker commands within what the vehicle reaches without clipping:
    the NumPy-simulated rate under the sent commands equals the first order with
    tau_closed driven by the tracker's command (1e-12 exact, 1e-9 by RK4), and the C
    model's rate equals the simulated one."""
    c = YawRateCompensator(neo_build, K, TAU, TAU_C, 0.0, DT, -U_MAX, U_MAX)
    assert c.init_status == 0
    n = 600
    u_track = 0.15 * np.sin(np.arange(n) * DT * 1.3) + 0.05 * rng.standard_normal(n).cumsum() / 10
    r_exact = r_rk4 = r_ideal = 0.0
    worst = worst_rk4 = worst_model = 0.0
    b = math.exp(-DT / TAU_C)
    for k in range(n):
        st, us = c.command(u_track[k])
        assert st == 0 and -U_MAX <= us <= U_MAX
        r_exact = _plant_step(r_exact, us)
        r_rk4 = _rk4_step(r_rk4, us)
        r_ideal = b * r_ideal + (1.0 - b) * u_track[k]
        worst = max(worst, abs(r_exact - r_ideal))
        worst_rk4 = max(worst_rk4, abs(r_rk4 - r_ideal))
        worst_model = max(worst_model, abs(c.state()["r_hat"] - r_exact))
    assert worst <= 1e-12 and worst_rk4 <= 1e-9 and worst_model <= 1e-12
    # a step: 63.2 % of it after tau_closed (20 ticks), as a first order with tau_closed
    c = YawRateCompensator(neo_build, K, TAU, TAU_C, 0.0, DT, -U_MAX, U_MAX)
    r = 0.0
    for k in range(20):
        st, us = c.command(0.1)
        r = _rk4_step(r, us)
    assert abs(r - 0.1 * (1.0 - math.exp(-1.0))) <= 1e-9


def test_clipped_command_and_the_model_follows_what_was_sent(neo_build):
    """A step beyond reach: the command is clipped to u_max with status SATURATED, the
    model's rate stays the NumPy response to the clipped commands, and the rate settles at
    gain·u_max (what the vehicle reaches), the command at u_max."""
    c = YawRateCompensator(neo_build, K, TAU, TAU_C, 0.0, DT, -U_MAX, U_MAX)
    r, sat = 0.0, 0
    for k in range(800):
        st, us = c.command(1.4)
        assert math.isfinite(us) and -U_MAX <= us <= U_MAX
        sat += st == binding.ONBOARD_YAW_RATE_SATURATED
        assert st in (0, binding.ONBOARD_YAW_RATE_SATURATED)
        r = _plant_step(r, us)
        assert abs(c.state()["r_hat"] - r) <= 1e-12
    assert sat == 800 and us == U_MAX
    assert abs(r - K * U_MAX) <= 1e-4
    s = c.state()
    assert s["n_saturated"] == 800 and s["n_commands"] == 800
    # a step the vehicle reaches: clipped at first (the boost), then unclipped
    c = YawRateCompensator(neo_build, K, TAU, TAU_C, 0.0, DT, -U_MAX, U_MAX)
    sts = [c.command(0.8)[0] for _ in range(400)]
    assert sts[0] == binding.ONBOARD_YAW_RATE_SATURATED and sts[-1] == 0
    assert abs(c.state()["r_hat"] - 0.8) <= 1e-6


def test_observer_error_poles(neo_build):
    """bandwidth w > 0: with the vehicle's rate unknown to the model (0.4 rad/s at the
    start, model 0), the estimation error (yaw, rate) of the C observer is M^k e0 with M
    the NumPy error matrix (I - L C) A, whose eigenvalues are both exp(-w dt)."""
    w = 8.0
    c = YawRateCompensator(neo_build, K, TAU, TAU_C, w, DT, -U_MAX, U_MAX)
    assert c.init_status == 0
    a = math.exp(-DT / TAU)
    A = np.array([[1.0, TAU * (1.0 - a)], [0.0, a]])
    s = c.state()
    L = np.array([[s["L1"]], [s["L2"]]])
    M = (np.eye(2) - L @ np.array([[1.0, 0.0]])) @ A
    ev = np.linalg.eigvals(M)
    assert np.abs(ev - math.exp(-w * DT)).max() <= 1e-6
    psi, r = 0.3, 0.4
    st, us = c.command(0.2, psi, True)           # the first measurement sets the yaw
    errs = []
    for k in range(300):
        psi, r = psi + K * us * DT + (r - K * us) * TAU * (1.0 - a), _plant_step(r, us)
        st, us = c.command(0.2, psi, True)
        s = c.state()
        # after the correction at this measurement and the advance: the error of the
        # prediction for the next tick, against the NumPy vehicle advanced likewise
        psi_n = psi + K * us * DT + (r - K * us) * TAU * (1.0 - a)
        errs.append([s["psi_hat"] - psi_n, s["r_hat"] - _plant_step(r, us)])
    errs = np.array(errs)
    for k in range(1, 200):
        np.testing.assert_allclose(errs[k], A @ (np.eye(2) - L @ np.array([[1.0, 0.0]])) @ errs[k - 1],
                                   atol=1e-12)
    assert abs(errs[0, 1]) > 0.1 and np.abs(errs[-1]).max() < 1e-6
    # and the rate then follows the command with tau_closed: at rest on 0.2 rad/s
    assert abs(r - 0.2) < 1e-4


def test_observer_takes_the_wrapped_yaw(neo_build):
    """The measured yaw is wrapped to (-pi, pi], the model's yaw is not: a vehicle turning
    through +-pi gives the same commands and estimates whether the yaw it reports is
    wrapped or not (the correction uses the wrapped difference)."""
    a = math.exp(-DT / TAU)
    out = []
    for wrapped in (False, True):
        c = YawRateCompensator(neo_build, K, TAU, TAU_C, 8.0, DT, -U_MAX, U_MAX)
        psi, r, sent = 2.9, 0.0, []
        st, us = c.command(1.0, psi, True)
        for _ in range(400):                    # ~0.7 rad/s: through pi at ~0.4 s
            psi, r = psi + K * us * DT + (r - K * us) * TAU * (1.0 - a), _plant_step(r, us)
            meas = math.remainder(psi, 2.0 * math.pi) if wrapped else psi
            st, us = c.command(1.0, meas, True)
            sent.append((us, c.state()["r_hat"]))
        out.append(np.array(sent))
    assert psi > math.pi + 1.0                  # it did turn through pi
    np.testing.assert_allclose(out[1], out[0], rtol=0, atol=1e-9)


@pytest.mark.parametrize("bad", [
    dict(gain=0.0), dict(gain=float("nan")), dict(tau=-1.0), dict(tau=float("inf")),
    dict(tau_closed=0.0), dict(dt=0.0), dict(bandwidth=-1.0), dict(bandwidth=float("nan")),
    dict(u_min=0.1), dict(u_max=-0.1), dict(u_max=float("nan")), dict(gain=2e3)])
def test_bad_parameters_refused(neo_build, bad):
    p = dict(gain=K, tau=TAU, tau_closed=TAU_C, bandwidth=0.0, dt=DT, u_min=-U_MAX, u_max=U_MAX)
    p.update(bad)
    c = YawRateCompensator(neo_build, **p)
    assert c.init_status == binding.ERR_ARGUMENT
    st, us = c.command(0.1)                       # not initialised: refused, finite command
    assert st == binding.ERR_NOT_INITIALIZED and us == 0.0


def test_bad_inputs_give_a_status_and_a_finite_command(neo_build):
    """A bad tracker command: its status, and the command that holds the model's present
    rate; a bad measured yaw: its status, no correction, the normal command; NULLs."""
    c = YawRateCompensator(neo_build, K, TAU, TAU_C, 0.0, DT, -U_MAX, U_MAX)
    m = YawRateCompensator(neo_build, K, TAU, TAU_C, 5.0, DT, -U_MAX, U_MAX)
    for _ in range(50):
        c.command(0.5)
        m.command(0.5, 0.0, True)
    for bad, want in ((float("nan"), binding.ERR_NONFINITE_INPUT),
                      (float("inf"), binding.ERR_NONFINITE_INPUT),
                      (-float("inf"), binding.ERR_NONFINITE_INPUT),
                      (2e6, binding.ERR_INPUT_RANGE)):
        r_hat = c.state()["r_hat"]
        st, us = c.command(bad)
        assert st == want and us == r_hat / K and -U_MAX <= us <= U_MAX
        s = m.state()
        st, us = m.command(0.5, bad, True)
        expect = min(U_MAX, max(-U_MAX, (s["r_hat"] + s["boost"] * (0.5 - s["r_hat"])) / K))
        assert st == want and us == expect
        assert all(math.isfinite(v) for v in c.state().values())
        assert all(math.isfinite(v) for v in m.state().values())
    import ctypes
    f = c._cmd
    assert f(None, 0.1, 0.0, 0, binding._ptr(np.zeros(1))) == binding.ERR_NULL
    assert f(ctypes.byref(c.c), 0.1, 0.0, 0, None) == binding.ERR_NULL
    assert c._init(None, K, TAU, TAU_C, 0.0, DT, -U_MAX, U_MAX) == binding.ERR_NULL


def _without_yaw_rate() -> dict:
    """The default config without its onboard.yaw_rate block (the paper's command)."""
    d = default_dict()
    d["onboard"].pop("yaw_rate", None)
    return d


def test_config_validation_and_generated_header(tmp_path):
    d = _without_yaw_rate()
    base_hash = from_dict(d).hash()
    d["onboard"]["yaw_rate"] = None                # null = absent: same config, same hash
    assert from_dict(d).hash() == base_hash and from_dict(d).onboard.yaw_rate is None
    for bad, words in (({"gain": 0.0, "tau": 0.7}, ["onboard.yaw_rate.gain", "(0, 10]"]),
                       ({"gain": 0.7}, ["onboard.yaw_rate.tau", "missing"]),
                       ({"gain": 0.7, "tau": 0.7, "tau_closed": 11.0},
                        ["onboard.yaw_rate.tau_closed", "(0, 10]"]),
                       ({"gain": 0.7, "tau": 0.7, "bandwidth": -1.0},
                        ["onboard.yaw_rate.bandwidth", "[0, 1000]"]),
                       ({"gain": 0.7, "tau": 0.7, "lag": 1.0}, ["onboard.yaw_rate.lag", "unknown"])):
        d["onboard"]["yaw_rate"] = bad
        with pytest.raises(ConfigError) as e:
            from_dict(d)
        for w in words:
            assert w in str(e.value)
    # the CLI: exit 2, one line naming the field and the range
    import yaml
    d["onboard"]["yaw_rate"] = {"gain": 0.7, "tau": -0.1}
    f = tmp_path / "bad.yaml"
    f.write_text(yaml.safe_dump(d))
    r = subprocess.run([sys.executable, "-m", "tavn_gen.cli", "config", "show", "--config", str(f)],
                       capture_output=True, text=True)
    assert r.returncode == 2
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "onboard.yaw_rate.tau" in lines[0] and "(0, 10]" in lines[0]
    # generated: the defines only with the block, every other generated byte unchanged
    plain = codegen.render(from_dict(_without_yaw_rate()))
    d["onboard"]["yaw_rate"] = {"gain": 0.683, "tau": 0.69, "tau_closed": 0.2, "bandwidth": 3.0}
    on = codegen.render(from_dict(d))
    h = on["tavn_onboard_params.h"]
    for name, v in (("GAIN", "0.683"), ("TAU", "0.69"), ("TAU_CLOSED", "0.2"), ("BANDWIDTH", "3.0")):
        assert f"#define TAVN_ONBOARD_YAW_RATE_{name} {v}\n" in h
    assert "YAW_RATE" not in plain["tavn_onboard_params.h"]
    h0, h1 = from_dict(_without_yaw_rate()).codegen_hash(), from_dict(d).codegen_hash()
    differ = sorted(n for n in plain if plain[n].replace(h0, h1) != on[n].replace(h0, h1))
    assert differ == ["tavn_manifest.json", "tavn_onboard_params.h"], differ   # + the hash


@pytest.fixture(scope="module")
def plain_build(tmp_path_factory):
    """The default config without the compensator, built."""
    cfg = from_dict(_without_yaw_rate())
    out = tmp_path_factory.mktemp("plainyaw")
    codegen.generate(cfg, out)
    codegen.compile_library(out, make_args=(
        "CFLAGS=-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror",))
    return cfg, out


def test_shipped_config_compensates(cfg):
    """neo.yaml ships the compensator with the plant's identified response."""
    y = cfg.onboard.yaw_rate
    assert y is not None and y.gain == 0.6856 and y.tau == 0.6969 and y.tau_closed == 0.2


def test_core_compensates_the_tracker_command_every_tick(cfg, plain_build, neo_build):
    """Through the core (the shipped config): the command sent on the yaw-rate axis is the
    compensator's for the tracker's (the uncompensated core's command on the same inputs),
    the model advanced with what was sent; the safe command (no state) advances it with 0;
    a core built without onboard.yaw_rate has none."""
    _, out = plain_build
    onb, plain = Onboard(neo_build), Onboard(out)
    y = cfg.onboard.yaw_rate
    assert plain.yaw_rate() is None
    s = onb.yaw_rate()
    assert s is not None and s["gain"] == y.gain and s["tau"] == y.tau
    assert s["tau_closed"] == y.tau_closed and s["r_hat"] == 0.0
    st, u = onb.tick(0.0)                          # no state: the safe command, model with 0
    assert st == binding.ONBOARD_NO_STATE and u[2] == 0.0
    assert onb.yaw_rate()["n_commands"] == 0
    ref = YawRateCompensator(neo_build, y.gain, y.tau, y.tau_closed, 0.0, cfg.observer.dt,
                             cfg.u_min[2], cfg.u_max[2])
    ref.command(0.0)                               # the same model advanced with the safe 0
    ref.c.n_commands = 0
    ref.c.n_saturated = 0
    x = np.zeros(9)
    x[2], x[5] = 5.0, 0.0
    biggest = 0.0
    for k in range(1, 80):
        t = 0.01 * k
        x_k = x.copy()
        x_k[5] = 0.3 * min(t, 0.4)                 # the hold's yaw away from the estimate
        for o in (onb, plain):
            o.set_state(t, x_k)
        st_p, u_p = plain.tick(t)
        st_c, u_c = onb.tick(t)
        assert st_p == st_c
        np.testing.assert_array_equal(u_c[[0, 1, 3]], u_p[[0, 1, 3]])
        st_r, u_r = ref.command(u_p[2])
        assert u_c[2] == u_r and cfg.u_min[2] <= u_c[2] <= cfg.u_max[2]
        s = onb.yaw_rate()
        assert s["u_track"] == u_p[2] and s["u_sent"] == u_c[2] and s["r_hat"] == ref.state()["r_hat"]
        biggest = max(biggest, abs(u_p[2]))
    assert s["n_commands"] == 79 and biggest > 0.05


def test_reference_plant_yaw_rate_follows_the_command(neo_build):
    """On the reference plant (hover, yaw-rate steps of 0.3 rad/s through the compensator
    with the gain and lag the plant identifies to), the plant's yaw rate follows the ideal
    first order with tau_closed to within 0.01 rad/s RMS; the raw command reaches only
    gain·u (about 0.68 of it), 1.5 s later still 0.1 rad/s short."""
    cfg = load_config("neo")
    y = cfg.onboard.yaw_rate
    out = {}
    for comp in (True, False):
        plant = Plant(cfg)
        plant.reset([0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0])
        c = YawRateCompensator(neo_build, y.gain, y.tau, y.tau_closed, 0.0, DT, cfg.u_min[2],
                               cfg.u_max[2])
        psi = [0.0]
        want, r_ideal, b = [], 0.0, math.exp(-DT / y.tau_closed)
        for k in range(250):
            u = 0.3 if k < 150 else -0.1
            us = c.command(u)[1] if comp else u
            x = plant.state()
            T = (cfg.model.g + 1.0 * (5.0 - x[2]) - 2.0 * x[8]) / max(math.cos(x[3]) * math.cos(x[4]), 0.5)
            plant.step([0.0, 0.0, us, T], DT)
            psi.append(psi[-1] + math.remainder(plant.state()[5] - x[5], 2 * math.pi))
            r_ideal = b * r_ideal + (1.0 - b) * u
            want.append(r_ideal)
        rate = np.diff(psi) / DT                    # mean rate over each tick
        # the ideal rate at the tick ends against the mean over the tick: half a tick apart
        ideal_mid = 0.5 * (np.array(want) + np.concatenate([[0.0], want[:-1]]))
        out[comp] = (rate, ideal_mid)
    rate, ideal = out[True]
    assert np.sqrt(np.mean((rate - ideal) ** 2)) < 0.01
    raw, _ = out[False]
    assert abs(raw[149] - 0.3) > 0.09 and abs(rate[149] - 0.3) < 0.005
