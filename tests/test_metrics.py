"""Metrics on a hand-made flight whose numbers are worked out by hand (closed form)."""
import math

import numpy as np
import pytest

from tavn_gen.camera import Camera
from tavn_gen.goal import goal_pose, goal_state
from tavn_gen.metrics import (MetricsError, compute_metrics, mean_over_trials, pixel_error_series,
                              target_pixels)

TAG = np.array([5.948112675780602, 5.908813041766038, 7.971919426697325])
FX = 448.1


@pytest.fixture
def hover(cfg):
    """Goal hover 4 m in front of the tag (on the optical axis) and the camera axes in the world."""
    cam = Camera.from_config(cfg)
    p, yaw = goal_pose(cam, TAG, -1.571592653589793, [0, 0, 4])
    xg = goal_state(p, yaw)
    R_IC, _ = cam.camera_pose(xg)
    return xg, R_IC


def test_hand_made_flight(cfg, hover):
    xg, R_IC = hover
    cx_w, cy_w = R_IC[:, 0], R_IC[:, 1]     # camera x (right) and y (down) in the world

    def shifted(d):
        x = xg.copy()
        x[:3] += d
        return x

    behind = xg.copy()
    behind[5] += math.pi
    final = xg.copy()
    final[:3] += [0.06, 0.08, 0.0]
    final[5] += 2 * math.pi - 0.05              # yaw error must be wrapped: 0.05 rad
    X = np.array([
        shifted(0.5 * cx_w), shifted(0.5 * cx_w), shifted(0.5 * cx_w),   # target at x = −0.5 m
        shifted(0.4 * cy_w), shifted(0.4 * cy_w),                        # target at y = −0.4 m
        xg,                                                              # on p_i
        behind,                                                          # behind the camera
        shifted(4.0 * cx_w),                                             # u = 376 − 448.1 < 0
        xg,
        shifted(1.0 * cx_w),                                             # after t_f: excluded
        final,
    ])
    t = 0.1 * np.arange(11)
    t_f = 0.8                                                            # window: ticks 0..8
    U = np.zeros((11, 4))
    U[:, 3] = [9, 11, 9, 11, 9, 11, 9, 11, 9, 20, 20]
    U[:, 0] = 0.1
    U[:, 1] = [0.2, -0.2] * 5 + [0.2]
    U[[0, 4, 8], 2] = 0.3
    U[9:, :3] = 0.4                                                      # after t_f: excluded
    statuses = np.zeros(11, int)
    statuses[[2, 10]] = [1, 2]
    solve_us = np.arange(1.0, 12.0)

    m = compute_metrics(cfg, t, X, U, TAG, t_f, xg, statuses=statuses, solve_us=solve_us)

    ex, ey = FX * 0.5 / 4, FX * 0.4 / 4          # 56.0125 px, 44.81 px
    # in-front window ticks: 0-5, 7, 8 (tick 6 is behind the camera)
    assert m["avg_px"] == pytest.approx((3 * ex + 2 * ey + 0 + FX + 0) / 8, rel=1e-9)
    assert m["max_px"] == pytest.approx(FX, rel=1e-9)
    assert m["avg_px_x"] == pytest.approx((3 * ex + FX) / 8, rel=1e-9)
    assert m["avg_px_y"] == pytest.approx(2 * ey / 8, rel=1e-9)
    assert m["n_window"] == 9 and m["n_behind"] == 1 and m["n_out_of_image"] == 1
    assert m["in_view_frac"] == pytest.approx(7 / 9)
    assert m["rms_thrust"] == pytest.approx(math.sqrt((5 * 81 + 4 * 121) / 9), rel=1e-12)
    assert m["rms_roll_deg"] == pytest.approx(math.degrees(0.1), rel=1e-12)
    assert m["rms_pitch_deg"] == pytest.approx(math.degrees(0.2), rel=1e-12)
    assert m["rms_yawrate"] == pytest.approx(0.3 / math.sqrt(3), rel=1e-12)
    assert m["final_pos_err"] == pytest.approx(0.1, rel=1e-9)
    assert m["final_yaw_err"] == pytest.approx(0.05, rel=1e-9)
    assert m["tracker_failures"] == 2
    assert m["step_us_median"] == 6.0
    assert m["step_us_p99"] == pytest.approx(10.9)

    e = pixel_error_series(cfg, X, TAG)
    assert e[0] == pytest.approx([-ex, 0.0], abs=1e-9)
    assert e[3] == pytest.approx([0.0, -ey], abs=1e-9)
    assert np.all(np.isnan(e[6]))
    cam = Camera.from_config(cfg)
    pix, front, inimg = target_pixels(cfg, X, TAG)
    for k in range(11):   # the vectorised projection agrees with Camera.project / in_image
        assert inimg[k] == cam.in_image(X[k], TAG)
        if front[k]:
            assert pix[k] == pytest.approx(cam.project(X[k], TAG), abs=1e-9)


def test_mean_over_trials_and_errors(cfg, hover):
    xg, _ = hover
    per = [{"avg_px": 1.0, "max_px": 4.0}, {"avg_px": 3.0, "max_px": float("nan")}]
    m = mean_over_trials(per, fields=("avg_px", "max_px"))
    assert m == {"avg_px": 2.0, "max_px": 4.0}
    X = np.tile(xg, (3, 1))
    with pytest.raises(MetricsError, match="u_cmd"):
        compute_metrics(cfg, [0, 0.1, 0.2], X, np.zeros((2, 4)), TAG, 1.0, xg)
    with pytest.raises(MetricsError, match="window"):
        compute_metrics(cfg, [2.0, 2.1, 2.2], X, np.zeros((3, 4)), TAG, 1.0, xg)
