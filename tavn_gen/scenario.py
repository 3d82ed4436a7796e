"""Flight scenarios: YAML files loaded into validated, frozen dataclasses.

A scenario fixes what a flight or an experiment needs besides the vehicle config:
the start state, the target (an AprilTag on a wall), the desired view d_T^C, the
detection noise on the goal (the paper's w ∈ R⁴ on x, y, z, yaw), the sensor-noise
scale, wind and external-force disturbances, and the final times an experiment
sweeps.  Validation follows :mod:`tavn_gen.config`: a missing or unknown key, a
wrong type or a value out of range raises :class:`~tavn_gen.config.ConfigError`
naming the key path, the value and the allowed range.

The built-in ``paper-sim`` (``tavn_gen/scenarios/paper-sim.yaml``) is docs/design.md §6.

Moving targets (beyond the paper): ``target.velocity`` (m/s, world) and
``target.yaw_rate`` (rad/s), both default 0, move the tag at constant velocity from
``position`` / ``facing_yaw`` at t = 0 (:meth:`Scenario.target_at`,
:meth:`Scenario.facing_at`, :meth:`Scenario.goal_at`).  A static target's resolved
dict (and so its hash) does not list them, so existing scenarios keep their hashes.
The built-in ``moving-target`` is paper-sim with the tag driving sideways.
"""
from __future__ import annotations

import dataclasses
import hashlib
import json
import math
from dataclasses import dataclass, field
from importlib import resources
from pathlib import Path

import numpy as np
import yaml

from .camera import Camera
from .config import (NX, Config, ConfigError, _build, _check_list, _check_number, _f, _opt,
                     check_tf,
                     builtin_yaml_names, cut, read_yaml, show)
from .goal import goal_pose, goal_state

_HALF_PI = math.pi / 2


@dataclass(frozen=True)
class TargetSpec:
    """The tag: centre in the world, yaw of its outward normal, black-square size, id."""
    position: tuple = _f(-1e4, 1e4, length=3, doc="tag centre in the world (m)")
    facing_yaw: float = _f(-10.0, 10.0, doc="yaw of the tag's outward normal (rad)")
    size: float = _opt(1.0, lo=0.0, hi=100.0, lo_open=True, doc="black square side (m)")
    tag_id: int = _opt(0, lo=0, hi=586, doc="AprilTag 36h11 id")
    velocity: tuple = _opt((0.0, 0.0, 0.0), lo=-100.0, hi=100.0, length=3,
                           doc="constant velocity of the tag from t = 0 (m/s, world)")
    yaw_rate: float = _opt(0.0, lo=-10.0, hi=10.0, doc="constant rate of facing_yaw (rad/s)")

    @property
    def moving(self) -> bool:
        return any(v != 0.0 for v in self.velocity) or self.yaw_rate != 0.0


@dataclass(frozen=True)
class DetectionNoise:
    """Standard deviations of the goal perturbation w (white, per trial)."""
    position_std: tuple = _opt((0.0, 0.0, 0.0), lo=0.0, hi=10.0, length=3,
                               doc="std of w_x, w_y, w_z (m)")
    yaw_std: float = _opt(0.0, lo=0.0, hi=1.0, doc="std of w_yaw (rad)")

    @property
    def std(self) -> np.ndarray:
        """(σ_x, σ_y, σ_z, σ_yaw)."""
        return np.array([*self.position_std, self.yaw_std], dtype=float)


@dataclass(frozen=True)
class Wind:
    """Wind velocity in the world: mean plus a first-order Gauss-Markov gust."""
    mean: tuple = _opt((0.0, 0.0, 0.0), lo=-100.0, hi=100.0, length=3, doc="m/s, world")
    gust_std: float = _opt(0.0, lo=0.0, hi=50.0, doc="stationary std of each gust axis (m/s)")
    gust_tau: float = _opt(1.0, lo=0.0, hi=1e4, lo_open=True, doc="gust correlation time (s)")


@dataclass(frozen=True)
class ExternalForce:
    """External force on the vehicle in the world: constant plus a Gauss-Markov gust."""
    constant: tuple = _opt((0.0, 0.0, 0.0), lo=-1e3, hi=1e3, length=3, doc="N, world")
    gust_std: float = _opt(0.0, lo=0.0, hi=1e3, doc="stationary std of each axis (N)")
    gust_tau: float = _opt(1.0, lo=0.0, hi=1e4, lo_open=True, doc="correlation time (s)")


DETECTORS = ("model", "camera")   # goal noise w as in the paper | rendered tag + OpenCV

_NESTED = {"target": TargetSpec, "detection_noise": DetectionNoise, "wind": Wind,
           "external_force": ExternalForce}


@dataclass(frozen=True)
class Scenario:
    """One validated scenario; see ``tavn_gen/scenarios/paper-sim.yaml``."""
    name: str
    start: tuple                      # x0, the 9-state [p, roll, pitch, yaw, v]
    target: TargetSpec
    desired_view: tuple               # d_T^C (m), z > 0
    t_f_values: tuple                 # final times an experiment sweeps (s)
    detection_noise: DetectionNoise = DetectionNoise()
    sensor_noise_scale: float = 1.0
    wind: Wind = Wind()
    external_force: ExternalForce = ExternalForce()
    extra_time: float = 3.0
    trials: int = 10
    detector: str = "model"           # "model": goal noise w (the paper); "camera": rendered tag + OpenCV
    source: str = field(default="<dict>", compare=False)

    @property
    def x0(self) -> np.ndarray:
        """The start state as a 9-array."""
        return np.array(self.start, dtype=float)

    @property
    def target_world(self) -> np.ndarray:
        """The true tag centre in the world at t = 0."""
        return np.array(self.target.position, dtype=float)

    @property
    def moving(self) -> bool:
        """True when the tag has a nonzero velocity or yaw rate."""
        return self.target.moving

    def target_at(self, t) -> np.ndarray:
        """True tag centre at time(s) t: (3,) for a scalar, (M, 3) for an array."""
        tq = np.asarray(t, dtype=float)
        v = np.array(self.target.velocity, dtype=float)
        return self.target_world + tq[..., None] * v

    def facing_at(self, t):
        """True facing yaw (not wrapped) at time(s) t."""
        return self.target.facing_yaw + np.asarray(t, dtype=float) * self.target.yaw_rate

    def goal_at(self, cfg: Config, t: float) -> np.ndarray:
        """The noise-free (moving) goal 9-state at time t: eq. 3 with the true tag at t,
        moving with it (velocity of the goal point; level).  Equals :meth:`nominal_goal`
        at every t for a static target."""
        cam = Camera.from_config(cfg)
        P, psi = self.target_at(t), float(self.facing_at(t))
        p, yaw = goal_pose(cam, P, psi, self.desired_view)
        x = goal_state(p, yaw)
        if self.moving:
            x[6:9] = goal_velocity(cam, yaw, self.desired_view, self.target.velocity,
                                   self.target.yaw_rate)
        return x

    def nominal_goal(self, cfg: Config) -> np.ndarray:
        """The noise-free goal 9-state (eq. 3 with the true target)."""
        cam = Camera.from_config(cfg)
        p, yaw = goal_pose(cam, self.target_world, self.target.facing_yaw, self.desired_view)
        return goal_state(p, yaw)

    def goal(self, cfg: Config, rng: np.random.Generator | None = None
             ) -> tuple[np.ndarray, np.ndarray]:
        """(x_goal, target_world): the detected goal 9-state and the true tag centre.

        With ``rng`` None the goal is noise-free; otherwise one draw
        ``w = rng.normal(0, σ)`` (σ = detection_noise.std, 4 values) is added to the
        goal's x, y, z, yaw.  The target returned is the true tag centre at t = 0 (a
        moving target moves on from there, :meth:`target_at`).
        """
        x_goal = self.nominal_goal(cfg)
        if rng is not None:
            w = rng.normal(0.0, 1.0, 4) * self.detection_noise.std
            x_goal[[0, 1, 2, 5]] += w
        return x_goal, self.target_world

    def nominal_speed(self, x_goal, t_f: float) -> float:
        """s_nom = L1 distance between start and goal positions / t_f (docs/design.md §4)."""
        t_f = check_tf(t_f, "t_f")
        dp = np.abs(np.asarray(x_goal, float)[:3] - self.x0[:3]).sum()
        return float(dp / t_f)

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d.pop("source")
        if self.detector == "model":   # the default: the dict (and hash) of before detectors
            d.pop("detector")
        if not self.target.moving:     # static: the dict (and hash) of before moving targets
            d["target"].pop("velocity")
            d["target"].pop("yaw_rate")
        return d

    def hash(self) -> str:
        """SHA-256 of the canonical JSON of the resolved scenario (no file path)."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()


def goal_velocity(camera: Camera, goal_yaw: float, d_T_C, velocity, yaw_rate: float
                  ) -> np.ndarray:
    """Velocity of the eq. 3 goal point p_goal = P − Rz(ψ_g) c (c = p_CB + R_BC d_T^C)
    when the tag moves at ``velocity`` and turns at ``yaw_rate``:
    ṗ_goal = Ṗ − ψ̇ · dRz/dψ(ψ_g) c."""
    c = camera.p_cb + camera.R_bc @ np.asarray(d_T_C, float)
    s, co = math.sin(goal_yaw), math.cos(goal_yaw)
    dRz_c = np.array([-s * c[0] - co * c[1], co * c[0] - s * c[1], 0.0])
    return np.asarray(velocity, float) - float(yaw_rate) * dRz_c


def from_dict(data: dict, source: str = "<dict>") -> Scenario:
    """Build and validate a :class:`Scenario` from a plain mapping."""
    if not isinstance(data, dict):
        raise ConfigError(f"scenario: expected a mapping of keys, got {show(data)}")
    names = [f.name for f in dataclasses.fields(Scenario) if f.name != "source"]
    unknown = sorted((k for k in data if k not in names), key=str)
    if unknown:
        raise ConfigError(f"{cut(unknown[0])}: unknown key (allowed: {', '.join(sorted(names))})")
    for req in ("name", "start", "target", "desired_view", "t_f_values"):
        if req not in data:
            raise ConfigError(f"{req}: missing key")
    out: dict = {}
    name = data["name"]
    if not isinstance(name, str) or not name or len(name) > 64 or not all(
            c.isalnum() or c in "_-" for c in name):
        raise ConfigError(f"name = {show(name)}: expected 1-64 letters, digits, _ or -")
    out["name"] = name
    start = _check_list("start", data["start"], dict(lo=-1e4, hi=1e4, lo_open=False,
                                                     hi_open=False, length=NX))
    for i, key in ((3, "roll"), (4, "pitch")):
        if not abs(start[i]) < _HALF_PI:
            raise ConfigError(f"start[{i}] ({key}) = {start[i]!r} is out of range; "
                              f"allowed (-{_HALF_PI:g}, {_HALF_PI:g})")
    out["start"] = start
    d = _check_list("desired_view", data["desired_view"], dict(lo=-1e3, hi=1e3, lo_open=False,
                                                               hi_open=False, length=3))
    if not d[2] > 0:
        raise ConfigError(f"desired_view[2] = {d[2]!r} is out of range; allowed (0, 1000] "
                          "(the target must be in front of the camera)")
    out["desired_view"] = d
    tfs = data["t_f_values"]
    if not isinstance(tfs, (list, tuple)) or not tfs:
        raise ConfigError(f"t_f_values: expected a non-empty list of numbers, got {show(tfs)}")
    out["t_f_values"] = tuple(check_tf(v, f"t_f_values[{i}]") for i, v in enumerate(tfs))
    for key, cls in _NESTED.items():
        if key in data:
            out[key] = _build(cls, data[key], key)
    if "sensor_noise_scale" in data:
        out["sensor_noise_scale"] = _check_number(
            "sensor_noise_scale", data["sensor_noise_scale"], float,
            dict(lo=0.0, hi=100.0, lo_open=False, hi_open=False))
    if "extra_time" in data:
        out["extra_time"] = _check_number("extra_time", data["extra_time"], float,
                                          dict(lo=0.0, hi=1e3, lo_open=False, hi_open=False))
    if "trials" in data:
        out["trials"] = _check_number("trials", data["trials"], int,
                                      dict(lo=1, hi=100000, lo_open=False, hi_open=False))
    if "detector" in data:
        if data["detector"] not in DETECTORS:
            raise ConfigError(f"detector = {show(data['detector'])}: allowed "
                              f"{', '.join(repr(d) for d in DETECTORS)}")
        out["detector"] = data["detector"]
    return Scenario(**out, source=source)


def builtin_names() -> list[str]:
    return builtin_yaml_names("tavn_gen.scenarios")


def load_scenario(name_or_path: str | Path = "paper-sim") -> Scenario:
    """Load a scenario file, or a built-in scenario by name (default ``paper-sim``)."""
    data, source = read_yaml(name_or_path, "tavn_gen.scenarios", "scenario")
    return from_dict(data, source)


def default_dict(name: str = "paper-sim") -> dict:
    """A built-in scenario as a plain mapping (for tests and user copies)."""
    return yaml.safe_load(resources.files("tavn_gen.scenarios").joinpath(f"{name}.yaml").read_text())
