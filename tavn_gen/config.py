"""Vehicle configs: YAML files loaded into validated, frozen dataclasses.

One description of the vehicle, camera, controllers and plant feeds every later
stage (model, codegen, simulation).  Validation is strict: a missing or unknown
key, a wrong type or a value out of range raises :class:`ConfigError` whose
message names the key path, the value and the allowed range.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import typing
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

NX = 9
NU = 4
STATE_ORDER = ("px", "py", "pz", "roll", "pitch", "yaw", "vx", "vy", "vz")
CONTROL_ORDER = ("roll_cmd", "pitch_cmd", "yaw_rate_cmd", "thrust_cmd")


class ConfigError(ValueError):
    """A config value is missing, unknown, mistyped or out of range."""


INF = math.inf


def _f(lo=-INF, hi=INF, lo_open=False, hi_open=False, length=None, doc=""):
    """Field metadata: the allowed range (and list length) of a number or list."""
    return field(metadata=dict(lo=lo, hi=hi, lo_open=lo_open, hi_open=hi_open,
                               length=length, doc=doc))


def _opt(default, **kw):
    f = _f(**kw)
    return field(default=default, metadata=f.metadata)


@dataclass(frozen=True)
class ModelConfig:
    """Controller model of paper eq. 2 (first-order attitude, lumped drag)."""
    tau_roll: float = _f(0.0, 10.0, lo_open=True)
    k_roll: float = _f(0.0, 10.0, lo_open=True)
    tau_pitch: float = _f(0.0, 10.0, lo_open=True)
    k_pitch: float = _f(0.0, 10.0, lo_open=True)
    drag_kd: float = _f(0.0, 1.0)
    g: float = _f(0.0, 100.0, lo_open=True)


@dataclass(frozen=True)
class LimitsConfig:
    u_min: tuple = _f(-1e3, 1e3, length=NU)
    u_max: tuple = _f(-1e3, 1e3, length=NU)


@dataclass(frozen=True)
class CameraConfig:
    width: int = _f(1, 100000)
    height: int = _f(1, 100000)
    fx: float = _f(0.0, 1e6, lo_open=True)
    fy: float = _f(0.0, 1e6, lo_open=True)
    cx: float = _f(-1e6, 1e6)
    cy: float = _f(-1e6, 1e6)
    rate_hz: float = _f(0.0, 1e4, lo_open=True)
    p_cb: tuple = _f(-10.0, 10.0, length=3)
    R_bc: tuple = _f(-1.0 - 1e-9, 1.0 + 1e-9, length=(3, 3))

    @property
    def K(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])


@dataclass(frozen=True)
class TrackerConfig:
    N: int = _f(1, 500)
    dt: float = _f(0.0, 10.0, lo_open=True)
    rk4_substeps: int = _f(1, 100)
    Q: tuple = _f(0.0, 1e8, length=NX)
    R: tuple = _f(0.0, 1e8, length=NU, lo_open=True)
    P: tuple = _f(0.0, 1e8, length=NX)
    qp_max_iter: int = _f(1, 1000)
    image_weight: float = _opt(0.0, lo=0.0, hi=1e6,
                               doc="perception-aware term: weight of the planner's H-weighted "
                                   "re-projection error at every tracker stage (0 = paper eq. 5)")


@dataclass(frozen=True)
class PlannerConfig:
    N: int = _f(1, 1000)
    rk4_substeps: int = _f(1, 100)
    Q: tuple = _f(0.0, 1e8, length=NX)
    R: tuple = _f(0.0, 1e8, length=NU, lo_open=True)
    h_x: float = _f(0.0, 1e6)
    u_ref: tuple = _f(-1e3, 1e3, length=NU)
    pixel_target: tuple = _f(-1e6, 1e6, length=2)
    max_iter: int = _f(1, 10000)
    qp_max_iter: int = _f(1, 10000)
    tol: float = _f(0.0, 1.0, lo_open=True)
    H: typing.Optional[tuple] = _opt(None, lo=0.0, hi=1e6, length=2,
                                     doc="explicit diag(H); derived from h_x if absent")


@dataclass(frozen=True)
class AttitudeGains:
    """mav_control_rw PID attitude controller gains (NEO)."""
    kp_roll: float = _f(0.0, 1e4)
    kd_roll: float = _f(0.0, 1e4)
    ki_roll: float = _f(0.0, 1e4)
    kp_pitch: float = _f(0.0, 1e4)
    kd_pitch: float = _f(0.0, 1e4)
    ki_pitch: float = _f(0.0, 1e4)
    kp_yaw_rate: float = _f(0.0, 1e4)
    integrator_limit: float = _f(0.0, 100.0)


@dataclass(frozen=True)
class PlantConfig:
    mass: float = _f(0.0, 1e4, lo_open=True)
    inertia: tuple = _f(0.0, 1e4, length=3, lo_open=True)
    arm_length: float = _f(0.0, 100.0, lo_open=True)
    rotor_angles_deg: tuple = _f(-360.0, 360.0, length=6)
    rotor_directions: tuple = _f(-1, 1, length=6)
    k_f: float = _f(0.0, 1.0, lo_open=True)
    k_m: float = _f(0.0, 1.0)
    rotor_drag: float = _f(0.0, 1.0)
    motor_tau: float = _f(0.0, 10.0, lo_open=True)
    omega_max: float = _f(0.0, 1e5, lo_open=True)
    dt: float = _f(0.0, 0.01, lo_open=True)
    attitude: AttitudeGains = None  # type: ignore[assignment]


@dataclass(frozen=True)
class SensorConfig:
    position_std: float = _f(0.0, 10.0)
    attitude_std: float = _f(0.0, 1.0)
    velocity_std: float = _f(0.0, 10.0)


@dataclass(frozen=True)
class ObserverConfig:
    """Disturbance observer (Kalman filter on p, v, f_ext); runs at the control period dt."""
    dt: float = _f(0.0, 1.0, lo_open=True,
                   doc="filter and control period (s); the flight loop runs at this rate")
    q_vel: float = _f(0.0, 1e3, doc="process noise density on v ((m/s)/sqrt(s))")
    q_force: float = _f(0.0, 1e3, doc="random-walk density on f_ext ((m/s^2)/sqrt(s))")
    r_pos: float = _f(0.0, 10.0, lo_open=True, doc="measurement std of p (m)")
    r_vel: float = _f(0.0, 10.0, lo_open=True, doc="measurement std of v (m/s)")
    init_std_pos: float = _f(0.0, 1e3, lo_open=True, doc="initial std of p (m)")
    init_std_vel: float = _f(0.0, 1e3, lo_open=True, doc="initial std of v (m/s)")
    init_std_force: float = _f(0.0, 1e3, lo_open=True, doc="initial std of f_ext (m/s^2)")
    f_max: float = _f(0.0, 100.0, lo_open=True, doc="clamp on |f_ext| (m/s^2)")


@dataclass(frozen=True)
class Config:
    """A whole vehicle description; see ``tavn_gen/configs/neo.yaml``."""
    name: str
    prefix: str
    model: ModelConfig
    limits: LimitsConfig
    camera: CameraConfig
    tracker: TrackerConfig
    planner: PlannerConfig
    plant: PlantConfig
    sensors: SensorConfig
    observer: ObserverConfig
    source: str = field(default="<dict>", compare=False)

    @property
    def u_min(self) -> np.ndarray:
        return np.array(self.limits.u_min, dtype=float)

    @property
    def u_max(self) -> np.ndarray:
        return np.array(self.limits.u_max, dtype=float)

    @property
    def H(self) -> np.ndarray:
        """diag(h_x, h_y) of eq. 4.e/f: the smaller image side gets the larger weight."""
        if self.planner.H is not None:
            return np.diag(np.array(self.planner.H, dtype=float))
        # sigma = d_large/d_small scales the smaller side; both cases give h_y = h_x*w/h.
        hx = self.planner.h_x
        return np.diag([hx, hx * self.camera.width / self.camera.height])

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        if d["tracker"]["image_weight"] == 0.0:   # the default: the dict (and hash) of before
            d["tracker"].pop("image_weight")
        return d

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of the resolved config (no file path)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


_NESTED = {"attitude": AttitudeGains}
_TOP = {"model": ModelConfig, "limits": LimitsConfig, "camera": CameraConfig,
        "tracker": TrackerConfig, "planner": PlannerConfig, "plant": PlantConfig,
        "sensors": SensorConfig, "observer": ObserverConfig}


def _range_text(md) -> str:
    lo, hi = md["lo"], md["hi"]
    left = "(" if md["lo_open"] else "["
    right = ")" if md["hi_open"] else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def _check_number(path, value, kind, md):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: expected a number, got {value!r}")
    if kind is int and not (isinstance(value, int) or float(value).is_integer()):
        raise ConfigError(f"{path}: expected an integer, got {value!r}")
    v = int(value) if kind is int else float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{path}: must be finite, got {value!r}")
    lo, hi = md["lo"], md["hi"]
    bad = (v < lo or v > hi or (md["lo_open"] and v == lo) or (md["hi_open"] and v == hi))
    if bad:
        raise ConfigError(f"{path} = {value!r} is out of range; allowed {_range_text(md)}")
    return v


def _check_list(path, value, md, kind=float):
    shape = md["length"]
    if isinstance(shape, int):
        if not isinstance(value, (list, tuple)) or len(value) != shape:
            raise ConfigError(f"{path}: expected a list of {shape} numbers, got {value!r}")
        return tuple(_check_number(f"{path}[{i}]", v, kind, md) for i, v in enumerate(value))
    rows, cols = shape
    if not isinstance(value, (list, tuple)) or len(value) != rows:
        raise ConfigError(f"{path}: expected a {rows}x{cols} matrix (list of rows), got {value!r}")
    return tuple(_check_list(f"{path}[{i}]", r, dict(md, length=cols)) for i, r in enumerate(value))


def _build(cls, data, path):
    if not isinstance(data, dict):
        shown = repr(data)
        shown = shown if len(shown) <= 80 else shown[:77] + "..."
        raise ConfigError(f"{path or 'top level'}: expected a mapping of keys, got {shown}")
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.name != "source"]
    names = {f.name for f in fields}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(f"{path}.{unknown[0]}: unknown key (allowed: {', '.join(sorted(names))})")
    out = {}
    for f in fields:
        p = f"{path}.{f.name}" if path else f.name
        if f.name not in data:
            if f.default is not dataclasses.MISSING and f.name not in _NESTED:
                out[f.name] = f.default
                continue
            raise ConfigError(f"{p}: missing key")
        v = data[f.name]
        sub = _NESTED.get(f.name) if cls is PlantConfig else _TOP.get(f.name) if cls is Config else None
        hint = hints[f.name]
        if sub is not None:
            out[f.name] = _build(sub, v, p)
        elif hint is str:
            if not isinstance(v, str) or not v:
                raise ConfigError(f"{p}: expected a non-empty string, got {v!r}")
            out[f.name] = v
        elif f.metadata.get("length") is not None:
            if v is None and f.default is None:
                out[f.name] = None
            else:
                kind = int if f.name == "rotor_directions" else float
                out[f.name] = _check_list(p, v, f.metadata, kind)
        else:
            out[f.name] = _check_number(p, v, int if hint is int else float, f.metadata)
    return cls(**out)


def _validate(cfg: Config) -> None:
    import re
    if not re.fullmatch(r"[a-z][a-z0-9_]{0,15}", cfg.prefix):
        raise ConfigError(f"prefix = {cfg.prefix!r}: must match [a-z][a-z0-9_]{{0,15}} "
                          "(a C identifier prefix)")
    if not re.fullmatch(r"[A-Za-z0-9_\-]{1,64}", cfg.name):
        raise ConfigError(f"name = {cfg.name!r}: allowed characters are letters, digits, _ and -")
    for i, (lo, hi) in enumerate(zip(cfg.limits.u_min, cfg.limits.u_max)):
        if not lo < hi:
            raise ConfigError(f"limits.u_min[{i}] = {lo!r} must be < limits.u_max[{i}] = {hi!r}")
    if not cfg.limits.u_min[3] > 0.0:
        raise ConfigError(f"limits.u_min[3] = {cfg.limits.u_min[3]!r}: thrust minimum must be > 0")
    for i, r in enumerate(cfg.planner.u_ref):
        if not cfg.limits.u_min[i] <= r <= cfg.limits.u_max[i]:
            raise ConfigError(f"planner.u_ref[{i}] = {r!r} is out of range; allowed "
                              f"[{cfg.limits.u_min[i]:g}, {cfg.limits.u_max[i]:g}] (limits)")
    R = np.array(cfg.camera.R_bc)
    err = np.abs(R.T @ R - np.eye(3)).max()
    if err > 1e-6 or abs(np.linalg.det(R) - 1.0) > 1e-6:
        raise ConfigError(f"camera.R_bc = {R.tolist()}: must be a rotation matrix "
                          f"(orthonormal, det +1 within 1e-6; |RᵀR - I| = {err:.2e})")
    for i, d in enumerate(cfg.plant.rotor_directions):
        if d not in (-1, 1):
            raise ConfigError(f"plant.rotor_directions[{i}] = {d!r}: allowed values are -1 or 1")
    hover_max = 6 * cfg.plant.k_f * cfg.plant.omega_max ** 2 / cfg.plant.mass
    if hover_max <= cfg.model.g:
        raise ConfigError(f"plant: max thrust {hover_max:.2f} m/s² cannot hover at g = {cfg.model.g}"
                          " (raise plant.k_f or plant.omega_max, or lower plant.mass)")


def from_dict(data: dict, source: str = "<dict>") -> Config:
    """Build and validate a :class:`Config` from a plain mapping."""
    cfg = _build(Config, data, "")
    cfg = dataclasses.replace(cfg, source=source)
    _validate(cfg)
    return cfg


def builtin_yaml_names(package: str) -> list[str]:
    """Names of the ``*.yaml`` files shipped in a package folder."""
    return sorted(p.name[:-5] for p in resources.files(package).iterdir()
                  if p.name.endswith(".yaml"))


def read_yaml(name_or_path, package: str, kind: str) -> tuple[dict, str]:
    """(mapping, source) of a built-in YAML (by name, from ``package``) or of a file.

    Errors name the ``kind`` ("config", "scenario") and raise :class:`ConfigError`.
    """
    p = Path(name_or_path)
    names = builtin_yaml_names(package)
    if p.suffix not in (".yaml", ".yml") and str(name_or_path) in names:
        text = resources.files(package).joinpath(f"{name_or_path}.yaml").read_text()
        source = f"builtin:{name_or_path}"
    else:
        if not p.is_file():
            raise ConfigError(f"{kind}: no such file {str(p)!r} (built-in {kind}s: "
                              f"{', '.join(names)})")
        text = p.read_text()
        source = str(p)
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as e:
        raise ConfigError(f"{kind} {source}: not valid YAML ({e})".replace("\n", " ")) from None
    return data, source


def builtin_names() -> list[str]:
    return builtin_yaml_names("tavn_gen.configs")


def load_config(path_or_name: str | Path | None = None) -> Config:
    """Load a config file, or a built-in config by name (default ``neo``)."""
    data, source = read_yaml("neo" if path_or_name is None else path_or_name,
                             "tavn_gen.configs", "config")
    return from_dict(data, source)


def default_dict() -> dict:
    """The built-in ``neo`` config as a plain mapping (for tests and user copies)."""
    return yaml.safe_load(resources.files("tavn_gen.configs").joinpath("neo.yaml").read_text())
