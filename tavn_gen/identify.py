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
           "replace_model_block", "IdentificationError"]

#: mav_control_rw ``nonlinear_mpc_neo11.yaml`` values (DESIGN §2), for comparison.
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
def _fly(plant, cfg, sensors, roll_cmd, pitch_cmd, ticks, h, x0):
    """Fly ``ticks`` control ticks holding the attitude commands (arrays per tick) with
    the altitude hold; returns measured states (ticks+1, 9) and the thrusts (ticks,)."""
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
        plant.step([roll_cmd[j], pitch_cmd[j], 0.0, T[j]], h)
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


DEFAULT_STEPS_DEG = (5.0, 10.0, 15.0, -5.0, -10.0, -15.0)
DEFAULT_DRAG_FLIGHTS = (("pitch", 10.0), ("pitch", -10.0), ("roll", 10.0), ("roll", -10.0))


def identify(cfg: Config, plant=None, sensors: Sensors | None = None, *,
             step_angles_deg=DEFAULT_STEPS_DEG, step_hold: float = 2.0,
             step_release: float = 1.5, drag_flights=DEFAULT_DRAG_FLIGHTS,
             drag_duration: float = 6.0, control_dt: float = 0.01,
             progress=None) -> Identification:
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
    notes = []
    if isinstance(plant, Plant):
        pc = cfg.plant
        kd_hover = pc.rotor_drag / (pc.k_f * plant.hover_speed)
        notes.append(f"Plant check: at hover the rotor drag is T·K_D·v with K_D = c_d/(k_f·Ω_h) "
                     f"= {kd_hover:.5f} 1/m (it scales as 1/√T away from hover).")
    return Identification(roll=fits["roll"], pitch=fits["pitch"], drag=drag, notes=tuple(notes))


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


def stderr_progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def with_model(cfg: Config, **values) -> Config:
    """A copy of ``cfg`` with model parameters replaced (validated ranges kept)."""
    from .config import from_dict
    d = cfg.to_dict()
    d["model"].update(values)
    return from_dict(d, cfg.source)
