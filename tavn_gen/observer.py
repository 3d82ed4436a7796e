"""Disturbance observer: the NumPy reference Kalman filter and a ctypes wrapper of the C one.

The filter (``templates/c/tavn_observer.c``, the one that flies) estimates the external
force per unit mass f_ext (m/s², a random walk) from the measured position and velocity,
as the mav_control_rw KF disturbance observer does.  State z = [p, v, d] (9); per period
dt, with the controller model's nominal acceleration at the measured attitude and
velocity and the applied thrust T,

    a_nom = R(φ,θ,ψ)(T e3 − T K_drag Rᵀ v) + g
    p⁺ = p + dt v + dt²/2 (a_nom + d),  v⁺ = v + dt (a_nom + d),  d⁺ = d,
    Q = diag(0, q_vel² dt I, q_force² dt I),   measurement y = [p, v], R = diag(r_pos², r_vel²).

After each measurement update |d| is clamped to ``f_max``.  :class:`ReferenceObserver`
is written independently (full 9×9 matrices, NumPy); :class:`CObserver` calls the C code.
"""
from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from .config import Config
from .rotations import euler_to_R

OK = 0
# the observer's own range of the shared status table (tavn_status.h)
STATUS_NAMES = {0: "ok", -101: "null", -102: "nonfinite", -103: "params", -104: "not_initialised",
                -106: "input_range", -107: "corrupt", 101: "numeric"}

PARAM_FIELDS = ("dt", "g", "drag_kd", "q_vel", "q_force", "r_pos", "r_vel",
                "init_std_pos", "init_std_vel", "init_std_force", "f_max")


class ObserverError(RuntimeError):
    """A C observer call returned an error status."""

    def __init__(self, call: str, status: int, message: str):
        super().__init__(f"{call}: status {status} ({message})")
        self.status = status


def observer_params(cfg: Config, **overrides) -> dict:
    """The observer parameters of a config (model K_D and g, the ``observer:`` section)."""
    o = cfg.observer
    p = dict(dt=o.dt, g=cfg.model.g, drag_kd=cfg.model.drag_kd, q_vel=o.q_vel,
             q_force=o.q_force, r_pos=o.r_pos, r_vel=o.r_vel, init_std_pos=o.init_std_pos,
             init_std_vel=o.init_std_vel, init_std_force=o.init_std_force, f_max=o.f_max)
    for k, v in overrides.items():
        if k not in p:
            raise ValueError(f"observer_params: unknown parameter {k!r} (allowed: {', '.join(p)})")
        p[k] = float(v)
    return p


def nominal_acceleration(att, v, thrust: float, drag_kd: float, g: float) -> np.ndarray:
    """a_nom = R (T e3 − T K_drag Rᵀ v) + g of the controller model (f_ext excluded)."""
    R = euler_to_R(*att)
    K = np.diag([drag_kd, drag_kd, 0.0])
    return R @ (thrust * np.array([0.0, 0.0, 1.0]) - thrust * K @ R.T @ np.asarray(v, float)) \
        + np.array([0.0, 0.0, -g])


class ReferenceObserver:
    """NumPy reference of the disturbance observer (9×9 matrices, Joseph update)."""

    def __init__(self, params: dict):
        self.p = dict(params)
        dt = self.p["dt"]
        I3, Z3 = np.eye(3), np.zeros((3, 3))
        self.F = np.block([[I3, dt * I3, 0.5 * dt * dt * I3], [Z3, I3, dt * I3], [Z3, Z3, I3]])
        self.G = np.vstack([0.5 * dt * dt * I3, dt * I3, Z3])
        self.Q = np.diag(np.r_[np.zeros(3), np.full(3, self.p["q_vel"] ** 2 * dt),
                               np.full(3, self.p["q_force"] ** 2 * dt)])
        self.H = np.hstack([np.eye(6), np.zeros((6, 3))])
        self.Rm = np.diag(np.r_[np.full(3, self.p["r_pos"] ** 2), np.full(3, self.p["r_vel"] ** 2)])
        self.z = np.zeros(9)
        self.P = np.zeros((9, 9))
        self.att = np.zeros(3)
        self.v_meas = np.zeros(3)
        self.clamped = False

    def reset(self, x_meas) -> None:
        x = np.asarray(x_meas, float)
        self.z = np.r_[x[0:3], x[6:9], np.zeros(3)]
        self.P = np.diag(np.r_[np.full(3, self.p["init_std_pos"] ** 2),
                               np.full(3, self.p["init_std_vel"] ** 2),
                               np.full(3, self.p["init_std_force"] ** 2)])
        self.att, self.v_meas = x[3:6].copy(), x[6:9].copy()

    def update(self, x_meas) -> None:
        x = np.asarray(x_meas, float)
        y = np.r_[x[0:3], x[6:9]]
        S = self.H @ self.P @ self.H.T + self.Rm
        K = np.linalg.solve(S, self.H @ self.P).T
        z = self.z + K @ (y - self.H @ self.z)
        A = np.eye(9) - K @ self.H
        self.P = A @ self.P @ A.T + K @ self.Rm @ K.T
        n = np.linalg.norm(z[6:9])
        self.clamped = bool(n > self.p["f_max"])
        if self.clamped:
            z[6:9] *= self.p["f_max"] / n
        self.z = z
        self.att, self.v_meas = x[3:6].copy(), x[6:9].copy()

    def predict(self, u) -> None:
        a = nominal_acceleration(self.att, self.v_meas, float(u[3]), self.p["drag_kd"], self.p["g"])
        self.z = self.F @ self.z + self.G @ a
        self.P = self.F @ self.P @ self.F.T + self.Q

    @property
    def force(self) -> np.ndarray:
        return self.z[6:9].copy()


class _Params(ctypes.Structure):
    _fields_ = [(name, ctypes.c_double) for name in PARAM_FIELDS]


def compile_standalone(out_dir: str | Path, cc: str = "gcc") -> Path:
    """Compile ``templates/c/tavn_observer.c`` alone into a shared library (tests, tools)."""
    import subprocess
    src_dir = Path(__file__).resolve().parent.parent / "templates" / "c"
    if not (src_dir / "tavn_observer.c").is_file():
        from importlib import resources
        src_dir = Path(str(resources.files("tavn_gen.templates.c")))
    out = Path(out_dir) / "libtavn_observer.so"
    cmd = [cc, "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2", "-fPIC", "-shared",
           f"-I{src_dir}", str(src_dir / "tavn_observer.c"), "-o", str(out), "-lm"]
    res = subprocess.run(cmd, capture_output=True, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"compiling tavn_observer.c failed:\n{res.stderr}")
    return out


class CObserver:
    """The C observer through ctypes; ``lib`` is a CDLL or a library path, ``prefix`` the C prefix."""

    def __init__(self, lib, params: dict, prefix: str = "tavn"):
        self.lib = lib if isinstance(lib, ctypes.CDLL) else ctypes.CDLL(str(lib))
        self.prefix = prefix
        f = self._fn
        f("struct_size").restype = ctypes.c_ulong
        f("struct_size").argtypes = []
        f("status_string").restype = ctypes.c_char_p
        f("status_string").argtypes = [ctypes.c_int]
        dp = ctypes.POINTER(ctypes.c_double)
        for name, args in (("init", [ctypes.c_void_p, ctypes.POINTER(_Params)]),
                           ("reset", [ctypes.c_void_p, dp]), ("update", [ctypes.c_void_p, dp]),
                           ("predict", [ctypes.c_void_p, dp]), ("force", [ctypes.c_void_p, dp]),
                           ("state", [ctypes.c_void_p, dp, dp])):
            f(name).restype = ctypes.c_int
            f(name).argtypes = args
        self._buf = ctypes.create_string_buffer(int(f("struct_size")()))
        self._ptr = ctypes.cast(self._buf, ctypes.c_void_p)
        self._z = (ctypes.c_double * 9)()
        self._cov = (ctypes.c_double * 81)()
        self._f = (ctypes.c_double * 3)()
        missing = [k for k in PARAM_FIELDS if k not in params]
        if missing:
            raise ValueError(f"CObserver: missing parameter(s) {', '.join(missing)}")
        self._check("init", f("init")(self._ptr, ctypes.byref(_Params(**{k: float(params[k])
                                                                          for k in PARAM_FIELDS}))))

    def _fn(self, name):
        return getattr(self.lib, f"{self.prefix}_observer_{name}")

    def status_string(self, status: int) -> str:
        return self._fn("status_string")(int(status)).decode()

    def _check(self, call, status):
        if status != OK:
            raise ObserverError(f"{self.prefix}_observer_{call}", status, self.status_string(status))
        return status

    @staticmethod
    def _arr(values, n):
        a = np.ascontiguousarray(values, dtype=float)
        if a.shape != (n,):
            raise ValueError(f"expected {n} values, got shape {a.shape}")
        return a, a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))

    def reset(self, x_meas) -> int:
        a, p = self._arr(x_meas, 9)
        return self._check("reset", self._fn("reset")(self._ptr, p))

    def update(self, x_meas, raise_on_error: bool = True) -> int:
        """Measurement update; returns the C status (raises on error unless told not to)."""
        a, p = self._arr(x_meas, 9)
        st = self._fn("update")(self._ptr, p)
        return self._check("update", st) if raise_on_error else st

    def predict(self, u, raise_on_error: bool = True) -> int:
        a, p = self._arr(u, 4)
        st = self._fn("predict")(self._ptr, p)
        return self._check("predict", st) if raise_on_error else st

    @property
    def force(self) -> np.ndarray:
        self._check("force", self._fn("force")(self._ptr, self._f))
        return np.array(self._f[:])

    def state(self) -> tuple[np.ndarray, np.ndarray]:
        """(z, covariance 9×9)."""
        self._check("state", self._fn("state")(self._ptr, self._z, self._cov))
        return np.array(self._z[:]), np.array(self._cov[:]).reshape(9, 9)

    def raw_bytes(self) -> bytes:
        """The whole C struct, to prove a rejected call left it untouched."""
        return bytes(self._buf.raw)
