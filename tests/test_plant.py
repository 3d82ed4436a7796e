"""Reference plant: equilibria, the attitude loop against its linearisation, rotor
saturation, rotor drag in wind, external forces, reaction-torque signs, sensors."""
import math

import numpy as np
import pytest
from scipy.linalg import expm

from tavn_gen.plant import Plant, PlantDiverged, Sensors, allocation_matrix


@pytest.fixture
def plant(cfg):
    return Plant(cfg)


def test_reset_state_roundtrip(plant):
    x = [1.0, -2.0, 3.0, 0.1, -0.2, 2.5, 0.3, 0.4, -0.5]
    plant.reset(x, t=4.0)
    assert np.allclose(plant.state(), x, atol=1e-14)
    assert plant.t == 4.0
    assert np.array_equal(plant.body_rates, np.zeros(3))
    assert np.allclose(plant.rotor_speeds, plant.hover_speed, rtol=0, atol=0)
    assert np.array_equal(plant.integrators, np.zeros(2))


def test_hover_speed_is_exact(cfg, plant):
    pc = cfg.plant
    assert 6 * pc.k_f * plant.hover_speed ** 2 == pytest.approx(pc.mass * cfg.model.g, rel=1e-14)


@pytest.mark.parametrize("x0", [[0.0] * 9, [1.0, 2.0, 3.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0]])
def test_hover_holds_position(cfg, plant, x0):
    """T = g from the rest hover state is an exact equilibrium: no drift over 10 s."""
    plant.reset(x0)
    for _ in range(1000):
        plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.01)
    assert plant.t == pytest.approx(10.0, abs=1e-12)
    x = plant.state()
    assert np.linalg.norm(x[:3] - np.array(x0[:3])) < 0.01
    assert np.linalg.norm(x[6:]) < 1e-6
    assert np.allclose(plant.rotor_speeds, plant.hover_speed, rtol=1e-12)
    assert np.abs(plant.integrators).max() < 1e-12
    assert np.abs(plant.acceleration()).max() < 1e-9


def _loop_linearisation(cfg, axis):
    """Linear model of the roll (pitch) loop around hover: double integrator driven by
    the PID through the first-order motor lag (thrust deviations share the motor pole).
    State [φ, φ̇, torque/J, ∫e], input φ_ref."""
    a = cfg.plant.attitude
    kp, kd, ki = (a.kp_roll, a.kd_roll, a.ki_roll) if axis == 3 else (a.kp_pitch, a.kd_pitch, a.ki_pitch)
    tm = cfg.plant.motor_tau
    A = np.array([[0.0, 1.0, 0.0, 0.0],
                  [0.0, 0.0, 1.0, 0.0],
                  [-kp / tm, -kd / tm, -1.0 / tm, ki / tm],
                  [-1.0, 0.0, 0.0, 0.0]])
    B = np.array([0.0, 0.0, kp / tm, 1.0])
    return A, B


def _linear_step(A, B, t):
    """φ(t)/φ_ref of the linear loop for a unit step from rest: C A⁻¹(e^{At} − I) B."""
    Ainv_B = np.linalg.solve(A, B)
    return np.array([(expm(A * ti) @ Ainv_B - Ainv_B)[0] for ti in t])


@pytest.mark.parametrize("axis", [3, 4], ids=["roll", "pitch"])
def test_attitude_step_matches_loop_structure(cfg, plant, axis):
    """A 10° step settles as the linearised PID + motor loop predicts.

    With the integrator the steady state is the reference itself; the slow pole of
    the integrator (≈ −ki/kp) sits next to the zero of (kp s + ki), which leaves a
    ≈1% overshoot that decays over tens of seconds.  The plant differs from the
    linearisation only by the 1 kHz zero-order hold and the Ω² thrust law, both
    well under 0.5% of the step.
    """
    step = math.radians(10.0)
    u = [0.0, 0.0, 0.0, cfg.model.g / math.cos(step)]
    u[axis - 3] = step
    plant.reset([0.0] * 9)
    t = np.arange(1, 1001) * 0.01
    y = []
    for _ in t:
        plant.step(u, 0.01)
        y.append(plant.state()[axis])
    y = np.array(y) / step
    A, B = _loop_linearisation(cfg, axis)
    eig = np.linalg.eigvals(A)
    assert np.all(eig.real < 0)
    lin = _linear_step(A, B, t)
    assert np.abs(y - lin).max() < 0.005
    # steady state: the reference (integral action) plus the decaying slow mode
    slow = eig[np.argmin(np.abs(eig))].real
    assert -0.05 < slow < 0
    assert -np.linalg.solve(A, B)[0] == pytest.approx(1.0, abs=1e-12)   # DC gain 1
    assert abs(y[-1] - lin[-1]) < 1e-4
    assert 1.0 < y[-1] < 1.01        # above the reference by the decaying slow mode
    # overshoot bounded by the linear loop's (the slow pole/zero pair's residue)
    assert y.max() - 1.0 < lin.max() - 1.0 + 0.001
    assert y.max() - 1.0 < 0.012
    # settling into ±2% at the linear loop's settling time (within one sample)
    def settle(z):
        out = np.nonzero(np.abs(z - 1.0) > 0.02)[0]
        return t[out[-1] + 1]
    assert abs(settle(y) - settle(lin)) <= 0.0100001
    assert settle(y) < 1.3           # roll 1.16 s, pitch 1.00 s for the NEO gains
    # the other axes stay level
    other = 4 if axis == 3 else 3
    assert abs(plant.state()[other]) < 1e-6


def test_saturation_caps_thrust(cfg, plant):
    pc = cfg.plant
    bound = 6 * pc.k_f * pc.omega_max ** 2 / pc.mass - cfg.model.g
    plant.reset([0.0] * 9)
    acc = []
    for _ in range(100):
        plant.step([0.0, 0.0, 0.0, 30.0], 0.005)
        acc.append(plant.acceleration()[2])
        assert plant.rotor_speeds.max() <= pc.omega_max
    assert max(acc) <= bound + 1e-9
    assert acc[-1] == pytest.approx(bound, rel=1e-9)       # all six at Ω_max after 0.5 s
    assert np.allclose(plant.rotor_speeds, pc.omega_max, rtol=1e-12)


def test_wind_pushes_downwind(cfg, plant):
    """Level hover in a 5 m/s wind along +x: rotor drag 6·Ω·c_d·|v_rel| drags the
    vehicle downwind; the velocity approaches the wind with τ = m/(6 c_d Ω_h)."""
    pc = cfg.plant
    wind = (5.0, 0.0, 0.0)
    plant.reset([0.0] * 9)
    plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.001, wind=wind)
    drag0 = 6 * plant.hover_speed * pc.rotor_drag * 5.0
    assert pc.mass * plant.acceleration()[0] == pytest.approx(drag0, rel=1e-9)
    plant.step([0.0, 0.0, 0.0, cfg.model.g], 2.999, wind=wind)
    x = plant.state()
    assert x[6] > 0 and x[0] > 0
    tau = pc.mass / (6 * pc.rotor_drag * plant.hover_speed)
    assert x[6] == pytest.approx(5.0 * (1 - math.exp(-3.0 / tau)), rel=1e-3)
    # drag now acts on the remaining relative speed, with the current rotor speeds
    drag = plant.rotor_speeds.sum() * pc.rotor_drag * (5.0 - x[6])
    assert pc.mass * plant.acceleration()[0] == pytest.approx(drag, rel=1e-3)
    assert abs(x[1]) < 1e-9 and abs(x[2]) < 1e-6 and np.abs(x[3:6]).max() < 1e-9


def test_external_force(cfg, plant):
    """1 N along +y: a_y = 1/m at the first step, then less the rotor drag of the
    velocity it builds up (6·Ω_h·c_d·v_y/m)."""
    pc = cfg.plant
    plant.reset([0.0] * 9)
    plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.001, force=(0.0, 1.0, 0.0))
    assert plant.acceleration()[1] == pytest.approx(1.0 / pc.mass, rel=1e-12)
    for _ in range(5):
        vy = plant.state()[7]
        assert vy > 0
        plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.001, force=(0.0, 1.0, 0.0))
        a = plant.acceleration()
        drag = 6 * plant.hover_speed * pc.rotor_drag * vy / pc.mass
        assert a[1] == pytest.approx(1.0 / pc.mass - drag, rel=1e-6)
        assert abs(a[0]) < 1e-12 and abs(a[2]) < 1e-12


def test_yaw_rate_reaction_torque(cfg, plant):
    """+ψ̇ command: the body yaws ccw because the cw rotors (dir −1) speed up, whose
    reaction torque is +z.  Steady state of ṙ = kp(r_ref − r) − c_d ρ² ΣΩ r / Jz
    (rotor drag of the hubs' tangential velocity damps the yaw)."""
    pc = cfg.plant
    plant.reset([0.0] * 9)
    plant.step([0.0, 0.0, 0.5, cfg.model.g], 0.1)
    d = np.array(pc.rotor_directions)
    w = plant.rotor_speeds
    assert np.all(w[d < 0] > plant.hover_speed) and np.all(w[d > 0] < plant.hover_speed)
    assert allocation_matrix(cfg)[3] @ (pc.k_f * w ** 2) > 0
    plant.step([0.0, 0.0, 0.5, cfg.model.g], 9.9)
    kp = pc.attitude.kp_yaw_rate
    damping = pc.rotor_drag * pc.arm_length ** 2 * plant.rotor_speeds.sum() / pc.inertia[2]
    r_ss = 0.5 * kp / (kp + damping)
    assert plant.body_rates[2] == pytest.approx(r_ss, rel=1e-3)
    assert np.abs(plant.body_rates[:2]).max() < 1e-9


def test_yaw_wraps(cfg, plant):
    plant.reset([0.0, 0.0, 0.0, 0.0, 0.0, 3.1, 0.0, 0.0, 0.0])
    ys = []
    for _ in range(200):
        plant.step([0.0, 0.0, 1.0, cfg.model.g], 0.01)
        ys.append(plant.state()[5])
    ys = np.array(ys)
    assert np.all((ys > -math.pi) & (ys <= math.pi))
    assert ys.min() < -2.5           # crossed +π into the negative side


def test_duration_rounds_to_steps(cfg, plant):
    plant.reset([0.0] * 9)
    plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.01)
    assert plant.t == pytest.approx(0.010, abs=1e-15)
    plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.0104)
    assert plant.t == pytest.approx(0.020, abs=1e-15)
    plant.step([0.0, 0.0, 0.0, cfg.model.g], 0.0)
    assert plant.t == pytest.approx(0.020, abs=1e-15)


@pytest.mark.parametrize("kwargs,word", [
    (dict(u_cmd=[0, 0, 0, float("nan")], duration=0.01), "u_cmd"),
    (dict(u_cmd=[0, 0, 0], duration=0.01), "u_cmd"),
    (dict(u_cmd=[0, 0, 0, 9.81], duration=-0.01), "duration"),
    (dict(u_cmd=[0, 0, 0, 9.81], duration=float("inf")), "duration"),
    (dict(u_cmd=[0, 0, 0, 9.81], duration=0.01, wind=(0, float("inf"), 0)), "wind"),
    (dict(u_cmd=[0, 0, 0, 9.81], duration=0.01, force=(0, 0, float("nan"))), "force"),
    (dict(u_cmd=[0, 0, 0, 9.81], duration=0.01, force=(0, 0)), "force"),
])
def test_bad_inputs(plant, kwargs, word):
    with pytest.raises(ValueError, match=word):
        plant.step(**kwargs)


def test_bad_reset(plant):
    with pytest.raises(ValueError, match="x9"):
        plant.reset([0.0] * 8)
    with pytest.raises(ValueError, match="x9"):
        plant.reset([0.0] * 8 + [float("nan")])
    with pytest.raises(ValueError, match="pitch"):
        plant.reset([0.0, 0.0, 0.0, 0.0, math.pi / 2, 0.0, 0.0, 0.0, 0.0])


def test_divergence_is_reported(plant):
    plant.reset([0.0] * 9)
    with pytest.raises(PlantDiverged, match="non-finite"):
        plant.step([0.0, 0.0, 0.0, 9.81], 0.01, force=(1e308, 0.0, 0.0))


def test_sensors_deterministic(cfg):
    x = [1.0, 2.0, 3.0, 0.1, 0.2, 3.14, 0.0, 0.0, 0.0]
    a = [Sensors(cfg, seed=7).measure(x) for _ in range(2)]
    assert np.array_equal(a[0], a[1])
    assert not np.array_equal(a[0], Sensors(cfg, seed=8).measure(x))
    s = Sensors(cfg, seed=1, scale=0.0)
    assert np.array_equal(s.measure(x), np.array(x))


def test_sensors_statistics(cfg):
    """Sample mean and std per channel within 5 standard errors of the configured std
    (std of a sample std ≈ σ/√(2(n−1)), of a sample mean σ/√n)."""
    n = 20000
    scale = 2.0
    s = Sensors(cfg, seed=3, scale=scale)
    x = np.array([1.0, 2.0, 3.0, 0.1, -0.2, 0.5, 1.0, -1.0, 0.5])
    e = np.array([s.measure(x) for _ in range(n)]) - x
    c = cfg.sensors
    sig = scale * np.array([c.position_std] * 3 + [c.attitude_std] * 3 + [c.velocity_std] * 3)
    assert np.all(np.abs(e.std(axis=0, ddof=1) / sig - 1) < 5 / math.sqrt(2 * (n - 1)))
    assert np.all(np.abs(e.mean(axis=0)) < 5 * sig / math.sqrt(n))


def test_sensors_wrap_yaw(cfg):
    s = Sensors(cfg, seed=0, scale=100.0)
    ys = np.array([s.measure([0, 0, 0, 0, 0, math.pi, 0, 0, 0])[5] for _ in range(200)])
    assert np.all((ys > -math.pi) & (ys <= math.pi)) and ys.min() < 0


def test_sensors_bad_inputs(cfg):
    with pytest.raises(ValueError, match="scale"):
        Sensors(cfg, scale=-1.0)
    with pytest.raises(ValueError, match="x9"):
        Sensors(cfg).measure([0.0] * 9 + [1.0])
