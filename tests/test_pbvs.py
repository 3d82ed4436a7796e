import numpy as np
import pytest

from tavn_gen.pbvs import interpolate
from tavn_gen.trajectory import Trajectory

X0 = np.array([8, -12, 14, 0, 0, 1.918, 0, 0, 0], float)
XG = np.array([6, 2, 9.4, 0, 0, 1.57, 0, 0, 0], float)


def test_interpolation_nodes():
    tr = interpolate(X0, XG, 6.6, 55)
    assert tr.N == 55 and tr.t_f == 6.6 and tr.x.shape == (56, 9) and tr.u.shape == (55, 4)
    assert np.allclose(np.diff(tr.t), 6.6 / 55, atol=1e-14)
    assert np.array_equal(tr.x[0, :6], X0[:6]) and np.array_equal(tr.x[-1], XG)
    for k in (0, 17, 55):
        assert np.allclose(tr.x[k, :3], X0[:3] + k / 55 * (XG[:3] - X0[:3]), atol=1e-12)
        assert tr.x[k, 5] == pytest.approx(1.918 + k / 55 * (1.57 - 1.918), abs=1e-12)
    assert np.all(tr.x[:, 3:5] == 0)
    assert np.allclose(tr.x[:55, 6:], (XG[:3] - X0[:3]) / 6.6, atol=1e-14)
    assert np.all(tr.x[55, 6:] == 0)
    assert np.allclose(tr.u, [0, 0, (1.57 - 1.918) / 6.6, 9.81], atol=1e-14)
    # the constant velocity integrates exactly to the goal
    assert np.allclose(X0[:3] + tr.x[0, 6:] * 6.6, XG[:3], atol=1e-12)


def test_yaw_short_way():
    x0 = X0.copy()
    x0[5] = 3.0
    xg = XG.copy()
    xg[5] = -3.0  # 2π − 6 ≈ 0.283 rad counter-clockwise, not 6 rad clockwise
    tr = interpolate(x0, xg, 5.0, 10)
    assert tr.x[-1, 5] == pytest.approx(2 * np.pi - 3.0, abs=1e-12)
    assert np.all(np.diff(tr.x[:, 5]) > 0)
    assert tr.u[0, 2] == pytest.approx((2 * np.pi - 6.0) / 5.0, abs=1e-12)


def test_sample():
    tr = interpolate(X0, XG, 5.1, 55)
    # at a node: exactly the node
    x, u = tr.sample(tr.t[10])
    assert np.allclose(x, tr.x[10], atol=1e-12) and np.allclose(u, tr.u[10])
    # mid-interval: average of neighbouring nodes
    tm = 0.5 * (tr.t[20] + tr.t[21])
    x, _ = tr.sample(tm)
    assert np.allclose(x, 0.5 * (tr.x[20] + tr.x[21]), atol=1e-12)
    # after t_f: final node and hover; before 0: first node
    x, u = tr.sample(7.0)
    assert np.array_equal(x, tr.x[-1]) and np.array_equal(u, [0, 0, 0, 9.81])
    x, u = tr.sample(-1.0)
    assert np.array_equal(x, tr.x[0]) and np.array_equal(u, tr.u[0])
    # vectorised
    tq = np.array([0.0, 1.0, 5.1, 6.0])
    xs, us = tr.sample(tq)
    assert xs.shape == (4, 9) and us.shape == (4, 4)
    assert np.allclose(xs[1], tr.sample(1.0)[0]) and np.array_equal(us[2], [0, 0, 0, 9.81])


def test_sample_u_modes():
    t = np.array([0.0, 1.0, 2.0, 3.0])
    x = np.zeros((4, 9))
    u = np.array([[0, 0, 0, 9.0], [0, 0, 0, 10.0], [0, 0, 0, 12.0]])
    tr = Trajectory(t, x, u)
    assert tr.sample(1.5)[1][3] == 10.0
    assert tr.sample(0.999)[1][3] == 9.0
    assert tr.sample(1.5, u_interp="linear")[1][3] == pytest.approx(11.0)
    assert tr.sample(2.5, u_interp="linear")[1][3] == 12.0
    assert tr.sample(3.0)[1][3] == pytest.approx(9.81)
    with pytest.raises(ValueError, match="u_interp"):
        tr.sample(1.0, u_interp="cubic")


def test_bad_inputs():
    with pytest.raises(ValueError, match="t_f"):
        interpolate(X0, XG, 0.0, 55)
    with pytest.raises(ValueError, match="t_f"):
        interpolate(X0, XG, float("nan"), 55)
    with pytest.raises(ValueError, match="N"):
        interpolate(X0, XG, 5.0, 0)
    bad = XG.copy()
    bad[2] = np.inf
    with pytest.raises(ValueError, match="x_goal"):
        interpolate(X0, bad, 5.0, 10)
    with pytest.raises(ValueError, match="x0"):
        interpolate(X0[:8], XG, 5.0, 10)
    with pytest.raises(ValueError, match="Trajectory.u"):
        Trajectory(np.linspace(0, 1, 3), np.zeros((3, 9)), np.zeros((3, 4)))
    with pytest.raises(ValueError, match="increasing"):
        Trajectory(np.array([0.0, 1.0, 1.0]), np.zeros((3, 9)), np.zeros((2, 4)))


def test_round_trip_dict():
    tr = interpolate(X0, XG, 7.5, 55)
    tr2 = Trajectory.from_dict(tr.to_dict())
    assert np.array_equal(tr2.x, tr.x) and np.array_equal(tr2.u, tr.u)
    assert np.array_equal(tr2.t, tr.t)
