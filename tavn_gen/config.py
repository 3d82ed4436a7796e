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
class ThrustMapConfig:
    """The runner's thrust map: SET_ATTITUDE_TARGET.thrust (0..1) = c0 + c1·T with T the
    mass-normalised thrust (m/s^2); give either ``hover_throttle`` h (c0 = 0, c1 = h/g)
    or both ``c0`` and ``c1`` (fitted from logs: throttle against vertical acceleration)."""
    hover_throttle: typing.Optional[float] = _opt(None, lo=0.0, hi=1.0, lo_open=True,
                                                  hi_open=True, doc="throttle that hovers")
    c0: typing.Optional[float] = _opt(None, lo=-1.0, hi=1.0, doc="throttle offset")
    c1: typing.Optional[float] = _opt(None, lo=0.0, hi=1.0, lo_open=True,
                                      doc="throttle per m/s^2 of thrust")

    def coefficients(self, g: float) -> tuple[float, float]:
        """(c0, c1) of the map (the hover form resolved with gravity g)."""
        if self.hover_throttle is not None:
            return 0.0, self.hover_throttle / g
        return float(self.c0), float(self.c1)


@dataclass(frozen=True)
class OnboardConfig:
    """The onboard core (``firmware_host/tavn_onboard``): rates, timeouts, target filter,
    desired view and safe hover; generated into ``<prefix>_onboard_params.h``."""
    control_hz: typing.Optional[float] = _opt(None, lo=0.0, hi=1e4, lo_open=True,
                                             doc="tick rate (Hz); must be 1/observer.dt "
                                                 "(absent: 1/observer.dt)")
    state_timeout: float = _opt(0.1, lo=0.0, hi=10.0, lo_open=True,
                                doc="state older than this (s) at a tick: safe mode")
    replan_hz: float = _opt(0.0, lo=0.0, hi=20.0,
                            doc="default re-plan rate (Hz) for a runner (0 = plan once)")
    replan_hz_max: float = _opt(20.0, lo=0.0, hi=100.0, lo_open=True,
                                doc="largest re-plan rate set_mission accepts (Hz)")
    replan_min_remaining: float = _opt(1.0, lo=0.0, hi=1000.0,
                                       doc="no re-plan when less than this remains (s)")
    init_iterations: int = _opt(10, lo=0, hi=1000,
                                doc="RTI iterations at start-up (first tick of a mode)")
    meas_std: tuple = _opt((0.1, 0.1, 0.05, 0.02), lo=0.0, hi=100.0, lo_open=True, length=4,
                           doc="default detection std: x, y, z (m), facing yaw (rad)")
    accel_std: float = _opt(0.05, lo=0.0, hi=100.0,
                            doc="target filter: white acceleration std (m/s^2/sqrt(Hz))")
    yaw_accel_std: float = _opt(0.01, lo=0.0, hi=100.0,
                                doc="target filter: yaw acceleration std (rad/s^2/sqrt(Hz))")
    rate_prior_std: tuple = _opt((1.0, 1.0, 1.0, 0.1), lo=0.0, hi=100.0, lo_open=True,
                                 length=4, doc="prior std of the target's rates (m/s, rad/s)")
    desired_view: tuple = _opt((0.0, 0.0, 4.0), lo=-1e3, hi=1e3, length=3,
                               doc="d_T^C (m) of the eq. 3 goal, z > 0")
    safe_thrust: typing.Optional[float] = _opt(None, lo=0.0, hi=1e3, lo_open=True,
                                              doc="safe-mode thrust (m/s^2, level attitude);"
                                                  " absent: model.g")
    thrust_map: ThrustMapConfig = field(default_factory=lambda: ThrustMapConfig(
        hover_throttle=0.5))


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
    onboard: OnboardConfig = field(default_factory=OnboardConfig)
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
        return d

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of the resolved config (no file path)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


_NESTED = {"attitude": AttitudeGains}
_NESTED_ONBOARD = {"thrust_map": ThrustMapConfig}
_TOP = {"model": ModelConfig, "limits": LimitsConfig, "camera": CameraConfig,
        "tracker": TrackerConfig, "planner": PlannerConfig, "plant": PlantConfig,
        "sensors": SensorConfig, "observer": ObserverConfig, "onboard": OnboardConfig}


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
            if f.default_factory is not dataclasses.MISSING:
                out[f.name] = f.default_factory()
                continue
            if f.default is not dataclasses.MISSING and f.name not in _NESTED:
                out[f.name] = f.default
                continue
            raise ConfigError(f"{p}: missing key")
        v = data[f.name]
        sub = (_NESTED.get(f.name) if cls is PlantConfig else _TOP.get(f.name) if cls is Config
               else _NESTED_ONBOARD.get(f.name) if cls is OnboardConfig else None)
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
        elif v is None and f.default is None:
            out[f.name] = None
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
    _validate_onboard(cfg)
    hover_max = 6 * cfg.plant.k_f * cfg.plant.omega_max ** 2 / cfg.plant.mass
    if hover_max <= cfg.model.g:
        raise ConfigError(f"plant: max thrust {hover_max:.2f} m/s² cannot hover at g = {cfg.model.g}"
                          " (raise plant.k_f or plant.omega_max, or lower plant.mass)")


def _validate_onboard(cfg: Config) -> None:
    ob = cfg.onboard
    if ob.control_hz is not None and abs(ob.control_hz * cfg.observer.dt - 1.0) > 1e-9:
        raise ConfigError(f"onboard.control_hz = {ob.control_hz!r}: must be 1/observer.dt = "
                          f"{1.0 / cfg.observer.dt:g} Hz (the core ticks at the observer's rate)")
    if ob.replan_hz > ob.replan_hz_max:
        raise ConfigError(f"onboard.replan_hz = {ob.replan_hz!r} is out of range; allowed "
                          f"[0, {ob.replan_hz_max:g}] (onboard.replan_hz_max)")
    if not ob.desired_view[2] > 0.0:
        raise ConfigError(f"onboard.desired_view[2] = {ob.desired_view[2]!r} is out of range; "
                          "allowed (0, 1000] m (in front of the camera)")
    st = cfg.model.g if ob.safe_thrust is None else ob.safe_thrust
    if not cfg.limits.u_min[3] <= st <= cfg.limits.u_max[3]:
        raise ConfigError(f"onboard.safe_thrust = {st!r} is out of range; allowed "
                          f"[{cfg.limits.u_min[3]:g}, {cfg.limits.u_max[3]:g}] (limits, thrust)")
    _validate_thrust_map(cfg)


def _validate_thrust_map(cfg: Config) -> None:
    tm, g = cfg.onboard.thrust_map, cfg.model.g
    forms = (tm.hover_throttle is not None, tm.c0 is not None or tm.c1 is not None)
    if forms[0] == forms[1]:
        raise ConfigError("onboard.thrust_map: give either hover_throttle, or c0 and c1 "
                          f"(got {dataclasses.asdict(tm)})")
    if forms[1] and (tm.c0 is None or tm.c1 is None):
        raise ConfigError(f"onboard.thrust_map.{'c1' if tm.c1 is None else 'c0'}: missing key "
                          "(c0 and c1 go together)")
    c0, c1 = tm.coefficients(g)
    hover, low = c0 + c1 * g, c0 + c1 * cfg.limits.u_min[3]
    if not 0.0 < hover < 1.0:
        raise ConfigError(f"onboard.thrust_map: hover throttle c0 + c1·g = {hover:.4g} is out of "
                          "range; allowed (0, 1)")
    if low < 0.0:
        raise ConfigError(f"onboard.thrust_map: throttle at the least thrust limits.u_min[3] = "
                          f"{cfg.limits.u_min[3]:g} is c0 + c1·T = {low:.4g}; allowed >= 0")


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
