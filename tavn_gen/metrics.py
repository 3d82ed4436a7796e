"""Flight metrics of docs/design.md §6 (the numbers the paper's tables are made of).

Definitions (all over the control ticks of one flight, true state, true target):

* the target: a fixed 3-vector, or (moving targets) an (M, 3) array with the true tag
  centre at each of the M ticks; the pixel error of tick k uses the target at tick k.

* window: the ticks with 0 ≤ t ≤ t_f (+1e-9 s); the hover after t_f is excluded.
* pixel error of a tick: e = π(K, T_CB, T_BI(x_true), P_target) − p_i (p_i =
  ``cfg.planner.pixel_target`` unless given), defined when the target is in front of the
  camera (optical-frame depth > 1e-6 m), whether or not it falls inside the image.
* ``avg_px`` / ``max_px``: mean / maximum of ‖e‖₂ over the window ticks with the target
  in front; ``avg_px_x`` / ``avg_px_y``: mean |e_x| / |e_y| over the same ticks.
  Ticks with the target behind the camera are excluded from these statistics (the
  projection is meaningless there); they are counted in ``n_behind`` and as not in view.
* ``in_view_frac``: share of all window ticks with the target in front and inside the
  image (0 ≤ u < width, 0 ≤ v < height).
* ``rms_thrust`` (m/s²), ``rms_roll_deg``, ``rms_pitch_deg`` (deg), ``rms_yawrate``
  (rad/s): root mean square of the commanded u over all window ticks.
* ``final_pos_err`` (m) / ``final_yaw_err`` (rad, wrapped): at the last tick of the flight,
  against the goal the vehicle was sent to (the detected goal; with online re-planning
  the last estimate of the goal).  ``final_pos_err_true``: the same against the true
  goal at the last tick (for a moving target: the true moving goal then).
* ``tracker_failures``: ticks of the whole flight whose tracker status is a failure
  (nonzero unless a ``is_failure`` predicate says otherwise);
  ``step_us_median`` / ``step_us_p99``: tracker call times (µs) over the whole flight.
"""
from __future__ import annotations

import math

import numpy as np

from .config import Config
from .rotations import wrap_angle

RESULT_FIELDS = ("avg_px", "max_px", "avg_px_x", "avg_px_y", "rms_thrust", "rms_roll_deg",
                 "rms_pitch_deg", "rms_yawrate", "in_view_frac", "final_pos_err",
                 "final_yaw_err", "tracker_failures", "step_us_median", "step_us_p99")
EXTRA_FIELDS = ("n_ticks", "n_window", "n_behind", "n_out_of_image", "final_pos_err_true")
WINDOW_EPS = 1e-9


class MetricsError(ValueError):
    """Flight-record arrays of the wrong shape or content."""


def rotations_zyx(att: np.ndarray) -> np.ndarray:
    """(M, 3, 3) body-to-world rotations Rz(ψ) Ry(θ) Rx(φ) of (M, 3) Euler angles."""
    r, p, y = att[:, 0], att[:, 1], att[:, 2]
    cr, sr, cp, sp, cy, sy = np.cos(r), np.sin(r), np.cos(p), np.sin(p), np.cos(y), np.sin(y)
    R = np.empty((att.shape[0], 3, 3))
    R[:, 0, 0] = cy * cp
    R[:, 0, 1] = cy * sp * sr - sy * cr
    R[:, 0, 2] = cy * sp * cr + sy * sr
    R[:, 1, 0] = sy * cp
    R[:, 1, 1] = sy * sp * sr + cy * cr
    R[:, 1, 2] = sy * sp * cr - cy * sr
    R[:, 2, 0] = -sp
    R[:, 2, 1] = cp * sr
    R[:, 2, 2] = cp * cr
    return R


def _targets(target_world, M: int) -> np.ndarray:
    """A fixed (3,) target broadcast to (1, 3), or a per-tick (M, 3) array checked."""
    P = np.asarray(target_world, float)
    if P.shape == (3,):
        return P[None, :]
    if P.shape != (M, 3):
        raise MetricsError(f"target_world: expected 3 numbers or a per-tick ({M}, 3) array, "
                           f"got shape {P.shape}")
    if not np.all(np.isfinite(P)):
        raise MetricsError("target_world: must be finite")
    return P


def target_pixels(cfg: Config, x: np.ndarray, target_world) -> tuple[np.ndarray, np.ndarray,
                                                                        np.ndarray]:
    """(pixels (M, 2), in_front (M,), in_image (M,)) of the target seen from states x (M, 9).

    ``target_world``: a fixed tag centre (3,) or one per state (M, 3) (a moving target).
    Pixels of targets behind the camera are NaN.
    """
    x = np.atleast_2d(np.asarray(x, float))
    c = cfg.camera
    R = rotations_zyx(x[:, 3:6])
    d = _targets(target_world, x.shape[0]) - x[:, 0:3]
    body = np.einsum("mji,mj->mi", R, d) - np.asarray(c.p_cb, float)
    pc = body @ np.asarray(c.R_bc, float)          # R_bcᵀ applied to each row
    in_front = pc[:, 2] > 1e-6
    pix = np.full((x.shape[0], 2), np.nan)
    z = pc[in_front, 2]
    pix[in_front, 0] = c.fx * pc[in_front, 0] / z + c.cx
    pix[in_front, 1] = c.fy * pc[in_front, 1] / z + c.cy
    with np.errstate(invalid="ignore"):
        in_image = in_front & (pix[:, 0] >= 0) & (pix[:, 0] < c.width) & (pix[:, 1] >= 0) \
            & (pix[:, 1] < c.height)
    return pix, in_front, in_image


def _rms(a) -> float:
    a = np.asarray(a, float)
    return float(np.sqrt(np.mean(a * a))) if a.size else math.nan


def compute_metrics(cfg: Config, t, x_true, u_cmd, target_world, t_f: float, x_goal,
                    statuses=None, solve_us=None, p_i=None, is_failure=None,
                    x_goal_true=None) -> dict:
    """All metrics of one flight (see the module docstring); returns a plain dict.

    ``t`` (M,), ``x_true`` (M, 9), ``u_cmd`` (M, 4) at the control ticks; ``statuses``
    (M,) tracker status codes; ``solve_us`` (M,) tracker call times (µs);
    ``target_world`` the fixed true tag centre (3,) or the true centre per tick (M, 3).
    """
    t = np.asarray(t, float)
    x = np.asarray(x_true, float)
    u = np.asarray(u_cmd, float)
    M = t.shape[0] if t.ndim == 1 else -1
    if t.ndim != 1 or M < 1:
        raise MetricsError(f"t: expected a non-empty 1-D array, got shape {t.shape}")
    if x.shape != (M, 9):
        raise MetricsError(f"x_true: expected shape ({M}, 9), got {x.shape}")
    if u.shape != (M, 4):
        raise MetricsError(f"u_cmd: expected shape ({M}, 4), got {u.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(x)) and np.all(np.isfinite(u))):
        raise MetricsError("t, x_true, u_cmd: must be finite")
    if not (math.isfinite(t_f) and t_f > 0):
        raise MetricsError(f"t_f = {t_f!r}: must be finite and > 0")
    pi = np.asarray(cfg.planner.pixel_target if p_i is None else p_i, float)
    win = (t >= -WINDOW_EPS) & (t <= t_f + WINDOW_EPS)
    n_win = int(win.sum())
    if n_win == 0:
        raise MetricsError(f"no tick in the window [0, t_f = {t_f}]")
    P = _targets(target_world, M)
    fixed = np.asarray(target_world).shape == (3,)
    pix, front, inimg = target_pixels(cfg, x[win], P[0] if fixed else P[win])
    e = pix[front] - pi
    en = np.linalg.norm(e, axis=1)
    xg = np.asarray(x_goal, float)
    out = {
        "avg_px": float(en.mean()) if en.size else math.nan,
        "max_px": float(en.max()) if en.size else math.nan,
        "avg_px_x": float(np.abs(e[:, 0]).mean()) if en.size else math.nan,
        "avg_px_y": float(np.abs(e[:, 1]).mean()) if en.size else math.nan,
        "rms_thrust": _rms(u[win, 3]),
        "rms_roll_deg": math.degrees(_rms(u[win, 0])),
        "rms_pitch_deg": math.degrees(_rms(u[win, 1])),
        "rms_yawrate": _rms(u[win, 2]),
        "in_view_frac": float(inimg.sum() / n_win),
        "final_pos_err": float(np.linalg.norm(x[-1, 0:3] - xg[0:3])),
        "final_yaw_err": float(abs(wrap_angle(x[-1, 5] - xg[5]))),
        "n_ticks": M,
        "n_window": n_win,
        "n_behind": int((~front).sum()),
        "n_out_of_image": int((front & ~inimg).sum()),
        "final_pos_err_true": (float(np.linalg.norm(x[-1, 0:3] - np.asarray(x_goal_true, float)[:3]))
                               if x_goal_true is not None else math.nan),
    }
    if statuses is not None:
        st = np.asarray(statuses)
        if st.shape != (M,):
            raise MetricsError(f"statuses: expected shape ({M},), got {st.shape}")
        bad = np.array([is_failure(s) for s in st], bool) if is_failure else st != 0
        out["tracker_failures"] = int(bad.sum())
    else:
        out["tracker_failures"] = 0
    if solve_us is not None and len(solve_us):
        s = np.asarray(solve_us, float)
        out["step_us_median"] = float(np.median(s))
        out["step_us_p99"] = float(np.percentile(s, 99))
    else:
        out["step_us_median"] = out["step_us_p99"] = math.nan
    return out


def pixel_error_series(cfg: Config, x_true, target_world, p_i=None) -> np.ndarray:
    """(M, 2) pixel error e = π − p_i per tick (NaN where the target is behind the camera);
    ``target_world`` fixed (3,) or per tick (M, 3)."""
    pix, _, _ = target_pixels(cfg, x_true, target_world)
    return pix - np.asarray(cfg.planner.pixel_target if p_i is None else p_i, float)


def mean_over_trials(per_trial: list[dict], fields=RESULT_FIELDS + EXTRA_FIELDS) -> dict:
    """Field-wise mean over trials (NaN-aware: a NaN trial value is skipped)."""
    out = {}
    for f in fields:
        vals = np.array([float(r[f]) for r in per_trial if f in r], float)
        ok = vals[np.isfinite(vals)]
        out[f] = float(ok.mean()) if ok.size else math.nan
    return out
