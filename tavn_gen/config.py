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
import reprlib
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

# The final times t_f the planner accepts (s).  Below PLANNER_TF_MIN the stage length
# t_f/N and its inverse leave the range where the dynamics and 1/t_f are well scaled;
# above PLANNER_TF_MAX the C planner does not converge on the paper's problem within
# its iteration limit (paper-sim, cold: 50 s in 17 SQP iterations, 60 s in 31-38, 65 s
# line search, 70-150 s SQP limit, 300 s line search, >= 500 s QP singular).
PLANNER_TF_MIN = 0.01
PLANNER_TF_MAX = 50.0

# Caps on a YAML file before it is turned into Python objects: a config or scenario is a
# few kB; these refuse alias bombs, pathological nesting and huge files in milliseconds.
YAML_MAX_BYTES = 1_000_000        # file size
YAML_MAX_DEPTH = 32               # nesting of mappings and lists
YAML_MAX_NODES = 100_000          # values after alias expansion
MESSAGE_VALUE_CHARS = 80          # a value shown in an error message is cut to this

_REPR = reprlib.Repr()
_REPR.maxlevel, _REPR.maxlist, _REPR.maxtuple, _REPR.maxdict = 3, 12, 12, 8
_REPR.maxstring, _REPR.maxother = 60, 60


def show(value) -> str:
    """A bounded repr of ``value`` for an error message (cost and length independent of
    the value's size: a shared-alias "bomb" or a megabyte list stays one short line)."""
    return cut(_REPR.repr(value))


def cut(text) -> str:
    """``text`` on one line, at most MESSAGE_VALUE_CHARS characters."""
    text = " ".join(str(text).split())
    return text if len(text) <= MESSAGE_VALUE_CHARS else text[:MESSAGE_VALUE_CHARS - 3] + "..."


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


#: Named multirotor frames: rotor azimuths (deg from body +x towards +y), first rotor
#: ccw (+1) and the spin alternating around the frame.  "_x": a pair of arms straddles
#: the body x axis; "_plus": one arm on it.
FRAMES = {
    "quad_x": (45.0, 135.0, -135.0, -45.0),
    "quad_plus": (0.0, 90.0, 180.0, -90.0),
    "hexa_x": (30.0, 90.0, 150.0, -150.0, -90.0, -30.0),
    "hexa_plus": (0.0, 60.0, 120.0, 180.0, -120.0, -60.0),
    "octo_x": (22.5, 67.5, 112.5, 157.5, -157.5, -112.5, -67.5, -22.5),
    "octo_plus": (0.0, 45.0, 90.0, 135.0, 180.0, -135.0, -90.0, -45.0),
}
MAX_ROTORS = 16


@dataclass(frozen=True)
class RotorConfig:
    """One rotor of an explicit ``plant.rotors`` list (hub in the body x-y plane)."""
    position: tuple = _f(-100.0, 100.0, length=2, doc="hub (x, y) in the body frame FLU (m)")
    direction: int = _f(-1, 1, doc="+1 ccw, -1 cw seen from above")
    k_f: typing.Optional[float] = _opt(None, lo=0.0, hi=1.0, lo_open=True,
                                       doc="thrust constant (N/(rad/s)^2); default plant.k_f")
    k_m: typing.Optional[float] = _opt(None, lo=0.0, hi=1.0,
                                       doc="reaction torque per thrust (m); default plant.k_m")


@dataclass(frozen=True)
class PlantConfig:
    """Reference plant.  The rotor layout is given by exactly one of ``frame`` (a name
    in :data:`FRAMES`, with ``arm_length``), ``rotors`` (an explicit list) or
    ``rotor_angles_deg`` + ``rotor_directions`` (with ``arm_length``)."""
    mass: float = _f(0.0, 1e4, lo_open=True)
    inertia: tuple = _f(0.0, 1e4, length=3, lo_open=True)
    k_f: float = _f(0.0, 1.0, lo_open=True)
    k_m: float = _f(0.0, 1.0)
    rotor_drag: float = _f(0.0, 1.0)
    motor_tau: float = _f(0.0, 10.0, lo_open=True)
    omega_max: float = _f(0.0, 1e5, lo_open=True)
    dt: float = _f(0.0, 0.01, lo_open=True)
    attitude: AttitudeGains = None  # type: ignore[assignment]
    frame: typing.Optional[str] = _opt(None, doc="named frame: " + ", ".join(FRAMES))
    arm_length: typing.Optional[float] = _opt(None, lo=0.0, hi=100.0, lo_open=True)
    rotor_angles_deg: typing.Optional[tuple] = _opt(None, lo=-360.0, hi=360.0, length="var")
    rotor_directions: typing.Optional[tuple] = _opt(None, lo=-1, hi=1, length="var")
    rotors: typing.Optional[tuple] = _opt(None, length="rotors")

    def rotor_list(self) -> tuple:
        """The rotors as ((x, y), direction, k_f, k_m) tuples, whichever way given."""
        if self.rotors is not None:
            return tuple(((float(r.position[0]), float(r.position[1])), int(r.direction),
                          self.k_f if r.k_f is None else r.k_f,
                          self.k_m if r.k_m is None else r.k_m) for r in self.rotors)
        if self.frame is not None:
            angles = FRAMES[self.frame]
            dirs = tuple(1 if i % 2 == 0 else -1 for i in range(len(angles)))
        else:
            angles, dirs = self.rotor_angles_deg, self.rotor_directions
        a = np.radians(np.asarray(angles, float))
        return tuple(((float(self.arm_length * math.cos(ai)), float(self.arm_length * math.sin(ai))),
                      int(d), self.k_f, self.k_m) for ai, d in zip(a, dirs))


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
    f_max: float = _f(2.2250738585072014e-308, 100.0,
                      doc="clamp on |f_ext| (m/s^2); a normal double, as the C observer checks")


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
class YawRateConfig:
    """The vehicle's yaw-rate response to a held ψ̇ command u, r' = (gain·u − r)/tau (fitted
    by ``tavn-gen identify``), which the controller model (ψ̇ = ψ̇_cmd) leaves out; the
    onboard core compensates it so that the rate follows the tracker's command with
    ``tau_closed`` (firmware_host/README.md)."""
    gain: float = _f(0.0, 10.0, lo_open=True)
    tau: float = _f(0.0, 10.0, lo_open=True)
    tau_closed: float = _opt(0.05, lo=0.0, hi=10.0, lo_open=True,
                             doc="closed-loop time constant of the yaw rate (s)")
    bandwidth: float = _opt(0.0, lo=0.0, hi=1000.0,
                            doc="correction of the model's rate from the measured yaw: both "
                                "observer poles at this rate (rad/s); 0 = the model alone")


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
    replan_max_iterations: int = _opt(30, lo=1, hi=10000,
                                      doc="SQP iteration budget of one re-plan attempt; cut "
                                          "short, the planner's best feasible iterate is flown")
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
    wind_aware_goal: int = _opt(0, lo=0, hi=1,
                                doc="1: the eq. 3 goal at the equilibrium attitude holding the "
                                    "observer's f_ext, and the planner given that f_ext; 0: the "
                                    "paper's level goal, f_ext = 0 in the planner")
    yaw_rate: typing.Optional[YawRateConfig] = None


@dataclass(frozen=True)
class ConstraintsConfig:
    """Soft state constraints of the planner and the tracker: an exact l1 penalty
    ``weight`` per unit of violation at every node, so the problem stays feasible; a
    solution violating them by more than ``tolerance`` is reported.  Absent keys: no
    bound on that side.  Generated into ``<prefix>_config.h``."""
    z_min: typing.Optional[float] = _opt(None, lo=-1e4, hi=1e4, doc="altitude floor (m, world z up)")
    z_max: typing.Optional[float] = _opt(None, lo=-1e4, hi=1e4, doc="altitude ceiling (m)")
    x_min: typing.Optional[float] = _opt(None, lo=-1e5, hi=1e5, doc="geofence: least x (m)")
    x_max: typing.Optional[float] = _opt(None, lo=-1e5, hi=1e5, doc="geofence: largest x (m)")
    y_min: typing.Optional[float] = _opt(None, lo=-1e5, hi=1e5, doc="geofence: least y (m)")
    y_max: typing.Optional[float] = _opt(None, lo=-1e5, hi=1e5, doc="geofence: largest y (m)")
    v_max: typing.Optional[float] = _opt(None, lo=0.0, hi=1e3, lo_open=True,
                                         doc="speed limit |v| (m/s)")
    tilt_max: typing.Optional[float] = _opt(None, lo=0.0, hi=1.5, lo_open=True,
                                            doc="state tilt limit |roll|, |pitch| (rad)")
    weight: float = _opt(1e3, lo=0.0, hi=1e8, lo_open=True,
                         doc="l1 penalty per unit of violation (exact above the multipliers)")
    tolerance: float = _opt(0.01, lo=0.0, hi=10.0,
                            doc="violation (m, m/s, rad) above which a solution is reported")

    def rows(self) -> list:
        """The constraint rows as (name, state indices, lo, hi); lo/hi None = no side.
        The speed row is one (linearised) row on (vx, vy, vz)."""
        out = []
        for name, idx, lo, hi in (("x", (0,), self.x_min, self.x_max),
                                  ("y", (1,), self.y_min, self.y_max),
                                  ("z", (2,), self.z_min, self.z_max),
                                  ("roll", (3,), None if self.tilt_max is None else -self.tilt_max,
                                   self.tilt_max),
                                  ("pitch", (4,), None if self.tilt_max is None else -self.tilt_max,
                                   self.tilt_max),
                                  ("speed", (6, 7, 8), None, self.v_max)):
            if lo is not None or hi is not None:
                out.append((name, idx, lo, hi))
        return out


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
    observer: ObserverConfig
    onboard: OnboardConfig = field(default_factory=OnboardConfig)
    # Host simulation only (optional; generated code does not depend on them):
    plant: typing.Optional[PlantConfig] = None
    sensors: typing.Optional[SensorConfig] = None
    constraints: typing.Optional[ConstraintsConfig] = None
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
        for k in HOST_ONLY + ("constraints",):   # absent optional blocks are left out
            if d.get(k) is None:
                d.pop(k, None)
        if d["tracker"]["image_weight"] == 0.0:   # the default: the dict (and hash) of before
            d["tracker"].pop("image_weight")
        if d["onboard"].get("yaw_rate") is None:     # absent: the dict (and hash) of before
            d["onboard"].pop("yaw_rate", None)
        return d

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of the resolved config (no file path)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def codegen_hash(self) -> str:
        """SHA-256 of what generated code depends on: the config without its host-only
        blocks (:data:`HOST_ONLY`), so a plant change leaves ``generated/`` unchanged."""
        d = {k: v for k, v in self.to_dict().items() if k not in HOST_ONLY}
        blob = json.dumps(d, sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def require(self, block: str, what: str):
        """The optional block ``block`` (``plant``, ``sensors``), or a one-line
        :class:`ConfigError` saying that ``what`` needs it."""
        value = getattr(self, block)
        if value is None:
            raise ConfigError(f"{block}: missing key ({what} needs a {block}: block; config "
                              f"{self.source} has none, which only `tavn-gen build` accepts)")
        return value


#: Config blocks used only by the host simulation, not by generated code.
HOST_ONLY = ("plant", "sensors")


_NESTED = {"attitude": AttitudeGains}
_NESTED_ONBOARD = {"thrust_map": ThrustMapConfig, "yaw_rate": YawRateConfig}
_TOP = {"model": ModelConfig, "limits": LimitsConfig, "camera": CameraConfig,
        "constraints": ConstraintsConfig,
        "tracker": TrackerConfig, "planner": PlannerConfig, "plant": PlantConfig,
        "sensors": SensorConfig, "observer": ObserverConfig, "onboard": OnboardConfig}


def _range_text(md) -> str:
    lo, hi = md["lo"], md["hi"]
    left = "(" if md["lo_open"] else "["
    right = ")" if md["hi_open"] else "]"
    return f"{left}{lo:g}, {hi:g}{right}"


def _check_number(path, value, kind, md):
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"{path}: expected a number, got {show(value)}")
    if kind is int and not (isinstance(value, int) or float(value).is_integer()):
        raise ConfigError(f"{path}: expected an integer, got {show(value)}")
    v = int(value) if kind is int else float(value)
    if not math.isfinite(v):
        raise ConfigError(f"{path}: must be finite, got {show(value)}")
    lo, hi = md["lo"], md["hi"]
    bad = (v < lo or v > hi or (md["lo_open"] and v == lo) or (md["hi_open"] and v == hi))
    if bad:
        raise ConfigError(f"{path} = {show(value)} is out of range; allowed {_range_text(md)}")
    return v


def _check_list(path, value, md, kind=float):
    shape = md["length"]
    if shape == "var":
        if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ROTORS:
            raise ConfigError(f"{path}: expected a list of 1 to {MAX_ROTORS} numbers, got {value!r}")
        return tuple(_check_number(f"{path}[{i}]", v, kind, md) for i, v in enumerate(value))
    if shape == "rotors":
        if not isinstance(value, (list, tuple)) or not 1 <= len(value) <= MAX_ROTORS:
            raise ConfigError(f"{path}: expected a list of 1 to {MAX_ROTORS} rotor mappings "
                              f"(position, direction[, k_f, k_m]), got {value!r}")
        return tuple(_build(RotorConfig, r, f"{path}[{i}]") for i, r in enumerate(value))
    if isinstance(shape, int):
        if not isinstance(value, (list, tuple)) or len(value) != shape:
            raise ConfigError(f"{path}: expected a list of {shape} numbers, got {show(value)}")
        return tuple(_check_number(f"{path}[{i}]", v, kind, md) for i, v in enumerate(value))
    rows, cols = shape
    if not isinstance(value, (list, tuple)) or len(value) != rows:
        raise ConfigError(f"{path}: expected a {rows}x{cols} matrix (list of rows), got {show(value)}")
    return tuple(_check_list(f"{path}[{i}]", r, dict(md, length=cols)) for i, r in enumerate(value))


def _build(cls, data, path):
    if not isinstance(data, dict):
        raise ConfigError(f"{path or 'top level'}: expected a mapping of keys, got {show(data)}")
    hints = typing.get_type_hints(cls)
    fields = [f for f in dataclasses.fields(cls) if f.name != "source"]
    names = {f.name for f in fields}
    unknown = sorted((k for k in data if k not in names), key=str)
    if unknown:
        raise ConfigError(f"{path}.{cut(unknown[0])}: unknown key (allowed: {', '.join(sorted(names))})")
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
        if sub is not None and v is None and f.default is None:
            out[f.name] = None                     # an optional block given as null: absent
        elif sub is not None:
            out[f.name] = _build(sub, v, p)
        elif hint is str or hint == typing.Optional[str]:
            if v is None and f.default is None:
                out[f.name] = None
                continue
            if not isinstance(v, str) or not v:
                raise ConfigError(f"{p}: expected a non-empty string, got {show(v)}")
            out[f.name] = v
        elif f.metadata.get("length") is not None:
            if v is None and f.default is None:
                out[f.name] = None
            else:
                kind = int if f.name in ("rotor_directions", "direction") else float
                out[f.name] = _check_list(p, v, f.metadata, kind)
        elif v is None and f.default is None:
            out[f.name] = None
        else:
            out[f.name] = _check_number(p, v, int if hint is int else float, f.metadata)
    return cls(**out)


def _validate(cfg: Config) -> None:
    import re
    if not re.fullmatch(r"[a-z][a-z0-9_]{0,15}", cfg.prefix):
        raise ConfigError(f"prefix = {show(cfg.prefix)}: must match [a-z][a-z0-9_]{{0,15}} "
                          "(a C identifier prefix)")
    if not re.fullmatch(r"[A-Za-z0-9_\-]{1,64}", cfg.name):
        raise ConfigError(f"name = {show(cfg.name)}: allowed characters are letters, digits, _ and -")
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
    _validate_onboard(cfg)
    if cfg.constraints is not None:
        _validate_constraints(cfg.constraints)
    if cfg.plant is not None:
        _validate_plant(cfg)


def _validate_plant(cfg: Config) -> None:
    pc = cfg.plant
    given = [k for k in ("frame", "rotors", "rotor_angles_deg") if getattr(pc, k) is not None]
    if len(given) != 1:
        raise ConfigError("plant: give the rotor layout by exactly one of frame (with "
                          "arm_length), rotors, or rotor_angles_deg + rotor_directions (with "
                          f"arm_length); got {', '.join(given) or 'none'}")
    if pc.frame is not None and pc.frame not in FRAMES:
        raise ConfigError(f"plant.frame = {pc.frame!r}: allowed {', '.join(FRAMES)}")
    if pc.rotors is None and pc.arm_length is None:
        raise ConfigError(f"plant.arm_length: missing key (needed with plant.{given[0]})")
    if pc.rotors is not None and pc.arm_length is not None:
        raise ConfigError("plant.arm_length: not used with plant.rotors (hub positions); remove it")
    if (pc.rotor_angles_deg is None) != (pc.rotor_directions is None):
        raise ConfigError("plant.rotor_angles_deg and plant.rotor_directions go together")
    if pc.rotor_angles_deg is not None and len(pc.rotor_angles_deg) != len(pc.rotor_directions):
        raise ConfigError(f"plant.rotor_directions: {len(pc.rotor_directions)} entries, "
                          f"plant.rotor_angles_deg has {len(pc.rotor_angles_deg)}")
    for i, d in enumerate(pc.rotor_directions or ()):
        if d not in (-1, 1):
            raise ConfigError(f"plant.rotor_directions[{i}] = {d!r}: allowed values are -1 or 1")
    for i, r in enumerate(pc.rotors or ()):
        if r.direction not in (-1, 1):
            raise ConfigError(f"plant.rotors[{i}].direction = {r.direction!r}: allowed -1 or 1")
    rotors = pc.rotor_list()
    A = np.vstack([[1.0] * len(rotors), [p[1] for p, *_ in rotors], [-p[0] for p, *_ in rotors],
                   [-d * km for _, d, _, km in rotors]])
    if np.linalg.matrix_rank(A) < 4:
        raise ConfigError(f"plant: the {len(rotors)}-rotor layout cannot command thrust and "
                          "three torques independently (allocation rank < 4): check the rotor "
                          "positions, directions and k_m")
    hover_max = sum(kf for *_, kf, _ in rotors) * pc.omega_max ** 2 / pc.mass
    if hover_max <= cfg.model.g:
        raise ConfigError(f"plant: max thrust {hover_max:.2f} m/s² cannot hover at g = {cfg.model.g}"
                          " (raise plant.k_f or plant.omega_max, or lower plant.mass)")


def _validate_constraints(c: ConstraintsConfig) -> None:
    for lo_name, hi_name in (("x_min", "x_max"), ("y_min", "y_max"), ("z_min", "z_max")):
        lo, hi = getattr(c, lo_name), getattr(c, hi_name)
        if lo is not None and hi is not None and not lo < hi:
            raise ConfigError(f"constraints.{lo_name} = {lo!r} must be < constraints.{hi_name} "
                              f"= {hi!r}")
    if not c.rows():
        raise ConfigError("constraints: no bound given (allowed keys: x_min, x_max, y_min, "
                          "y_max, z_min, z_max, v_max, tilt_max; leave the block out for none)")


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


class _StrictLoader(yaml.SafeLoader):
    """PyYAML's safe loader with the caps above checked while composing (before any
    Python object is built) and duplicate mapping keys refused."""

    def __init__(self, stream, kind: str, source: str):
        super().__init__(stream)
        self._kind, self._source, self._depth = kind, source, 0

    def _fail(self, what: str, mark=None):
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise ConfigError(f"{self._kind} {self._source}: {what}{where}")

    def compose_node(self, parent, index):
        self._depth += 1
        try:
            if self._depth > YAML_MAX_DEPTH:
                self._fail(f"nested deeper than {YAML_MAX_DEPTH} levels",
                           self.peek_event().start_mark)
            return super().compose_node(parent, index)
        finally:
            self._depth -= 1

    def check_composed(self, root) -> None:
        """Refuse duplicate keys (naming the key path) and more than YAML_MAX_NODES values
        after alias expansion (a recursive alias counts as infinitely many)."""
        sizes: dict = {}

        def size(node, path):
            key = id(node)
            if key in sizes:
                if sizes[key] is None:
                    self._fail(f"{path or 'top level'}: recursive alias", node.start_mark)
                return sizes[key]
            sizes[key] = None
            n = 1
            if isinstance(node, yaml.MappingNode):
                seen = set()
                for k, v in node.value:
                    name = k.value if isinstance(k, yaml.ScalarNode) else None
                    kp = f"{path}.{name}" if path else str(name)
                    if name is not None:
                        if (k.tag, name) in seen:
                            self._fail(f"{cut(kp)}: duplicate key", k.start_mark)
                        seen.add((k.tag, name))
                    n += size(k, kp) + size(v, kp)
            elif isinstance(node, yaml.SequenceNode):
                for i, v in enumerate(node.value):
                    n += size(v, f"{path}[{i}]")
            if n > YAML_MAX_NODES:
                self._fail(f"{path or 'top level'}: more than {YAML_MAX_NODES} values "
                           "(after expanding aliases)", node.start_mark)
            sizes[key] = n
            return n

        size(root, "")


def parse_yaml(text: str, kind: str, source: str):
    """The YAML ``text`` as Python data, or :class:`ConfigError` (one line naming
    ``kind`` and ``source``) for invalid YAML, a duplicate key, or text beyond the caps."""
    if len(text) > YAML_MAX_BYTES:
        raise ConfigError(f"{kind} {source}: {len(text)} characters; allowed at most "
                          f"{YAML_MAX_BYTES}")
    loader = _StrictLoader(text, kind, source)
    try:
        root = loader.get_single_node()
        if root is None:
            return None
        loader.check_composed(root)
        return loader.construct_document(root)
    except yaml.YAMLError as e:
        raise ConfigError(f"{kind} {source}: not valid YAML ({cut(e)})") from None
    finally:
        loader.dispose()


def _read_text(p: Path, kind: str) -> str:
    """The UTF-8 text of file ``p``; an unreadable or non-UTF-8 file is a ConfigError."""
    try:
        size = p.stat().st_size
        if size > YAML_MAX_BYTES:
            raise ConfigError(f"{kind} {p}: {size} bytes; allowed at most {YAML_MAX_BYTES}")
        raw = p.read_bytes()
    except OSError as e:
        raise ConfigError(f"{kind} {p}: cannot read ({e.strerror or type(e).__name__})") from None
    try:
        return raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise ConfigError(f"{kind} {p}: not UTF-8 text (byte 0x{raw[e.start]:02x} at offset "
                          f"{e.start})") from None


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
            raise ConfigError(f"{kind}: no such file {show(str(p))} (built-in {kind}s: "
                              f"{', '.join(names)})")
        text = _read_text(p, kind)
        source = str(p)
    return parse_yaml(text, kind, source), source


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


def check_tf(t_f, name: str = "t_f", error: type = ConfigError) -> float:
    """A final time as a float in [PLANNER_TF_MIN, PLANNER_TF_MAX] s, else ``error`` (a
    ValueError subclass) naming ``name`` and the range: the one t_f check of every entry
    (CLI options, scenarios, PBVS, planner, flights, experiments, sweeps)."""
    ok = not isinstance(t_f, bool) and isinstance(t_f, (int, float, np.integer, np.floating))
    if not (ok and math.isfinite(t_f) and PLANNER_TF_MIN <= t_f <= PLANNER_TF_MAX):
        shown = t_f.item() if isinstance(t_f, np.generic) else t_f
        raise error(f"{name} = {cut(repr(shown))} is out of range; allowed "
                    f"[{PLANNER_TF_MIN:g}, {PLANNER_TF_MAX:g}] s")
    return float(t_f)
