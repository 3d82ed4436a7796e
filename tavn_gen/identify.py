"""System identification of the controller model (paper eq. 2) from plant flights.

The controller model lumps the low-level attitude loop into first-order responses
``φ̇ = (k_φ·φ_cmd − φ)/τ_φ`` (same for pitch) and the rotor drag into
``v̇ = R(T·e3 − T·K_drag·Rᵀ·v) + g`` with ``K_drag = diag(K_D, K_D, 0)``
(:func:`tavn_gen.reference.dynamics`).  As the paper did with RotorS, we fly the
reference plant and fit those parameters:

* attitude: roll and pitch steps from hover (hold the step, then release back to
  level) with an altitude hold; output-error least squares of the exact discrete
  first-order response (commands are held per control tick) on the measured angle;
* drag: constant-attitude flights from hover with an altitude hold; output-error
  least squares of the model's velocity, driven by the measured attitude and the
  commanded thrust (the model is integrated exactly over each tick, see
  :func:`simulate_velocity`), on the measured velocity.

Anything with the :class:`tavn_gen.plant.Plant` flight API (``reset``, ``step``,
``state``) can be identified; :class:`ModelPlant` is the controller model itself,
used to prove the estimator recovers known parameters.

From a flight log (:func:`identify_log`, logs read by :mod:`tavn_gen.logs`): the same
attitude and drag fits on the excited windows the log contains (found by
:func:`excited_windows`), plus the thrust map from the thrust command to the measured
mass-normalised thrust (:func:`fit_thrust_map`) and the yaw-rate response, which the
model leaves out (ψ̇ = ψ̇_cmd; :func:`fit_yaw_rate`).
"""
from __future__ import annotations

import math
import re
import sys
from dataclasses import dataclass

import numpy as np
from scipy.optimize import least_squares
from scipy.signal import lfilter

from . import reference
from .config import Config
from .plant import Plant, Sensors

__all__ = ["MAV_CONTROL_RW", "AttitudeFit", "DragFit", "Identification", "ModelPlant",
           "identify", "fit_first_order", "fit_drag", "simulate_velocity",
           "replace_model_block", "IdentificationError", "identify_log", "LogIdentification",
           "ThrustMapFit", "YawRateFit", "excited_windows", "fit_thrust_map", "fit_yaw_rate"]

#: mav_control_rw ``nonlinear_mpc_neo11.yaml`` values (docs/design.md §2), for comparison.
MAV_CONTROL_RW = {"tau_roll": 0.257, "k_roll": 0.75, "tau_pitch": 0.259, "k_pitch": 0.78,
                  "drag_kd": 0.01}

#: Altitude hold used during the experiments: T = (g + KZ·(z0 − z) − KVZ·v_z)/(cosφ cosθ).
KZ, KVZ = 1.0, 2.0


class IdentificationError(RuntimeError):
    """An experiment or fit failed (diverged, did not converge, or ill-posed)."""


# ------------------------------------------------------------------ model plant
class ModelPlant:
    """The controller model (NumPy reference, RK4) behind the :class:`Plant` API.

    ``force`` (N, world) enters as f_ext = force/mass; the model has no wind input.
    """

    def __init__(self, cfg: Config, rk4_step: float = 0.005):
        self.cfg = cfg
        self.mass = cfg.plant.mass
        self.rk4_step = float(rk4_step)
        self.reset([0.0] * 9)

    def reset(self, x9, t: float = 0.0) -> None:
        x = np.asarray(x9, float)
        if x.shape != (9,) or not np.all(np.isfinite(x)):
            raise ValueError(f"x9: expected 9 finite numbers, got {x9!r}")
        self._x = x.copy()
        self.t = float(t)

    def step(self, u_cmd, duration: float, wind=(0.0, 0.0, 0.0), force=(0.0, 0.0, 0.0)) -> None:
        u = np.asarray(u_cmd, float)
        if u.shape != (4,) or not np.all(np.isfinite(u)):
            raise ValueError(f"u_cmd: expected 4 finite numbers, got {u_cmd!r}")
        if not (math.isfinite(duration) and duration >= 0.0):
            raise ValueError(f"duration: must be finite and >= 0, got {duration!r}")
        if np.any(np.asarray(wind, float) != 0.0):
            raise ValueError(f"wind = {wind!r}: the controller model has no wind input")
        f_ext = np.asarray(force, float) / self.mass
        if duration > 0.0:
            sub = max(1, int(round(duration / self.rk4_step)))
            self._x = reference.rk4(self.cfg, self._x, u, f_ext, duration, sub)
            self.t += duration

    def state(self) -> np.ndarray:
        x = self._x.copy()
        x[5] = math.remainder(x[5], 2 * math.pi)
        return x


# ------------------------------------------------------------------ fits
@dataclass(frozen=True)
class AttitudeFit:
    """First-order fit of one attitude axis; ``*_se`` are standard errors."""
    axis: str
    tau: float
    k: float
    tau_se: float
    k_se: float
    rms: float          # rad
    r2: float
    n_experiments: int
    n_samples: int


@dataclass(frozen=True)
class DragFit:
    """K_D fit.  ``r2`` is the share of the drag-induced velocity deficit (the velocity
    a drag-free model would reach minus the measured one) explained by the model;
    ``r2_velocity`` the ordinary R² of the velocity."""
    kd: float
    kd_se: float
    rms: float          # m/s
    r2: float
    r2_velocity: float
    n_experiments: int
    n_samples: int


@dataclass(frozen=True)
class Identification:
    roll: AttitudeFit
    pitch: AttitudeFit
    drag: DragFit
    notes: tuple = ()
    yaw: "YawRateFit | None" = None   # the yaw-rate response (onboard.yaw_rate), not the model

    def yaw_rate_values(self) -> dict | None:
        """The identified ``onboard.yaw_rate`` gain and tau (None: not flown)."""
        if self.yaw is None:
            return None
        return {"gain": self.yaw.gain, "tau": self.yaw.lag}

    def model_values(self) -> dict:
        """The identified ``model:`` values (g is not identified)."""
        return {"tau_roll": self.roll.tau, "k_roll": self.roll.k,
                "tau_pitch": self.pitch.tau, "k_pitch": self.pitch.k,
                "drag_kd": self.drag.kd}

    def table(self) -> str:
        rows = [("parameter", "identified", "± s.e.", "mav_control_rw", "fit RMS", "R²", "data")]
        for f, name in ((self.roll, "roll"), (self.pitch, "pitch")):
            data = f"{f.n_experiments} steps, {f.n_samples} samples"
            rms = f"{math.degrees(f.rms):.3f} deg"
            rows.append((f"tau_{name} [s]", f"{f.tau:.4f}", f"{f.tau_se:.1e}",
                         f"{MAV_CONTROL_RW['tau_' + name]:g}", rms, f"{f.r2:.5f}", data))
            rows.append((f"k_{name}", f"{f.k:.4f}", f"{f.k_se:.1e}",
                         f"{MAV_CONTROL_RW['k_' + name]:g}", rms, f"{f.r2:.5f}", data))
        d = self.drag
        rows.append(("drag_kd [1/m]", f"{d.kd:.5f}", f"{d.kd_se:.1e}",
                     f"{MAV_CONTROL_RW['drag_kd']:g}", f"{d.rms:.4f} m/s", f"{d.r2:.5f}",
                     f"{d.n_experiments} flights, {d.n_samples} samples"))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        out = "\n".join(lines)
        out += ("\nR²: attitude = of the angle over all steps; drag_kd = share of the drag-"
                f"induced velocity deficit explained (velocity R² {d.r2_velocity:.5f})."
                "\ns.e.: Gauss-Newton standard error for white residuals (a noise figure; "
                "on the plant the residual is model mismatch, not noise).")
        if self.yaw is not None:
            y = self.yaw
            out += (f"\nyaw rate (onboard.yaw_rate, the compensator; not in the model): "
                    f"gain {y.gain:.4f} (s.e. {y.gain_se:.1e}), tau {y.lag:.4f} s (s.e. "
                    f"{y.lag_se:.1e}), R² {y.r2:.5f}, RMS {math.degrees(y.rms):.3f} deg of yaw; "
                    f"the model's ψ̇ = ψ̇_cmd explains R² {y.r2_model:.4f}.")
        for n in self.notes:
            out += "\n" + n
        return out


def _r2(res, y):
    y = np.asarray(y, float)
    ss_tot = float(np.sum((y - y.mean()) ** 2))
    return 1.0 - float(np.sum(np.asarray(res) ** 2)) / ss_tot if ss_tot > 0 else float("nan")


def _se(sol, n_params):
    """Standard errors from the Gauss-Newton covariance s²(JᵀJ)⁻¹."""
    J = sol.jac
    dof = max(1, J.shape[0] - n_params)
    s2 = 2.0 * sol.cost / dof
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        return [float("inf")] * n_params
    return [float(math.sqrt(max(c, 0.0))) for c in np.diag(cov)]


def first_order_response(tau, k, u, y0, h):
    """Samples y[0..n] of φ̇ = (k u − φ)/τ, φ(0) = y0, with u[j] held over tick j."""
    a = math.exp(-h / tau)
    u = np.asarray(u, float)
    forced = lfilter([0.0, k * (1.0 - a)], [1.0, -a], np.append(u, 0.0))
    return forced + y0 * a ** np.arange(len(u) + 1)


def fit_first_order(experiments, h: float, axis: str = "") -> AttitudeFit:
    """Fit (τ, k) to ``experiments`` = [(u (n,), y (n+1,), y0)] by output-error LS."""
    if not experiments:
        raise IdentificationError(f"{axis}: no step experiments to fit")
    # initial guess: linear LS on y[j+1] = a y[j] + b u[j]
    Y = np.concatenate([y[1:] for _, y, _ in experiments])
    X = np.vstack([np.column_stack([y[:-1], u]) for u, y, _ in experiments])
    (a, b), *_ = np.linalg.lstsq(X, Y, rcond=None)
    if not 0.0 < a < 1.0:
        a = math.exp(-h / 0.3)
        b = 1.0 - a
    tau0, k0 = -h / math.log(a), b / (1.0 - a)

    def residuals(p):
        return np.concatenate([first_order_response(p[0], p[1], u, y0, h)[1:] - y[1:]
                               for u, y, y0 in experiments])

    sol = least_squares(residuals, [tau0, k0], bounds=([1e-4, 1e-3], [10.0, 10.0]),
                        x_scale=[0.1, 1.0], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    if not sol.success:
        raise IdentificationError(f"{axis}: first-order fit did not converge ({sol.message})")
    res = sol.fun
    tau_se, k_se = _se(sol, 2)
    return AttitudeFit(axis=axis, tau=float(sol.x[0]), k=float(sol.x[1]), tau_se=tau_se,
                       k_se=k_se, rms=float(np.sqrt(np.mean(res ** 2))), r2=_r2(res, Y),
                       n_experiments=len(experiments), n_samples=int(res.size))


def _thrust_axis(att):
    """Body z axis in the world, n = R e3, for rows of (φ, θ, ψ)."""
    r, p, y = att[:, 0], att[:, 1], att[:, 2]
    return np.column_stack([np.cos(y) * np.sin(p) * np.cos(r) + np.sin(y) * np.sin(r),
                            np.sin(y) * np.sin(p) * np.cos(r) - np.cos(y) * np.sin(r),
                            np.cos(p) * np.cos(r)])


def simulate_velocity(kd, v0, att, T, g, h):
    """Velocity of v̇ = R(T e3 − T K Rᵀ v) + g over ticks of length h.

    ``att`` (n, 3): attitude per tick (held), ``T`` (n,): thrust per tick.  With
    n = R e3 the drag term is −T·K_D·(I − n nᵀ)v, so on each tick the axial part of v
    grows linearly and the normal part relaxes exponentially: integrated exactly.
    """
    nvec = _thrust_axis(np.asarray(att, float))
    T = np.asarray(T, float)
    c = T[:, None] * nvec
    c[:, 2] -= g
    nc = np.einsum("ij,ij->i", nvec, c)
    cperp = c - nvec * nc[:, None]
    beta = kd * T
    e = np.exp(-beta * h)
    gain = np.where(beta > 1e-12, (1.0 - e) / np.where(beta > 1e-12, beta, 1.0), h)
    out = np.empty((len(T) + 1, 3))
    vx, vy, vz = (float(v) for v in v0)
    out[0] = vx, vy, vz
    for j, ((n0, n1, n2), ncj, (c0, c1, c2), ej, gj) in enumerate(
            zip(nvec.tolist(), nc.tolist(), cperp.tolist(), e.tolist(), gain.tolist())):
        nv = n0 * vx + n1 * vy + n2 * vz
        # v⁺ = n(n·v + h n·c) + e·(I − n nᵀ)v + gain·(I − n nᵀ)c
        a = nv + h * ncj
        vx = n0 * a + ej * (vx - n0 * nv) + gj * c0
        vy = n1 * a + ej * (vy - n1 * nv) + gj * c1
        vz = n2 * a + ej * (vz - n2 * nv) + gj * c2
        out[j + 1] = vx, vy, vz
    return out


def _tick_attitude(X):
    """Attitude held over each tick: mean of the measurements at its ends (yaw unwrapped)."""
    att = X[:, 3:6].copy()
    att[:, 2] = np.unwrap(att[:, 2])
    return 0.5 * (att[:-1] + att[1:])


def fit_drag(experiments, g: float, h: float) -> DragFit:
    """Fit K_D to ``experiments`` = [(X (n+1, 9) measured, T (n,), v0 (3,))]."""
    if not experiments:
        raise IdentificationError("drag: no flights to fit")
    prepared = [(_tick_attitude(X), T, v0, X[1:, 6:9]) for X, T, v0 in experiments]

    def residuals(p):
        return np.concatenate([(simulate_velocity(p[0], v0, att, T, g, h)[1:] - V).ravel()
                               for att, T, v0, V in prepared])

    sol = least_squares(residuals, [0.01], bounds=([0.0], [1.0]), x_scale=[0.01],
                        xtol=1e-12, ftol=1e-12, gtol=1e-12)
    if not sol.success:
        raise IdentificationError(f"drag: K_D fit did not converge ({sol.message})")
    res = sol.fun
    V = np.concatenate([V.ravel() for *_, V in prepared])
    nodrag = np.concatenate([(simulate_velocity(0.0, v0, att, T, g, h)[1:]).ravel()
                             for att, T, v0, _ in prepared])
    deficit = nodrag - V
    ss = float(np.sum((deficit - deficit.mean()) ** 2))
    r2 = 1.0 - float(np.sum(res ** 2)) / ss if ss > 0 else float("nan")
    return DragFit(kd=float(sol.x[0]), kd_se=_se(sol, 1)[0],
                   rms=float(np.sqrt(np.mean(res ** 2))), r2=r2, r2_velocity=_r2(res, V),
                   n_experiments=len(experiments), n_samples=int(res.size))


# ------------------------------------------------------------------ experiments
def _fly(plant, cfg, sensors, roll_cmd, pitch_cmd, ticks, h, x0, yaw_rate_cmd=None):
    """Fly ``ticks`` control ticks holding the attitude commands (arrays per tick; the
    yaw-rate command 0 unless given) with the altitude hold; returns measured states
    (ticks+1, 9) and the thrusts (ticks,)."""
    g = cfg.model.g
    plant.reset(x0)
    meas = (lambda x: x) if sensors is None else sensors.measure
    X = np.empty((ticks + 1, 9))
    T = np.empty(ticks)
    X[0] = meas(plant.state())
    z0 = x0[2]
    for j in range(ticks):
        x = X[j]
        tilt = math.cos(x[3]) * math.cos(x[4])
        T[j] = (g + KZ * (z0 - x[2]) - KVZ * x[8]) / max(tilt, 0.5)
        plant.step([roll_cmd[j], pitch_cmd[j],
                    0.0 if yaw_rate_cmd is None else yaw_rate_cmd[j], T[j]], h)
        X[j + 1] = meas(plant.state())
        if not np.all(np.isfinite(X[j + 1])):
            raise IdentificationError("experiment diverged (non-finite state)")
    return X, T


def step_experiments(plant, cfg, axis: str, angles_deg, hold: float, release: float,
                     h: float, sensors=None):
    """Steps of the ``axis`` command to each angle for ``hold`` s, then back to 0 for
    ``release`` s; returns [(u, y, y0)] for :func:`fit_first_order`."""
    col = {"roll": 3, "pitch": 4}[axis]
    n_hold, n_rel = int(round(hold / h)), int(round(release / h))
    out = []
    for a in angles_deg:
        u = np.concatenate([np.full(n_hold, math.radians(a)), np.zeros(n_rel)])
        zero = np.zeros_like(u)
        X, _ = _fly(plant, cfg, sensors, u if axis == "roll" else zero,
                    u if axis == "pitch" else zero, len(u), h, [0.0] * 9)
        out.append((u, X[:, col], 0.0))
    return out


def drag_experiments(plant, cfg, flights, duration: float, h: float, sensors=None):
    """Constant-attitude flights from hover: ``flights`` = [(axis, angle_deg)]."""
    n = int(round(duration / h))
    out = []
    for axis, a in flights:
        cmd = np.full(n, math.radians(a))
        zero = np.zeros(n)
        X, T = _fly(plant, cfg, sensors, cmd if axis == "roll" else zero,
                    cmd if axis == "pitch" else zero, n, h, [0.0] * 9)
        out.append((X, T, np.zeros(3)))
    return out


def yaw_rate_experiments(plant, cfg, rates, hold: float, release: float, h: float,
                         sensors=None, lead: float = 0.5):
    """Yaw-rate command steps from hover: ``lead`` s at 0, ``hold`` s at each rate (rad/s),
    ``release`` s at 0; returns [(u, ψ unwrapped)] for :func:`fit_yaw_rate` (the window
    starts at rest, u[0] = 0, as the fit assumes a steady start)."""
    n_lead, n_hold, n_rel = (int(round(v / h)) for v in (lead, hold, release))
    out = []
    for rate in rates:
        u = np.concatenate([np.zeros(n_lead), np.full(n_hold, float(rate)), np.zeros(n_rel)])
        zero = np.zeros_like(u)
        X, _ = _fly(plant, cfg, sensors, zero, zero, len(u), h, [0.0] * 9, yaw_rate_cmd=u)
        out.append((u, np.unwrap(X[:, 5])))
    return out


DEFAULT_STEPS_DEG = (5.0, 10.0, 15.0, -5.0, -10.0, -15.0)
DEFAULT_YAW_RATES = (0.3, 0.6, -0.3, -0.6)   # rad/s
DEFAULT_DRAG_FLIGHTS = (("pitch", 10.0), ("pitch", -10.0), ("roll", 10.0), ("roll", -10.0))


def identify(cfg: Config, plant=None, sensors: Sensors | None = None, *,
             step_angles_deg=DEFAULT_STEPS_DEG, step_hold: float = 2.0,
             step_release: float = 1.5, drag_flights=DEFAULT_DRAG_FLIGHTS,
             drag_duration: float = 6.0, control_dt: float = 0.01,
             progress=None, yaw_rates=DEFAULT_YAW_RATES, yaw_hold: float = 3.0,
             yaw_release: float = 2.0) -> Identification:
    """Fly the experiments on ``plant`` (default: a new :class:`Plant`) and fit.

    ``sensors``: measurements come through it (default: the true state).
    ``progress``: a callable taking a message (e.g. ``print`` to stderr), or None.
    Fewer/shorter experiments can be chosen for quick checks.
    """
    if not (math.isfinite(control_dt) and control_dt > 0):
        raise ValueError(f"control_dt: must be a positive number of seconds, got {control_dt!r}")
    for name, v in (("step_hold", step_hold), ("step_release", step_release),
                    ("drag_duration", drag_duration)):
        if not (math.isfinite(v) and v >= control_dt):
            raise ValueError(f"{name}: must be >= control_dt = {control_dt}, got {v!r}")
    for a in step_angles_deg:
        if not (math.isfinite(a) and 0 < abs(a) <= 30):
            raise ValueError(f"step_angles_deg: each step must be within 0 < |a| <= 30 deg, got {a!r}")
    plant = Plant(cfg) if plant is None else plant
    say = progress or (lambda msg: None)
    fits = {}
    for axis in ("roll", "pitch"):
        say(f"identify: {len(step_angles_deg)} {axis} steps "
            f"({step_hold:g} s hold + {step_release:g} s release each)")
        exps = step_experiments(plant, cfg, axis, step_angles_deg, step_hold, step_release,
                                control_dt, sensors)
        fits[axis] = fit_first_order(exps, control_dt, axis)
    say(f"identify: {len(drag_flights)} constant-attitude drag flights ({drag_duration:g} s each)")
    dexps = drag_experiments(plant, cfg, drag_flights, drag_duration, control_dt, sensors)
    drag = fit_drag(dexps, cfg.model.g, control_dt)
    yaw = None
    if yaw_rates:
        for a in yaw_rates:
            if not (math.isfinite(a) and 0 < abs(a) <= 3.0):
                raise ValueError(f"yaw_rates: each step must be within 0 < |r| <= 3 rad/s, got {a!r}")
        say(f"identify: {len(yaw_rates)} yaw-rate steps ({yaw_hold:g} s hold + "
            f"{yaw_release:g} s release each)")
        yexps = yaw_rate_experiments(plant, cfg, yaw_rates, yaw_hold, yaw_release, control_dt,
                                     sensors)
        yaw = fit_yaw_rate(yexps, control_dt)
    notes = []
    if isinstance(plant, Plant):
        pc = cfg.plant
        kd_hover = pc.rotor_drag / (pc.k_f * plant.hover_speed)
        notes.append(f"Plant check: at hover the rotor drag is T·K_D·v with K_D = c_d/(k_f·Ω_h) "
                     f"= {kd_hover:.5f} 1/m (it scales as 1/√T away from hover).")
    return Identification(roll=fits["roll"], pitch=fits["pitch"], drag=drag, notes=tuple(notes),
                          yaw=yaw)


# ------------------------------------------------------------------ YAML edit
def _yaml_float(v: float) -> str:
    """4 significant digits, spelled so that YAML reads a float (1.0e-05, not 1e-05)."""
    s = f"{v:.4g}"
    if "e" in s and "." not in s.split("e")[0]:
        m, e = s.split("e")
        s = f"{m}.0e{e}"
    elif "e" not in s and "." not in s:
        s += ".0"
    return s


def replace_model_block(text: str, values: dict) -> str:
    """``text`` with the listed keys of the top-level block-style ``model:`` mapping set
    to ``values``; every other byte (comments included) is kept."""
    import yaml
    lines = text.splitlines(keepends=True)
    start = next((i for i, ln in enumerate(lines) if re.match(r"model:\s*(#.*)?$", ln.rstrip("\r\n"))),
                 None)
    if start is None:
        raise ValueError("config text: no top-level block-style 'model:' mapping found")
    end = start + 1
    while end < len(lines) and (lines[end].strip() == "" or lines[end][0] in " \t#"):
        end += 1
    todo = dict(values)
    for i in range(start + 1, end):
        m = re.match(r"(\s+)([A-Za-z_]\w*)(\s*:\s*)([^#\s][^#]*?)(\s*(#.*)?)(\r?\n)?$", lines[i])
        if m and m.group(2) in todo:
            v = float(todo.pop(m.group(2)))
            if not math.isfinite(v):
                raise ValueError(f"values[{m.group(2)!r}]: must be finite, got {v!r}")
            lines[i] = (m.group(1) + m.group(2) + m.group(3) + _yaml_float(v)
                        + (m.group(5) or "") + (m.group(7) or ""))
    if todo:
        raise ValueError(f"config text: model block has no key(s) {', '.join(sorted(todo))}")
    out = "".join(lines)
    old, new = yaml.safe_load(text), yaml.safe_load(out)
    want = dict(old["model"], **{k: float(_yaml_float(float(v))) for k, v in values.items()})
    if new.get("model") != want or {k: v for k, v in new.items() if k != "model"} != \
            {k: v for k, v in old.items() if k != "model"}:
        raise IdentificationError("config text: editing the model block changed something else")
    return out


def replace_yaw_rate_block(text: str, values: dict) -> str | None:
    """``text`` with ``gain`` and ``tau`` of the block-style ``onboard: yaw_rate:`` mapping
    set to ``values`` (every other byte kept); None when the config has no such block."""
    import yaml
    lines = text.splitlines(keepends=True)
    top = next((i for i, ln in enumerate(lines) if re.match(r"onboard:\s*(#.*)?$", ln.rstrip("\r\n"))),
               None)
    if top is None:
        return None
    i = top + 1
    start = None
    while i < len(lines) and (lines[i].strip() == "" or lines[i][0] in " \t#"):
        m = re.match(r"(\s+)yaw_rate:\s*(#.*)?$", lines[i].rstrip("\r\n"))
        if m:
            start, indent = i, len(m.group(1))
            break
        i += 1
    if start is None:
        return None
    todo = {k: float(values[k]) for k in ("gain", "tau")}
    j = start + 1
    while j < len(lines) and (lines[j].strip() == "" or lines[j].lstrip().startswith("#")
                              or len(lines[j]) - len(lines[j].lstrip()) > indent):
        m = re.match(r"(\s+)([A-Za-z_]\w*)(\s*:\s*)([^#\s][^#]*?)(\s*(#.*)?)(\r?\n)?$", lines[j])
        if m and m.group(2) in todo:
            lines[j] = (m.group(1) + m.group(2) + m.group(3) + _yaml_float(todo.pop(m.group(2)))
                        + (m.group(5) or "") + (m.group(7) or ""))
        j += 1
    if todo:
        return None
    out = "".join(lines)
    old, new = yaml.safe_load(text), yaml.safe_load(out)
    want = dict(old["onboard"]["yaw_rate"], **{k: float(_yaml_float(float(values[k])))
                                                 for k in ("gain", "tau")})
    if new["onboard"]["yaw_rate"] != want:
        raise IdentificationError("config text: editing onboard.yaw_rate changed something else")
    return out


def stderr_progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def with_model(cfg: Config, **values) -> Config:
    """A copy of ``cfg`` with model parameters replaced (validated ranges kept)."""
    from .config import from_dict
    d = cfg.to_dict()
    d["model"].update(values)
    return from_dict(d, cfg.source)


# ------------------------------------------------------------------ from flight logs
#: Excitation thresholds: the moving range (max − min over EXCITE_SPAN s) of a command
#: above which a sample counts as excited.
EXCITE_ANGLE = math.radians(2.0)       # roll/pitch command, rad
EXCITE_YAW_RATE = 0.1                  # ψ̇ command, rad/s
EXCITE_SPAN = 0.5                      # s
WINDOW_PRE, WINDOW_POST, WINDOW_MIN = 0.5, 3.0, 1.0   # s before/after excitation, min length
DRAG_CHUNK = 5.0                       # s: longest drag window (output error drifts)


@dataclass(frozen=True)
class ThrustMapFit:
    """``command = c0 + c1·T`` with T the mass-normalised thrust (m/s²) measured from the
    acceleration and attitude (T = n·(a + g e3), n the body z axis): the map from metric
    thrust to the log's thrust command (normalised throttle for PX4).  ``mode`` is
    ``affine`` (c0 and c1 fitted) or ``hover`` (too little thrust variation: c0 = 0)."""
    unit: str
    c0: float
    c1: float
    hover: float        # command at T = g
    rms: float          # m/s² (T predicted from the command vs measured)
    r2: float
    n_samples: int
    mode: str
    delay: float = 0.0  # s, thrust response delay behind the command (fitted, 0-0.1 s)


@dataclass(frozen=True)
class YawRateFit:
    """First-order ψ̇ response ``ψ̈ = (gain·ψ̇_cmd − ψ̇)/lag`` fitted on the yaw angle; the
    model assumes ψ̇ = ψ̇_cmd (gain 1, lag 0), whose fit quality is ``r2_model``."""
    gain: float
    lag: float
    gain_se: float
    lag_se: float
    rms: float          # rad (yaw angle)
    r2: float
    rms_model: float
    r2_model: float
    n_samples: int


@dataclass
class LogIdentification:
    """Everything ``tavn-gen identify --log`` fits from one log."""
    source: str
    h: float
    roll: AttitudeFit
    pitch: AttitudeFit
    drag: DragFit
    thrust: ThrustMapFit
    yaw: YawRateFit | None
    windows: dict          # axis -> [(t0, t1)] in log time (s)
    traces: dict           # axis -> [(t, measured, simulated)] for the figures
    notes: list

    def model_values(self) -> dict:
        return {"tau_roll": self.roll.tau, "k_roll": self.roll.k, "tau_pitch": self.pitch.tau,
                "k_pitch": self.pitch.k, "drag_kd": self.drag.kd}

    def table(self) -> str:
        def win(axis):
            w = self.windows.get(axis, [])
            return f"{len(w)} win, {sum(b - a for a, b in w):.1f} s"
        rows = [("parameter", "identified", "± s.e.", "R²", "fit RMS", "windows")]
        for f in (self.roll, self.pitch):
            rms = f"{math.degrees(f.rms):.3f} deg"
            rows.append((f"tau_{f.axis} [s]", f"{f.tau:.4f}", f"{f.tau_se:.1e}", f"{f.r2:.5f}",
                         rms, win(f.axis)))
            rows.append((f"k_{f.axis}", f"{f.k:.4f}", f"{f.k_se:.1e}", f"{f.r2:.5f}", rms,
                         win(f.axis)))
        d = self.drag
        rows.append(("drag_kd [1/m]", f"{d.kd:.5f}", f"{d.kd_se:.1e}", f"{d.r2:.5f}",
                     f"{d.rms:.4f} m/s", win("drag")))
        tm = self.thrust
        unit = {"throttle": "", "newton": " [m/s², from N/mass]", "m/s2": " [m/s²]"}[tm.unit]
        rows.append((f"thrust c0{unit}", f"{tm.c0:.5f}", "", f"{tm.r2:.5f}", f"{tm.rms:.3f} m/s²",
                     f"{tm.n_samples} samples"))
        rows.append(("thrust c1 [per m/s²]", f"{tm.c1:.6f}", "", "", "", tm.mode))
        rows.append(("hover command (T = g)", f"{tm.hover:.4f}", "", "", "", ""))
        rows.append(("thrust delay [s]", f"{tm.delay:.3f}", "", "", "", ""))
        if self.yaw is not None:
            y = self.yaw
            rows.append(("yaw-rate gain", f"{y.gain:.4f}", f"{y.gain_se:.1e}", f"{y.r2:.5f}",
                         f"{math.degrees(y.rms):.3f} deg", win("yaw")))
            rows.append(("yaw-rate lag [s]", f"{y.lag:.4f}", f"{y.lag_se:.1e}", f"{y.r2:.5f}",
                         f"{math.degrees(y.rms):.3f} deg", win("yaw")))
        widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
        lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
        lines.insert(1, "  ".join("-" * w for w in widths))
        out = "\n".join(lines)
        out += (f"\nthrust map: command = c0 + c1·T (T mass-normalised, m/s²), "
                f"{'throttle 0..1' if tm.unit == 'throttle' else 'command in m/s²'}; the "
                "onboard runner converts T_cmd with it.")
        if self.yaw is not None:
            y = self.yaw
            out += (f"\nyaw rate: the model's ψ̇ = ψ̇_cmd (gain 1, lag 0) explains R² "
                    f"{y.r2_model:.4f} of the yaw angle (RMS {math.degrees(y.rms_model):.2f} deg);"
                    f" the fitted first-order response R² {y.r2:.4f}.")
        else:
            out += "\nyaw rate: no excited ψ̇_cmd window in the log (not fitted)."
        out += "\nwindows [s]: " + "; ".join(
            f"{k} " + ", ".join(f"{a:.1f}-{b:.1f}" for a, b in v) for k, v in self.windows.items() if v)
        for n in self.notes:
            out += "\nnote: " + n
        return out

    def figures(self, out_dir) -> list:
        """One PNG per axis (roll, pitch, yaw, drag, thrust): measured vs simulated."""
        import matplotlib
        matplotlib.use("Agg")
        import matplotlib.pyplot as plt
        from pathlib import Path
        out = Path(out_dir)
        out.mkdir(parents=True, exist_ok=True)
        files = []
        labels = {"roll": ("roll φ [deg]", True), "pitch": ("pitch θ [deg]", True),
                  "yaw": ("yaw ψ − ψ(window start) [deg]", True),
                  "drag": ("horizontal velocity [m/s]", False),
                  "thrust": ("mass-normalised thrust T [m/s²]", False)}
        for axis, traces in self.traces.items():
            if not traces:
                continue
            ylabel, deg = labels[axis]
            fig, ax = plt.subplots(figsize=(10, 4), layout="constrained")
            for i, (t, meas, sim) in enumerate(traces):
                sc = 180 / math.pi if deg else 1.0
                meas, sim = np.atleast_2d(np.asarray(meas).T).T, np.atleast_2d(np.asarray(sim).T).T
                for j in range(meas.shape[1]):
                    comp = f" {('vx', 'vy')[j]}" if meas.shape[1] > 1 else ""
                    ax.plot(t, meas[:, j] * sc, color=f"C{2 * j}", lw=1,
                            label="measured" + comp if i == 0 else None)
                    ax.plot(t, sim[:, j] * sc, "--", color=f"C{2 * j + 1}", lw=1,
                            label=("model" if axis != "thrust" else "map from the command")
                            + comp if i == 0 else None)
            ax.set_xlabel("log time [s]")
            ax.set_ylabel(ylabel)
            ax.set_title(f"{axis}: measured vs simulated ({self.source})", fontsize=9)
            ax.legend(fontsize=8)
            ax.grid(alpha=0.3)
            f = out / f"identify_{axis}.png"
            fig.savefig(f, dpi=110)
            plt.close(fig)
            files.append(f)
        return files


def excited_windows(u, h: float, threshold: float, span: float = EXCITE_SPAN,
                    pre: float = WINDOW_PRE, post: float = WINDOW_POST,
                    min_len: float = WINDOW_MIN) -> list:
    """Tick index ranges [(k0, k1)] where the command ``u`` (per tick) is excited: its
    moving range over ``span`` s exceeds ``threshold``, widened by ``pre``/``post`` s
    (to include the lead-in and the response) and merged; shorter than ``min_len`` dropped."""
    u = np.asarray(u, float)
    n = len(u)
    w = max(2, int(round(span / h)))
    if n < w:
        return []
    from numpy.lib.stride_tricks import sliding_window_view
    win = sliding_window_view(u, w)
    rng = win.max(axis=1) - win.min(axis=1)             # range of u[i .. i+w-1]
    idx = np.flatnonzero(rng > threshold)
    if idx.size == 0:
        return []
    npre, npost = int(round(pre / h)), int(round(post / h))
    marks = np.zeros(n + 1, int)
    for i in idx:                                        # [i - pre, i + w + post)
        marks[max(0, i - npre)] += 1
        marks[min(n, i + w + npost)] -= 1
    hot = np.cumsum(marks[:-1]) > 0
    edges = np.flatnonzero(np.diff(np.concatenate([[0], hot.astype(int), [0]])))
    out = []
    for k0, k1 in zip(edges[::2], edges[1::2]):
        if (k1 - k0) * h >= min_len:
            out.append((int(k0), int(k1)))
    return out


def _resample(log, h, t_from, t_to):
    """Uniform grid: nodes t_k (states interpolated, yaw unwrapped), ticks [t_k, t_k+1)
    (commands held)."""
    from .logs import LogError, _hold
    lo = max(log.t_cmd[0], log.t_state[0], -math.inf if t_from is None else t_from)
    hi = min(log.t_cmd[-1], log.t_state[-1], math.inf if t_to is None else t_to)
    if hi - lo < 2.0:
        raise LogError(f"{log.source}: only {max(hi - lo, 0):.2f} s of commands and states in "
                       f"[{lo:.2f}, {hi:.2f}] s (--from/--to and the log's extent), need >= 2 s")
    n = int(math.floor((hi - lo) / h))
    t = lo + h * np.arange(n + 1)
    # a command stamped at a node (within h/1000 of rounding) applies from that node on
    U = np.column_stack([_hold(t[:-1] + 1e-3 * h, log.t_cmd, log.cmd[:, j]) for j in range(4)])
    att = log.att.copy()
    att[:, 2] = np.unwrap(att[:, 2])
    A = np.column_stack([np.interp(t, log.t_state, att[:, j]) for j in range(3)])
    V = np.column_stack([np.interp(t, log.t_state, log.vel[:, j]) for j in range(3)])
    Acc = None if log.acc is None else \
        np.column_stack([np.interp(t, log.t_state, log.acc[:, j]) for j in range(3)])
    return t, U, A, V, Acc


def fit_thrust_map(U_thrust, A, V, Acc, g, h, unit, mass=None) -> tuple:
    """(ThrustMapFit, T per tick from the map, trace) from the thrust command per tick and
    the node attitude/velocity/acceleration; see :class:`ThrustMapFit`."""
    from .logs import LogError
    c = np.asarray(U_thrust, float)
    if unit == "newton":
        c = c / mass
    n = len(c)
    m = max(1, int(round(0.1 / h)))        # ±0.1 s: differences of v over 0.2 s
    if n < 4 * m:
        raise LogError("thrust map: too few samples")
    k = np.arange(m, n - m + 1)                 # nodes with ticks k-m .. k+m-1 around them
    cs = np.concatenate([[0.0], np.cumsum(c)])
    cbar = (cs[k + m] - cs[k - m]) / (2 * m)   # command averaged over [t_{k-m}, t_{k+m})
    if Acc is None:
        a = (V[k + m] - V[k - m]) / (2 * m * h)
    else:
        a_cs = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (Acc[1:] + Acc[:-1]), axis=0)])
        a = (a_cs[k + m] - a_cs[k - m]) / (2 * m)
    nvec = _thrust_axis(A[k])
    T = np.einsum("ij,ij->i", nvec, a + np.array([0.0, 0.0, g]))
    ok = nvec[:, 2] > math.cos(math.radians(35.0))
    # the thrust follows its command with a delay (motor lag, logging): the shift of up
    # to 0.1 s whose affine fit has the least mean squared error
    smax = int(round(0.1 / h))
    best = None
    for sh in range(0, min(smax, len(T) // 4) + 1):
        cc, TT = cbar[:len(cbar) - sh], T[sh:]
        sel = ok[sh:]
        X = np.column_stack([np.ones(int(sel.sum())), cc[sel]])
        coef, *_ = np.linalg.lstsq(X, TT[sel], rcond=None)
        sse = float(np.sum((X @ coef - TT[sel]) ** 2)) / max(1, int(sel.sum()))
        if best is None or sse < best[0] - 1e-15:
            best = (sse, sh)
    delay = best[1]
    sel = ok[delay:]
    k, T, cbar = k[delay:][sel], T[delay:][sel], cbar[:len(cbar) - delay][sel]
    X = np.column_stack([np.ones_like(cbar), cbar])
    (alpha, beta), *_ = np.linalg.lstsq(X, T, rcond=None)
    res = X @ [alpha, beta] - T
    try:
        cov = np.linalg.inv(X.T @ X) * float(res @ res) / max(1, len(T) - 2)
        beta_se = math.sqrt(max(cov[1, 1], 0.0))
    except np.linalg.LinAlgError:
        beta_se = math.inf
    mode = "affine"
    if not (beta > 0 and beta_se < 0.05 * beta):
        # too little thrust variation to separate c0 from c1: hover throttle only
        alpha, beta = 0.0, float(np.sum(T * cbar) / np.sum(cbar * cbar))
        mode = "hover"
    if not beta > 0:
        raise LogError(f"thrust map: measured thrust does not rise with the command "
                       f"(slope {beta:.3g}); is the thrust command logged?")
    res = alpha + beta * cbar - T
    c1, c0 = 1.0 / beta, -alpha / beta
    fit = ThrustMapFit(unit=unit, c0=float(c0), c1=float(c1), hover=float(c0 + c1 * g),
                       rms=float(np.sqrt(np.mean(res ** 2))), r2=_r2(res, T),
                       n_samples=int(len(T)), mode=mode, delay=delay * h)
    return fit, (c - c0) / c1, (k, T, alpha + beta * cbar)


def _yaw_response(tau, k, u, r0, psi0, h):
    """Yaw angle at nodes for ṙ = (k u − r)/τ, ψ̇ = r, u held per tick (exact)."""
    a = math.exp(-h / tau)
    u = np.asarray(u, float)
    r = first_order_response(tau, k, u, r0, h)
    dpsi = k * u * h + (r[:-1] - k * u) * tau * (1.0 - a)
    return psi0 + np.concatenate([[0.0], np.cumsum(dpsi)])


def fit_yaw_rate(experiments, h) -> YawRateFit:
    """Fit (gain, lag) to [(u (n,), ψ (n+1,))] by output-error LS on the yaw angle; the
    yaw rate at each window start is taken as steady (gain·u[0])."""
    def sim(p, u, psi):
        return _yaw_response(p[0], p[1], u, p[1] * u[0], psi[0], h)

    def residuals(p):
        return np.concatenate([sim(p, u, psi)[1:] - psi[1:] for u, psi in experiments])

    sol = least_squares(residuals, [0.2, 1.0], bounds=([1e-3, 1e-3], [10.0, 10.0]),
                        x_scale=[0.1, 1.0], xtol=1e-12, ftol=1e-12, gtol=1e-12)
    if not sol.success:
        raise IdentificationError(f"yaw rate: fit did not converge ({sol.message})")
    res = sol.fun
    dpsi = np.concatenate([psi[1:] - psi[0] for _, psi in experiments])
    model = np.concatenate([psi[0] + np.cumsum(u * h) - psi[1:] for u, psi in experiments])
    lag_se, gain_se = _se(sol, 2)
    return YawRateFit(gain=float(sol.x[1]), lag=float(sol.x[0]), gain_se=gain_se, lag_se=lag_se,
                      rms=float(np.sqrt(np.mean(res ** 2))), r2=_r2(res, dpsi),
                      rms_model=float(np.sqrt(np.mean(model ** 2))), r2_model=_r2(model, dpsi),
                      n_samples=int(res.size))


def _chunks(windows, max_len):
    out = []
    for k0, k1 in windows:
        while k1 - k0 > 0:
            out.append((k0, min(k1, k0 + max_len)))
            k0 += max_len
    return [(a, b) for a, b in out if b - a >= max_len // 5]


def _merge(windows):
    out = []
    for k0, k1 in sorted(windows):
        if out and k0 <= out[-1][1]:
            out[-1] = (out[-1][0], max(out[-1][1], k1))
        else:
            out.append((k0, k1))
    return out


def identify_log(log, g: float = 9.81, *, t_from: float | None = None,
                 t_to: float | None = None, mass: float | None = None,
                 h: float | None = None) -> LogIdentification:
    """Fit τ, k (roll, pitch), K_D, the thrust map and the yaw-rate response to a
    :class:`tavn_gen.logs.VehicleLog`, on its automatically found excited windows inside
    [``t_from``, ``t_to``] (log time, s).  ``mass`` (kg) is needed for thrust in N.
    Errors (:class:`tavn_gen.logs.LogError`) of a truncated log say so."""
    from .logs import LogError
    try:
        return _identify_log(log, g, t_from, t_to, mass, h)
    except LogError as e:
        cut = [n for n in log.notes if "truncated" in n]
        if cut:
            raise LogError(f"{e}; {cut[0]}") from None
        raise


def _identify_log(log, g, t_from, t_to, mass, h) -> LogIdentification:
    from .logs import LogError
    src = log.source
    if log.thrust_unit == "newton" and not (mass and mass > 0):
        raise LogError(f"{src}: the thrust is in N: give the vehicle mass (--mass KG, or a "
                       "config with a plant: block)")
    if h is None:
        dt = np.diff(log.t_cmd)
        dt = dt[dt > 0]
        h = float(np.clip(np.median(dt), 0.004, 0.05)) if dt.size else 0.01
    t, U, A, V, Acc = _resample(log, h, t_from, t_to)
    span = f"[{t[0]:.2f}, {t[-1]:.2f}] s"
    notes = list(log.notes)
    windows, traces = {}, {}
    fits, kwin = {}, {}
    for axis, col in (("roll", 0), ("pitch", 1)):
        ws = excited_windows(U[:, col], h, EXCITE_ANGLE)
        if not ws:
            moved = math.degrees(np.ptp(U[:, col]))
            raise LogError(f"{src}: no {axis} excitation in {span}: {axis}_cmd varies by "
                           f"{moved:.2f} deg in all, less than {math.degrees(EXCITE_ANGLE):.0f} deg "
                           f"within {EXCITE_SPAN:g} s anywhere (fly {axis} steps of 5-15 deg)")
        kwin[axis] = ws
        exps = [(U[k0:k1, col], A[k0:k1 + 1, col], A[k0, col]) for k0, k1 in ws]
        fits[axis] = fit_first_order(exps, h, axis)
        windows[axis] = [(float(t[k0]), float(t[k1])) for k0, k1 in ws]
        f = fits[axis]
        traces[axis] = [(t[k0:k1 + 1], A[k0:k1 + 1, col],
                         first_order_response(f.tau, f.k, U[k0:k1, col], A[k0, col], h))
                        for k0, k1 in ws]
    tm, T_tick, (kn, Tm, Tp) = fit_thrust_map(U[:, 3], A, V, Acc, g, h, log.thrust_unit, mass)
    traces["thrust"] = [(t[kn], Tm, Tp)]
    windows["thrust"] = [(float(t[0]), float(t[-1]))]
    # drag: the roll/pitch windows, in chunks of at most DRAG_CHUNK s
    dws = _chunks(_merge(kwin["roll"] + kwin["pitch"]), int(round(DRAG_CHUNK / h)))
    vmax = max((float(np.abs(V[k0:k1 + 1, :2]).max()) for k0, k1 in dws), default=0.0)
    if not dws or vmax < 0.3:
        raise LogError(f"{src}: no drag excitation in {span}: horizontal speed in the excited "
                       f"windows stays below {vmax:.2f} m/s (need >= 0.3; hold the tilt longer)")
    dexps = []
    for k0, k1 in dws:
        X = np.zeros((k1 - k0 + 1, 9))
        X[:, 3:6], X[:, 6:9] = A[k0:k1 + 1], V[k0:k1 + 1]
        dexps.append((X, T_tick[k0:k1], V[k0]))
    drag = fit_drag(dexps, g, h)
    windows["drag"] = [(float(t[k0]), float(t[k1])) for k0, k1 in dws]
    traces["drag"] = [(t[k0:k1 + 1], V[k0:k1 + 1, :2],
                       simulate_velocity(drag.kd, V[k0], _tick_attitude(X), T_tick[k0:k1], g, h)[:, :2])
                      for (k0, k1), (X, _, _) in zip(dws, dexps)]
    yaw = None
    if log.has_yaw_rate_cmd:
        u = np.nan_to_num(U[:, 2])
        ws = excited_windows(u, h, EXCITE_YAW_RATE)
        if ws:
            yexps = [(u[k0:k1], A[k0:k1 + 1, 2]) for k0, k1 in ws]
            yaw = fit_yaw_rate(yexps, h)
            windows["yaw"] = [(float(t[k0]), float(t[k1])) for k0, k1 in ws]
            traces["yaw"] = [(t[k0:k1 + 1], A[k0:k1 + 1, 2] - A[k0, 2],
                              _yaw_response(yaw.lag, yaw.gain, u[k0:k1], yaw.gain * u[k0], 0.0, h))
                             for k0, k1 in ws]
        else:
            notes.append(f"yaw_rate_cmd never varies by {EXCITE_YAW_RATE:g} rad/s within "
                         f"{EXCITE_SPAN:g} s: yaw-rate response not fitted")
    else:
        notes.append("the log has no yaw-rate command: yaw-rate response not fitted")
    return LogIdentification(source=src, h=h, roll=fits["roll"], pitch=fits["pitch"], drag=drag,
                             thrust=tm, yaw=yaw, windows=windows, traces=traces, notes=notes)
