"""System identification: the estimator recovers known parameters from the controller
model itself; on the plant the fits are good and match the plant's physics."""
import math

import numpy as np
import pytest
import yaml

from tavn_gen.cli import main
from tavn_gen.config import default_dict, from_dict
from tavn_gen.identify import (ModelPlant, first_order_response, identify,
                               replace_model_block, replace_yaw_rate_block, simulate_velocity,
                               with_model)
from tavn_gen.plant import Plant, Sensors

TRUE = dict(tau_roll=0.2, k_roll=0.9, tau_pitch=0.3, k_pitch=0.85, drag_kd=0.03)
QUICK = dict(step_angles_deg=(10.0, -10.0), step_hold=2.0, step_release=1.5,
             drag_flights=(("pitch", 10.0), ("roll", -10.0)), drag_duration=4.0)


@pytest.fixture(scope="module")
def model_cfg(cfg):
    return with_model(cfg, **TRUE)


def test_first_order_response_is_exact():
    """The discrete response equals the closed form y0 e^{-t/τ} + k u (1 − e^{-t/τ})."""
    h, tau, k = 0.01, 0.25, 0.8
    u = np.full(100, 0.2)
    y = first_order_response(tau, k, u, 0.05, h)
    t = np.arange(101) * h
    assert np.allclose(y, 0.05 * np.exp(-t / tau) + k * 0.2 * (1 - np.exp(-t / tau)),
                       rtol=0, atol=1e-14)


def test_velocity_model_matches_reference(cfg):
    """simulate_velocity integrates the same v̇ as tavn_gen.reference.dynamics (k = 1 and
    the command equal to the attitude keep roll and pitch constant in the reference)."""
    from tavn_gen import reference
    c = with_model(cfg, drag_kd=0.05, k_roll=1.0, k_pitch=1.0)
    x = np.array([0, 0, 0, 0.1, -0.15, 0.7, 2.0, -1.0, 0.5])
    u = np.array([0.1, -0.15, 0.0, 11.0])
    n, h = 50, 0.01
    xs = [x]
    for _ in range(n):
        xs.append(reference.rk4(c, xs[-1], u, np.zeros(3), h, 4))
    att = np.tile(x[3:6], (n, 1))
    v = simulate_velocity(0.05, x[6:9], att, np.full(n, 11.0), cfg.model.g, h)
    assert np.abs(v - np.array(xs)[:, 6:9]).max() < 1e-9


def _loop_poles(cfg, axis):
    """Closed-loop poles of the linearised attitude loop (PID on a double integrator
    through the motor lag): τ_m s⁴ + s³ + kd s² + kp s + ki = 0."""
    a = cfg.plant.attitude
    kp, kd, ki = (a.kp_roll, a.kd_roll, a.ki_roll) if axis == 3 else (a.kp_pitch, a.kd_pitch, a.ki_pitch)
    return np.roots([cfg.plant.motor_tau, 1.0, kd, kp, ki])


def test_estimator_recovers_known_model_noise_free(cfg, model_cfg):
    r = identify(cfg, plant=ModelPlant(model_cfg), **QUICK)
    v = r.model_values()
    for k in ("tau_roll", "k_roll", "tau_pitch", "k_pitch"):
        assert v[k] == pytest.approx(TRUE[k], rel=1e-6), k      # RK4 vs exact response
    # K_D: the tick attitude is the mean of its end samples (exact once level/steady)
    assert v["drag_kd"] == pytest.approx(TRUE["drag_kd"], rel=1e-4)
    assert min(r.roll.r2, r.pitch.r2, r.drag.r2) > 1 - 1e-9


def test_estimator_recovers_known_model_with_noise(cfg, model_cfg):
    """Configured sensor noise: attitude parameters within 5 standard errors (white
    measurement noise, so the Gauss-Newton s.e. holds), each s.e. < 0.5%; K_D within
    1% (attitude noise drives the velocity model and adds a random walk of
    ~3e-3 m/s against a ~1 m/s drag deficit over a flight)."""
    r = identify(cfg, plant=ModelPlant(model_cfg), sensors=Sensors(cfg, seed=0), **QUICK)
    for fit, axis in ((r.roll, "roll"), (r.pitch, "pitch")):
        for name, val, se in (("tau", fit.tau, fit.tau_se), ("k", fit.k, fit.k_se)):
            true = TRUE[f"{name}_{axis}"]
            assert se < 0.005 * true
            assert abs(val - true) < 5 * se, (name, axis, val, true, se)
        # residual RMS ≈ the attitude noise std
        assert fit.rms == pytest.approx(cfg.sensors.attitude_std, rel=0.1)
    assert r.drag.kd == pytest.approx(TRUE["drag_kd"], rel=0.01)
    assert r.drag.rms == pytest.approx(cfg.sensors.velocity_std, rel=0.1)


def test_identify_real_plant(cfg):
    """On the plant: good first-order fits (R² > 0.98), unit DC gain from the integral
    action, τ ≈ the loop's dominant delay Σ 1/|p| over its poles except the slow
    integrator pole (which nearly cancels with its zero), and K_D = c_d/(k_f Ω) at the
    flights' rotor speeds (T within ±3% of g → Ω within ±1.5% of hover)."""
    r = identify(cfg, **QUICK)
    plant = Plant(cfg)
    for fit, axis in ((r.roll, 3), (r.pitch, 4)):
        assert fit.r2 > 0.98
        assert fit.k == pytest.approx(1.0, abs=0.05)
        eig = _loop_poles(cfg, axis)
        fast = eig[np.abs(eig) > 0.5]
        delay = float(np.sum(1.0 / -fast).real)
        assert fit.tau == pytest.approx(delay, rel=0.05)
    kd_hover = cfg.plant.rotor_drag / (cfg.plant.k_f * plant.hover_speed)
    assert r.drag.r2 > 0.98
    assert r.drag.kd == pytest.approx(kd_hover, rel=0.015)


def test_yaw_rate_response_identified(cfg, model_cfg):
    """The yaw-rate steps: on the controller model itself (ψ̇ = ψ̇_cmd) gain 1 and no lag; on
    the plant the first order of its yaw loop, ṙ = kp(r_ref − r) − d·r with the rotor-drag
    damping d = Σ Ω_h c_d ρ_i² / J_z (every hub at ρ_i, hover speed Ω_h): gain kp/(kp + d)
    within 1 %, lag 1/(kp + d) plus the motor lag within 1 %."""
    r = identify(cfg, plant=ModelPlant(model_cfg), **QUICK, yaw_rates=(0.3, -0.6))
    # (the fit bounds the lag below by 1 ms: at that bound the gain absorbs ~2e-4)
    assert r.yaw.gain == pytest.approx(1.0, abs=5e-4) and r.yaw.lag < 2e-3
    r = identify(cfg, **QUICK)
    pc, plant = cfg.plant, Plant(cfg)
    rho2 = cfg.plant.arm_length ** 2
    d = len(pc.rotor_angles_deg) * plant.hover_speed * pc.rotor_drag * rho2 / pc.inertia[2]
    kp = pc.attitude.kp_yaw_rate
    assert r.yaw.gain == pytest.approx(kp / (kp + d), rel=0.01)
    assert r.yaw.lag == pytest.approx(1.0 / (kp + d) + pc.motor_tau, rel=0.01)
    assert r.yaw.r2 > 0.9999
    v = r.yaw_rate_values()
    assert v == {"gain": r.yaw.gain, "tau": r.yaw.lag}
    # the shipped config's compensator holds these values (4 digits)
    assert cfg.onboard.yaw_rate.gain == pytest.approx(v["gain"], rel=1e-3)
    assert cfg.onboard.yaw_rate.tau == pytest.approx(v["tau"], rel=1e-3)
    with pytest.raises(ValueError, match="yaw_rates"):
        identify(cfg, **QUICK, yaw_rates=(5.0,))


def test_replace_model_block_keeps_everything_else():
    text = ("# head comment\nname: neo  # inline\n\n# model comment\nmodel:\n"
            "  tau_roll: 0.257   # kept\n  k_roll: 0.75\n  tau_pitch: 0.259\n"
            "  k_pitch: 0.78\n  drag_kd: 0.01\n  g: 9.81\n\n# next\nlimits:\n  tau_roll: 5\n")
    out = replace_model_block(text, dict(tau_roll=0.36551, k_roll=1.0, drag_kd=1e-5))
    assert out == text.replace("tau_roll: 0.257 ", "tau_roll: 0.3655 ") \
        .replace("k_roll: 0.75", "k_roll: 1.0").replace("drag_kd: 0.01", "drag_kd: 1.0e-05")
    assert yaml.safe_load(out)["model"]["drag_kd"] == 1e-5
    with pytest.raises(ValueError, match="no key"):
        replace_model_block(text, dict(tau_yaw=1.0))
    with pytest.raises(ValueError, match="model"):
        replace_model_block("name: x\n", dict(tau_roll=1.0))


def test_replace_yaw_rate_block_keeps_everything_else():
    text = ("model:\n  tau_roll: 0.3\nonboard:\n  state_timeout: 0.1\n  # the yaw loop\n"
            "  yaw_rate:\n    gain: 0.5   # from identify\n    tau: 0.4\n    tau_closed: 0.2\n"
            "  replan_hz: 0.0\ntracker:\n  gain: 3\n")
    out = replace_yaw_rate_block(text, {"gain": 0.68561, "tau": 0.69694})
    assert out == text.replace("gain: 0.5 ", "gain: 0.6856 ").replace("tau: 0.4", "tau: 0.6969")
    assert replace_yaw_rate_block("model:\n  tau_roll: 0.3\nonboard:\n  replan_hz: 0.0\n",
                                  {"gain": 1.0, "tau": 1.0}) is None
    assert replace_yaw_rate_block("model:\n  tau_roll: 0.3\n", {"gain": 1.0, "tau": 1.0}) is None


def test_shipped_config_is_identified(cfg):
    """neo.yaml's model: section holds this plant's identified values (4 digits)."""
    r = identify(cfg, step_angles_deg=(5.0, 10.0, 15.0, -5.0, -10.0, -15.0))
    for k, v in r.model_values().items():
        assert getattr(cfg.model, k) == pytest.approx(v, rel=1e-3), k


def test_cli_identify(tmp_path, capsys):
    out_file = tmp_path / "id.yaml"
    assert main(["identify", "--write", str(out_file)]) == 0
    cap = capsys.readouterr()
    for word in ("tau_roll", "k_roll", "tau_pitch", "k_pitch", "drag_kd", "R²", "mav_control_rw",
                 "yaw rate (onboard.yaw_rate"):
        assert word in cap.out
    assert "identify:" in cap.err               # progress goes to stderr
    new = yaml.safe_load(out_file.read_text())
    old = default_dict()
    assert {k: v for k, v in new.items() if k != "model"} == \
        {k: v for k, v in old.items() if k != "model"}
    c = from_dict(new)
    assert 0.2 < c.model.tau_roll < 0.5 and 0.015 < c.model.drag_kd < 0.035
    assert math.isfinite(c.model.k_pitch)
