"""ctypes binding of a built ``lib<prefix>.so`` (no compile step at import).

:class:`Tracker` wraps the RTI tracker, :class:`QP` the Riccati QP solver and
:class:`ModelFunction` any CasADi-generated model function.  A non-zero C status
raises :class:`TrackerError`, which carries the status code and its C string.
"""
from __future__ import annotations

import ctypes
import json
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

OK = 0
QP_MAX_ITER = 1
QP_SINGULAR = 2
QP_TERMINAL_SINGULAR = 3
NONFINITE_RESULT = 4
MODEL_ERROR = 5
ERR_NULL = -1
ERR_RANGE = -2
ERR_NONFINITE_INPUT = -3
ERR_NOT_INITIALIZED = -4
ERR_ARGUMENT = -5
ERR_INPUT_RANGE = -6
ERR_TARGET_BEHIND = -7
PLANNER_TARGET_LOST = 6
PLANNER_LINESEARCH = 7
PLANNER_MAX_ITER = 8
PLANNER_CUT_SHORT = 9
PLANNER_STATE_VIOLATION = 11   # converged, a soft state constraint violated beyond its tolerance
PLANNER_CUT_SHORT_FALLBACK = 10
TRACKER_STATE_VIOLATION = 12   # the tracker's plan violates a soft state constraint (u0 applied)

_D = ctypes.POINTER(ctypes.c_double)
_NULL = ctypes.cast(None, _D)


class TrackerError(RuntimeError):
    """A C call returned a non-zero status; ``u0`` holds the safe command when there is one."""

    def __init__(self, call: str, status: int, message: str, u0=None):
        super().__init__(f"{call}: status {status}: {message}")
        self.call = call
        self.status = status
        self.message = message
        self.u0 = u0


def _vec(a, n: int, name: str):
    a = np.ascontiguousarray(a, dtype=float).ravel()
    if a.size != n:
        raise ValueError(f"{name}: expected {n} values, got {a.size}")
    return a


def _ptr(a: np.ndarray):
    return a.ctypes.data_as(_D)


class Library:
    """A built generated folder: the shared library and its manifest."""

    def __init__(self, path):
        path = Path(path)
        folder = path if path.is_dir() else path.parent
        manifests = sorted(folder.glob("*_manifest.json"))
        if not manifests:
            raise FileNotFoundError(f"no *_manifest.json in {folder}")
        self.manifest = json.loads(manifests[0].read_text())
        self.prefix = self.manifest["prefix"]
        so = path if path.is_file() else folder / self.manifest["library"]["shared"]
        if not so.is_file():
            raise FileNotFoundError(f"{so} not found: run `make` in {folder} "
                                    "(or `tavn-gen build --build`)")
        self.path = so
        self.folder = folder
        self.lib = ctypes.CDLL(str(so))
        self.nx = int(self.manifest["nx"])
        self.nu = int(self.manifest["nu"])
        f = self.fn("status_string")
        f.restype = ctypes.c_char_p
        f.argtypes = [ctypes.c_int]

    def fn(self, name: str):
        return getattr(self.lib, f"{self.prefix}_{name}")

    def status_string(self, status: int) -> str:
        return self.fn("status_string")(int(status)).decode()

    def check(self, call: str, status: int, u0=None) -> int:
        if status != OK:
            raise TrackerError(call, status, self.status_string(status), u0)
        return status


def _lib(lib) -> Library:
    return lib if isinstance(lib, Library) else Library(lib)


class Tracker:
    """The generated RTI NMPC tracker; the C struct lives in a Python-owned buffer."""

    def __init__(self, lib):
        self.L = _lib(lib)
        L, p = self.L, self.L.prefix
        self.nx, self.nu = L.nx, L.nu
        self.N = int(L.manifest["tracker"]["N"])
        self.dt = float(L.manifest["tracker"]["dt"])
        size = L.fn("tracker_sizeof")()
        self.sizeof = size
        self._buf = (ctypes.c_double * (size // 8 + 1))()
        self._t = ctypes.cast(self._buf, ctypes.c_void_p)
        vp, ip = ctypes.c_void_p, ctypes.c_int
        sig = {"init": [vp], "set_reference": [vp, ip, _D, _D], "set_disturbance": [vp, _D],
               "preparation": [vp], "feedback": [vp, _D, _D], "step": [vp, _D, _D],
               "shift": [vp], "get_solution": [vp, ip, _D, _D], "set_guess": [vp, ip, _D, _D],
               "qp_info": [vp, ctypes.POINTER(ip), ctypes.POINTER(ip)]}
        self._f = {}
        for name, args in sig.items():
            f = getattr(L.lib, f"{p}_tracker_{name}")
            f.argtypes = args
            f.restype = ctypes.c_int
            self._f[name] = f
        f = getattr(L.lib, f"{p}_tracker_set_target", None)   # absent in older builds
        if f is not None:
            f.argtypes, f.restype = [vp, _D], ctypes.c_int
            self._f["set_target"] = f
        self.image_weight = float(L.manifest["tracker"].get("image", {}).get("weight", 0.0))
        self.init()

    @property
    def backtracks(self) -> int:
        """Step halvings of the merit line search in the last feedback (tavn_tracker.h)."""
        f = self.L.fn("tracker_backtracks")
        f.argtypes, f.restype = [ctypes.c_void_p], ctypes.c_int
        return int(f(self._t))

    @property
    def handle(self):
        """The struct's address (for C harnesses)."""
        return self._t

    def state_violation(self) -> float:
        """Largest soft state-constraint violation of the plan at nodes 1..N after the
        last feedback (0 without a ``constraints:`` block; see tavn_tracker.h)."""
        f = self.L.fn("tracker_state_violation")
        f.argtypes, f.restype = [ctypes.c_void_p], ctypes.c_double
        return float(f(self._t))

    def init(self):
        self.L.check("init", self._f["init"](self._t))

    def set_reference(self, k: int, x_ref, u_ref=None):
        x = _vec(x_ref, self.nx, "x_ref")
        u = None if u_ref is None else _vec(u_ref, self.nu, "u_ref")
        self.L.check("set_reference", self._f["set_reference"](
            self._t, int(k), _ptr(x), _NULL if u is None else _ptr(u)))

    def set_references(self, X, U):
        """X: (N+1, nx), U: (N, nu)."""
        X = np.asarray(X, float)
        U = np.asarray(U, float)
        for k in range(self.N + 1):
            self.set_reference(k, X[k], U[k] if k < self.N else None)

    def set_disturbance(self, f_ext):
        f = _vec(f_ext, 3, "f_ext")
        self.L.check("set_disturbance", self._f["set_disturbance"](self._t, _ptr(f)))

    def set_target(self, target):
        """The target's world position for the perception-aware term (``image_weight``)."""
        if "set_target" not in self._f:
            raise TrackerError("set_target", -1, f"library {self.L.path} has no set_target "
                               "(built before the perception-aware tracker): rebuild it")
        P = _vec(target, 3, "target")
        self.L.check("set_target", self._f["set_target"](self._t, _ptr(P)))

    def set_guess(self, k: int, x=None, u=None):
        xa = None if x is None else _vec(x, self.nx, "x")
        ua = None if u is None else _vec(u, self.nu, "u")
        self.L.check("set_guess", self._f["set_guess"](
            self._t, int(k), _NULL if xa is None else _ptr(xa), _NULL if ua is None else _ptr(ua)))

    def preparation(self):
        self.L.check("preparation", self._f["preparation"](self._t))

    def _call_u(self, name, x0):
        x = _vec(x0, self.nx, "x0")
        u0 = np.zeros(self.nu)
        s = self._f[name](self._t, _ptr(x), _ptr(u0))
        return s, u0

    def step_status(self, x0):
        """(status, u0) of one real-time iteration, never raising."""
        return self._call_u("step", x0)

    def feedback(self, x0) -> np.ndarray:
        s, u0 = self._call_u("feedback", x0)
        self.L.check("feedback", s, u0)
        return u0

    def step(self, x0) -> np.ndarray:
        """One real-time iteration; raises TrackerError (with .u0, the safe command) on a non-zero status."""
        s, u0 = self._call_u("step", x0)
        self.L.check("step", s, u0)
        return u0

    def shift(self):
        self.L.check("shift", self._f["shift"](self._t))

    def get_solution(self, k: int):
        x = np.zeros(self.nx)
        u = np.zeros(self.nu)
        self.L.check("get_solution", self._f["get_solution"](self._t, int(k), _ptr(x), _ptr(u)))
        return x, (u if k < self.N else None)

    def solution(self):
        """(X (N+1, nx), U (N, nu)) of the current plan."""
        X = np.zeros((self.N + 1, self.nx))
        U = np.zeros((self.N, self.nu))
        for k in range(self.N + 1):
            x, u = self.get_solution(k)
            X[k] = x
            if k < self.N:
                U[k] = u
        return X, U

    def qp_info(self):
        it, fb = ctypes.c_int(), ctypes.c_int()
        self.L.check("qp_info", self._f["qp_info"](self._t, ctypes.byref(it), ctypes.byref(fb)))
        return it.value, fb.value

    def call_raw(self, name: str, *args) -> int:
        """A raw C call (for tests of the API error paths)."""
        return self._f[name](*args)


def qp_structs(nx: int, nu: int):
    """ctypes mirrors of tavn_qp_stage and tavn_qp (must match templates/c/tavn_qp.h)."""
    d = ctypes.c_double

    class Stage(ctypes.Structure):
        _fields_ = [("A", d * (nx * nx)), ("B", d * (nx * nu)), ("b", d * nx),
                    ("Q", d * (nx * nx)), ("R", d * (nu * nu)), ("S", d * (nu * nx)),
                    ("q", d * nx), ("r", d * nu),
                    ("lb", d * nu), ("ub", d * nu), ("dx", d * nx), ("du", d * nu),
                    ("lam", d * nx), ("g", d * nu), ("act", ctypes.c_int * nu),
                    ("P", d * (nx * nx)), ("p", d * nx), ("K", d * (nu * nx)), ("k", d * nu),
                    ("L", d * (nu * nu)), ("Pi", d * (nx * nx)), ("Kn", d * (nu * nx)),
                    ("Y", d * (nx * nx)), ("du_old", d * nu), ("d", d * nu),
                    ("Rs", d * (nu * nu)), ("rs", d * nu), ("sl", d * nu), ("su", d * nu),
                    ("zl", d * nu), ("zu", d * nu), ("fix", d * nu)]

    class Header(ctypes.Structure):
        _fields_ = [("N", ctypes.c_int), ("max_iter", ctypes.c_int), ("terminal", ctypes.c_int),
                    ("nonconvex", ctypes.c_int), ("c", d * nx), ("factored", ctypes.c_int), ("iter", ctypes.c_int),
                    ("factorizations", ctypes.c_int), ("fallback", ctypes.c_int),
                    ("nu", d * nx), ("M", d * (nx * nx)), ("piv", ctypes.c_int * nx),
                    ("hist", ctypes.c_ulonglong * 16), ("nhist", ctypes.c_int),
                    ("a_nz", ctypes.c_ubyte * nx), ("b_nz", ctypes.c_ubyte * nu),
                    ("a_row", ctypes.c_ubyte * (nx * nx)), ("b_row", ctypes.c_ubyte * (nx * nu)),
                    ("nsc", ctypes.c_int), ("sc", ctypes.c_void_p),
                    ("neq", ctypes.c_int), ("eqk", ctypes.c_int * QP_EQ_MAX),
                    ("eqj", ctypes.c_int * QP_EQ_MAX), ("eqp", ctypes.c_int * QP_EQ_MAX),
                    ("eqS", d * (QP_EQ_MAX * QP_EQ_MAX)), ("eqv", d * QP_EQ_MAX)]
    return Stage, Header


QP_NSC_MAX = 8   # TAVN_QP_NSC_MAX
QP_EQ_MAX = 48   # TAVN_QP_EQ_MAX


def qp_sc_struct(nx: int):
    """ctypes mirror of tavn_qp_sc (soft state-constraint rows of one stage)."""
    d, m = ctypes.c_double, QP_NSC_MAX

    class StateRows(ctypes.Structure):
        _fields_ = [("C", d * (m * nx)), ("lo", d * m), ("hi", d * m), ("rho", d * m),
                    ("sl", d * m), ("su", d * m), ("yl", d * m), ("yu", d * m),
                    ("tl", d * m), ("tu", d * m), ("wl", d * m), ("wu", d * m),
                    ("Qs", d * (nx * nx)), ("qs", d * nx), ("x", d * nx), ("dya", d * m),
                    ("cls", ctypes.c_int * (2 * m))]
    return StateRows


class QP:
    """The Riccati active-set QP solver on caller-given stage data (column-major in C)."""

    def __init__(self, lib, N: int, max_iter: int = 50):
        self.L = _lib(lib)
        nx, nu = self.L.nx, self.L.nu
        self.nx, self.nu, self.N = nx, nu, N
        Stage, Header = qp_structs(nx, nu)
        if ctypes.sizeof(Stage) != self.L.fn("qp_sizeof_stage")() or \
                ctypes.sizeof(Header) != self.L.fn("qp_sizeof")():
            raise RuntimeError("ctypes layout of the QP structs does not match the library")
        self.st = (Stage * (N + 1))()
        self.h = Header()
        for name in ("setup", "set_terminal", "factor", "solve_factored", "solve", "solve_active"):
            getattr(self.L.lib, f"{self.L.prefix}_qp_{name}").restype = ctypes.c_int
        self.L.check("qp_setup", self.L.fn("qp_setup")(ctypes.byref(self.h), N, max_iter))

    def set_stage(self, k, Q=None, q=None, R=None, r=None, A=None, B=None, b=None, lb=None, ub=None,
                  S=None):
        s = self.st[k]
        for name, val in (("Q", Q), ("q", q), ("R", R), ("r", r), ("A", A), ("B", B), ("b", b),
                          ("lb", lb), ("ub", ub), ("S", S)):
            if val is not None:
                arr = np.asarray(val, float)
                flat = arr.ravel(order="F") if arr.ndim == 2 else arr.ravel()
                getattr(s, name)[:] = flat.tolist()

    def set_structure(self, A_nz=None, B_nz=None):
        """Structural non-zeros of every stage's A, B (boolean arrays; None = dense)."""
        args = []
        for m, shape in ((A_nz, (self.nx, self.nx)), (B_nz, (self.nx, self.nu))):
            if m is None:
                args.append(None)
            else:
                a = np.asarray(m, bool).reshape(shape).ravel(order="F").astype(np.uint8)
                args.append((ctypes.c_ubyte * a.size)(*a.tolist()))
        self.L.check("qp_set_structure", self.L.fn("qp_set_structure")(ctypes.byref(self.h), *args))

    def set_terminal(self, c=None):
        if c is None:
            s = self.L.fn("qp_set_terminal")(ctypes.byref(self.h), None)
        else:
            arr = _vec(c, self.nx, "c")
            s = self.L.fn("qp_set_terminal")(ctypes.byref(self.h), _ptr(arr))
        self.L.check("qp_set_terminal", s)

    def set_state_constraints(self, C=None, lo=None, hi=None, rho=None,
                              keep_classification=False):
        """Soft state rows lo - sl <= C dx_k <= hi + su at stages 1..N, cost rho (sl + su).

        C (nsc, nx) or per stage (N+1, nsc, nx); lo, hi, rho (nsc,) or (N+1, nsc); None
        removes them.  |bound| >= 1e10 (or inf) drops that side.  keep_classification:
        rewrite the rows of the same count in place, keeping the sides' classification of
        the last solve (the next solve's warm start), as a caller re-linearising them does."""
        if C is None:
            self._sc = None
            self.L.check("qp_set_state_constraints",
                         self.L.fn("qp_set_state_constraints")(ctypes.byref(self.h), None, 0))
            return
        N = self.N
        C = np.broadcast_to(np.asarray(C, float), (N + 1,) + np.shape(C)[-2:])
        nsc = C.shape[1]
        if nsc > QP_NSC_MAX:
            raise ValueError(f"state constraints: {nsc} rows, at most {QP_NSC_MAX}")
        def per_stage(v):
            return np.clip(np.broadcast_to(np.asarray(v, float), (N + 1, nsc)), -1e20, 1e20)
        lo, hi, rho = per_stage(lo), per_stage(hi), per_stage(rho)
        Rows = qp_sc_struct(self.nx)
        if ctypes.sizeof(Rows) != self.L.fn("qp_sizeof_sc")():
            raise RuntimeError("ctypes layout of tavn_qp_sc does not match the library")
        if not (keep_classification and getattr(self, "_sc", None) is not None
                and self._nsc == nsc):
            self._sc = (Rows * (N + 1))()
        for k in range(N + 1):
            rows = self._sc[k]
            for j in range(nsc):
                for i in range(self.nx):
                    rows.C[self.nx * j + i] = float(C[k, j, i])
                rows.lo[j], rows.hi[j], rows.rho[j] = float(lo[k, j]), float(hi[k, j]), float(rho[k, j])
        self._nsc = nsc
        self.L.check("qp_set_state_constraints", self.L.fn("qp_set_state_constraints")(
            ctypes.byref(self.h), self._sc, nsc))

    def state_solution(self):
        """(sl, su, yl, yu), each (N+1, nsc): violations and multipliers of the rows."""
        n = self._nsc
        return tuple(np.array([list(getattr(self._sc[k], f))[:n] for k in range(self.N + 1)])
                     for f in ("sl", "su", "yl", "yu"))

    def sc_penalty(self) -> float:
        f = self.L.fn("qp_sc_penalty")
        f.restype = ctypes.c_double
        return float(f(ctypes.byref(self.h)))

    def set_nonconvex(self, on: bool = True):
        """Declare the Hessian possibly indefinite off the free inputs (tavn_qp.nonconvex):
        a terminal-mode solve that neither the active set nor the interior point's bound
        set settles then ends as TAVN_QP_SINGULAR instead of the method of multipliers."""
        self.h.nonconvex = 1 if on else 0

    def solve(self, dx0) -> int:
        """Returns the status (0 or a solve outcome); API errors raise."""
        x = _vec(dx0, self.nx, "dx0")
        s = self.L.fn("qp_solve")(ctypes.byref(self.h), self.st, _ptr(x))
        if s < 0:
            self.L.check("qp_solve", s)
        return s

    def solve_active(self, dx0, act) -> int:
        """One solve for the given active set ``act`` ((N, nu) of -1 at lb, 0 free, +1 at
        ub), no active-set iterations: 0 when it is the QP's set, 1 (TAVN_QP_MAX_ITER)
        when it is not, 2 when the Hessian is not positive definite on the free inputs."""
        a = np.asarray(act)
        if a.shape != (self.N, self.nu):
            raise ValueError(f"act: shape {a.shape}, expected ({self.N}, {self.nu})")
        if not np.isin(a, (-1, 0, 1)).all():
            raise ValueError("act: entries must be -1, 0 or 1")
        a = a.astype(int)
        for k in range(self.N):
            self.st[k].act[:] = a[k].tolist()
        x = _vec(dx0, self.nx, "dx0")
        s = self.L.fn("qp_solve_active")(ctypes.byref(self.h), self.st, _ptr(x))
        if s < 0:
            self.L.check("qp_solve_active", s)
        return s

    def solution(self):
        N, nx, nu = self.N, self.nx, self.nu
        dx = np.array([list(self.st[k].dx) for k in range(N + 1)])
        du = np.array([list(self.st[k].du) for k in range(N)])
        lam = np.array([list(self.st[k].lam) for k in range(N + 1)])
        g = np.array([list(self.st[k].g) for k in range(N)])
        act = np.array([list(self.st[k].act) for k in range(N)])
        return dict(dx=dx.reshape(N + 1, nx), du=du.reshape(N, nu), lam=lam, g=g, act=act,
                    nu=np.array(list(self.h.nu)), iter=self.h.iter, fallback=self.h.fallback)


class ModelFunction:
    """A CasADi-generated function of the library, called with dense NumPy inputs."""

    def __init__(self, lib, name: str):
        self.L = _lib(lib)
        spec = {f["name"]: f for f in self.L.manifest["functions"]}
        full = name if name in spec else f"{self.L.prefix}_{name}"
        self.spec = spec[full]
        self.f = getattr(self.L.lib, full)
        self.f.restype = ctypes.c_int
        ll = ctypes.c_longlong
        sz = [ll(), ll(), ll(), ll()]
        work = getattr(self.L.lib, f"{full}_work")
        work(*[ctypes.byref(v) for v in sz])
        self.sz = [v.value for v in sz]

    def __call__(self, *inputs):
        ins = [np.ascontiguousarray(x, float).ravel() for x in inputs]
        for (nm, n), x in zip(self.spec["inputs"], ins):
            if x.size != n:
                raise ValueError(f"{nm}: expected {n} values, got {x.size}")
        outs = [np.zeros(r * c) for _, r, c in self.spec["outputs"]]
        arg = (_D * max(self.sz[0], len(ins)))(*[_ptr(x) for x in ins])
        res = (_D * max(self.sz[1], len(outs)))(*[_ptr(o) for o in outs])
        iw = (ctypes.c_longlong * max(self.sz[2], 1))()
        w = (ctypes.c_double * max(self.sz[3], 1))()
        s = self.f(arg, res, iw, w, 0)
        if s != 0:
            raise RuntimeError(f"{self.spec['name']} returned {s}")
        return [o.reshape((r, c), order="F") if c > 1 else o
                for o, (_, r, c) in zip(outs, self.spec["outputs"])]


@dataclass(frozen=True)
class PlannerSolution:
    """One solve of the generated planner; ``x``/``u`` hold the PBVS fallback on failure."""
    status: int
    message: str
    x: np.ndarray
    u: np.ndarray
    iterations: int
    kkt: float
    objective: float
    defect: float
    qp_iterations: int

    @property
    def success(self) -> bool:
        return self.status == OK


class Planner:
    """The generated OVS planner (SQP, Gauss-Newton then exact Hessian, Riccati QPs)."""

    def __init__(self, lib):
        self.L = _lib(lib)
        L, p = self.L, self.L.prefix
        self.nx, self.nu = L.nx, L.nu
        self.N = int(L.manifest["planner"]["N"])
        size = L.fn("planner_sizeof")()
        self.sizeof = size
        self._buf = (ctypes.c_double * (size // 8 + 1))()
        self._p = ctypes.cast(self._buf, ctypes.c_void_p)
        vp, ip, dp = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        sig = {"init": [vp], "reset": [vp], "solve": [vp, _D, _D, _D, dp],
               "get_solution": [vp, ip, _D, _D], "set_guess": [vp, ip, _D, _D],
               "cold_start": [vp, _D, _D, dp],
               "stats": [vp, ctypes.POINTER(ip), _D, _D, _D, ctypes.POINTER(ip)],
               "set_disturbance": [vp, _D]}
        self._f = {}
        for name, args in sig.items():
            f = getattr(L.lib, f"{p}_planner_{name}")
            f.argtypes = args
            f.restype = ctypes.c_int
            self._f[name] = f
        self.L.check("planner_init", self._f["init"](self._p))
        f = getattr(L.lib, f"{p}_planner_min_tf")
        f.argtypes, f.restype = [_D, _D], ctypes.c_double
        self._f["min_tf"] = f
        f = getattr(L.lib, f"{p}_planner_start_used")
        f.argtypes, f.restype = [vp], ctypes.c_int
        self._f["start_used"] = f
        f = getattr(L.lib, f"{p}_planner_set_budget")
        f.argtypes, f.restype = [vp, ip, dp, self._CLOCK, vp], ctypes.c_int
        self._f["set_budget"] = f
        self._clock = None

    _CLOCK = ctypes.CFUNCTYPE(ctypes.c_double, ctypes.c_void_p)

    def min_tf(self, x0, x_goal) -> float:
        """``tavn_planner_min_tf``: the shortest t_f worth trying for the move (s)."""
        x0 = _vec(x0, self.nx, "x0")
        xg = _vec(x_goal, self.nx, "x_goal")
        return float(self._f["min_tf"](_ptr(x0), _ptr(xg)))

    def set_budget(self, max_iterations: int = 0, deadline_us: float = 0.0):
        """``tavn_planner_set_budget``: SQP iterations per solve (0: the default) and a
        deadline in µs on ``time.perf_counter_ns`` (0: none)."""
        if deadline_us and deadline_us > 0:
            self._clock = self._CLOCK(lambda _ctx: time.perf_counter_ns() * 1e-3)
        else:
            self._clock = self._CLOCK(0)
        self.L.check("planner_set_budget", self._f["set_budget"](
            self._p, int(max_iterations), float(deadline_us), self._clock, None))

    @property
    def start_used(self) -> int:
        """The start that produced the last solution (0 warm, 1 cold, 2 yaw towards the
        target, 3 PBVS poses, 4 time-scaled last solution, 5 the cold start restored to
        feasibility first), -1 for none."""
        return int(self._f["start_used"](self._p))

    def reset(self):
        """Drop the warm start and clear the QP's workspace: the next solve starts cold
        (see :meth:`cold_start`) and gives what a fresh planner gives, except that start 4
        (the last converged solution, time-scaled) is kept for when starts 1-3 fail."""
        self.L.check("planner_reset", self._f["reset"](self._p))

    def cold_start(self, x0, x_goal, t_f: float):
        """(X, U): the C planner's cold start for this problem (drops the warm start)."""
        x0 = _vec(x0, self.nx, "x0")
        xg = _vec(x_goal, self.nx, "x_goal")
        self.L.check("planner_cold_start",
                     self._f["cold_start"](self._p, _ptr(x0), _ptr(xg), float(t_f)))
        return self._solution()

    def set_guess(self, X, U):
        """Initial guess for the next solve: X (N+1, nx), U (N, nu)."""
        X = np.asarray(X, float)
        U = np.asarray(U, float)
        for k in range(self.N + 1):
            xa = _vec(X[k], self.nx, "X[k]")
            ua = _vec(U[k], self.nu, "U[k]") if k < self.N else None
            self.L.check("planner_set_guess", self._f["set_guess"](
                self._p, k, _ptr(xa), _NULL if ua is None else _ptr(ua)))

    def set_disturbance(self, f_ext):
        """The external force per unit mass (world, m/s²) in the planner's dynamics."""
        f = _vec(f_ext, 3, "f_ext")
        self.L.check("planner_set_disturbance", self._f["set_disturbance"](self._p, _ptr(f)))

    def state_violation(self) -> float:
        """Max soft state-constraint violation of the stored solution (0: none)."""
        f = self.L.fn("planner_state_violation")
        f.argtypes, f.restype = [ctypes.c_void_p], ctypes.c_double
        return float(f(self._p))

    def solve(self, x0, x_goal, target_w, t_f: float) -> PlannerSolution:
        """Solve eq. 4; solve outcomes come back in ``status``, API errors raise."""
        x0 = _vec(x0, self.nx, "x0")
        xg = _vec(x_goal, self.nx, "x_goal")
        tw = _vec(target_w, 3, "target_w")
        c0 = time.thread_time_ns()
        t0 = time.perf_counter_ns()
        s = self._f["solve"](self._p, _ptr(x0), _ptr(xg), _ptr(tw), float(t_f))
        self.last_solve_ns = time.perf_counter_ns() - t0   # the C call alone (bench)
        self.last_solve_cpu_ns = time.thread_time_ns() - c0   # its CPU time (loaded hosts)
        X, U = self._solution()
        it, qpi = ctypes.c_int(), ctypes.c_int()
        kkt, obj, dfc = ctypes.c_double(), ctypes.c_double(), ctypes.c_double()
        self._f["stats"](self._p, ctypes.byref(it), ctypes.byref(kkt), ctypes.byref(obj),
                         ctypes.byref(dfc), ctypes.byref(qpi))
        sol = PlannerSolution(int(s), self.L.status_string(s), X, U, it.value, kkt.value,
                              obj.value, dfc.value, qpi.value)
        if s < 0:
            raise TrackerError("planner_solve", s, sol.message, sol)
        return sol

    def _solution(self):
        X = np.empty((self.N + 1, self.nx))
        U = np.empty((self.N, self.nu))
        x = np.empty(self.nx)
        u = np.empty(self.nu)
        for k in range(self.N + 1):
            self._f["get_solution"](self._p, k, _ptr(x), _ptr(u) if k < self.N else _NULL)
            X[k] = x
            if k < self.N:
                U[k] = u
        return X, U


# ----------------------------------------------------------------- the onboard core
ONBOARD_OVS, ONBOARD_PBVS = 0, 1
ONBOARD_MODES = ("waiting", "hold_start", "mission", "hold_goal", "safe")
ONBOARD_REASONS = ("none", "first_state", "plan_accepted", "arrived", "stale_state",
                   "state_recovered", "new_mission")
ONBOARD_NO_STATE, ONBOARD_STALE_STATE, ONBOARD_TARGET_BEHIND = 20, 21, 22
ONBOARD_TARGET_VERTICAL, ONBOARD_NO_MISSION, ONBOARD_PLAN_REJECTED = 23, 24, 25
ONBOARD_PLAN_FALLBACK, ONBOARD_BUSY, ONBOARD_TRACKER_FAILED = 26, 27, 28
PLAN_NONE, PLAN_SOLVE, PLAN_GOAL = 0, 1, 2


def onboard_structs(nx: int):
    """ctypes mirrors of tavn_onboard_stats and tavn_onboard_plan_info
    (must match firmware_host/tavn_onboard.h; checked against the library's sizeof)."""
    i, d, nm, nr = ctypes.c_int, ctypes.c_double, len(ONBOARD_MODES), len(ONBOARD_REASONS)

    class Stats(ctypes.Structure):
        _fields_ = [("ticks", i), ("mode_ticks", i * nm), ("mode_entries", i * nm),
                    ("reason_counts", i * nr)] + [(n, i) for n in (
                        "transitions", "last_from", "last_to", "last_reason", "states",
                        "states_rejected", "detections", "detections_rejected",
                        "detections_behind", "plans_due", "plans_solved", "plans_accepted",
                        "plans_rejected", "plans_fallback", "goal_updates", "warm_accepted",
                        "cold_retries", "tracker_nonzero", "tracker_errors", "observer_errors",
                        "startups", "startup_last_status", "last_tracker_status",
                        "last_qp_iterations", "plan_seq_active", "ticks_off_rate")]

    class PlanInfo(ctypes.Structure):
        _fields_ = [("t", d), ("remaining", d), ("x0", d * nx), ("goal", d * nx),
                    ("target_final", d * 3), ("target_velocity", d * 3), ("target_mid", d * 3),
                    ("objective", d)] + [(n, i) for n in (
                        "kind", "first", "solved", "accepted", "warm", "cold_retry", "fallback",
                        "status", "iterations", "seq")] + [("f_ext", d * 3)]
    return Stats, PlanInfo


class YawRateState(ctypes.Structure):
    """ctypes mirror of tavn_onboard_yaw_rate (firmware_host/tavn_onboard.h)."""
    _fields_ = [(n, ctypes.c_double) for n in (
        "gain", "tau", "tau_closed", "bandwidth", "dt", "u_min", "u_max", "a", "beta", "boost",
        "L1", "L2", "r_hat", "psi_hat", "u_track", "u_sent")] + [(n, ctypes.c_int) for n in (
            "have_psi", "saturated", "n_commands", "n_saturated", "magic")]


ONBOARD_YAW_RATE_SATURATED = 29


def _struct_dict(s) -> dict:
    out = {}
    for name, _ in s._fields_:
        v = getattr(s, name)
        out[name] = list(v) if isinstance(v, ctypes.Array) else v
    return out


class Onboard:
    """The onboard core (firmware_host/tavn_onboard) of a built library: the whole
    onboard flight loop; the C struct lives in a Python-owned buffer.  Entry points
    return their C status (API errors and outcomes alike, see ``status_string``)."""

    def __init__(self, lib):
        self.L = _lib(lib)
        L, p = self.L, self.L.prefix
        self.nx, self.nu = L.nx, L.nu
        self.N = int(L.manifest["tracker"]["N"])
        self.N_plan = int(L.manifest["planner"]["N"])
        try:
            size = L.fn("onboard_sizeof")()
        except AttributeError:
            raise FileNotFoundError(f"{L.path} has no onboard core: rebuild it with "
                                    "`tavn-gen build --build`") from None
        self.sizeof = size
        self._buf = (ctypes.c_double * (size // 8 + 1))()
        self._o = ctypes.cast(self._buf, ctypes.c_void_p)
        vp, ip, dp = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        sig = {"init": [vp], "set_mission": [vp, ip, dp, dp], "set_state": [vp, dp, _D],
               "detection": [vp, dp, _D, _D], "detection_std": [vp, dp, _D, _D, _D],
               "set_view": [vp, _D], "plan_step": [vp, dp],
               "plan_begin": [vp, dp, ctypes.POINTER(ip)], "plan_solve": [vp],
               "plan_end": [vp], "tick": [vp, dp, _D], "mode": [vp],
               "stats_get": [vp, vp], "plan_info_get": [vp, vp],
               "plan_node": [vp, ip, _D, _D, _D, _D], "last_reference": [vp, _D, _D, _D],
               "target": [vp, dp, _D, _D, _D, _D], "goal": [vp, _D, _D, dp, dp, _D],
               "references": [vp, dp, _D, _D], "sizeof_stats": [], "sizeof_plan_info": [],
               "equilibrium": [_D, dp, _D, _D, _D, _D],
               "goal_wind": [vp, _D, _D, dp, dp, _D, _D, _D], "image_target": [vp, _D],
               "yaw_rate_init": [vp, dp, dp, dp, dp, dp, dp, dp],
               "yaw_rate_command": [vp, dp, dp, ip, _D], "yaw_rate_get": [vp, vp],
               "sizeof_yaw_rate": []}
        self._f = {}
        for name, args in sig.items():
            f = getattr(L.lib, f"{p}_onboard_{name}")
            f.argtypes = args
            f.restype = ctypes.c_int
            self._f[name] = f
        f = getattr(L.lib, f"{p}_onboard_status_string")
        f.restype, f.argtypes = ctypes.c_char_p, [ctypes.c_int]
        self._status_string = f
        f = getattr(L.lib, f"{p}_onboard_safe_command")
        f.restype, f.argtypes = None, [_D]
        self._safe = f
        self.Stats, self.PlanInfo = onboard_structs(self.nx)
        if ctypes.sizeof(self.Stats) != self._f["sizeof_stats"]() or \
                ctypes.sizeof(self.PlanInfo) != self._f["sizeof_plan_info"]():
            raise RuntimeError("ctypes layout of the onboard structs does not match the library")
        if ctypes.sizeof(YawRateState) != self._f["sizeof_yaw_rate"]():
            raise RuntimeError("ctypes layout of tavn_onboard_yaw_rate does not match the library")
        self._u = np.zeros(self.nu)
        self._x = np.zeros(self.nx)
        self.init()

    @property
    def handle(self):
        return self._o

    def status_string(self, status: int) -> str:
        return self._status_string(int(status)).decode()

    def init(self) -> int:
        s = self._f["init"](self._o)
        self.L.check("onboard_init", s)
        return s

    def set_mission(self, method: int, t_f: float, replan_hz: float = 0.0) -> int:
        return self._f["set_mission"](self._o, int(method), float(t_f), float(replan_hz))

    def set_state(self, t: float, x_est) -> int:
        x = _vec(x_est, self.nx, "x_est")
        return self._f["set_state"](self._o, float(t), _ptr(x))

    def detection(self, t: float, p_T_C, q_C_T, meas_std=None) -> int:
        p = _vec(p_T_C, 3, "p_T_C")
        q = _vec(q_C_T, 4, "q_C_T")
        if meas_std is None:
            return self._f["detection"](self._o, float(t), _ptr(p), _ptr(q))
        s = _vec(meas_std, 4, "meas_std")
        return self._f["detection_std"](self._o, float(t), _ptr(p), _ptr(q), _ptr(s))

    def set_view(self, d_T_C) -> int:
        d = _vec(d_T_C, 3, "d_T_C")
        return self._f["set_view"](self._o, _ptr(d))

    def plan_step(self, t: float) -> int:
        return self._f["plan_step"](self._o, float(t))

    def plan_begin(self, t: float):
        """(status, due)."""
        due = ctypes.c_int()
        s = self._f["plan_begin"](self._o, float(t), ctypes.byref(due))
        return s, bool(due.value)

    def plan_solve(self) -> int:
        return self._f["plan_solve"](self._o)

    def plan_end(self) -> int:
        return self._f["plan_end"](self._o)

    def tick(self, t: float):
        """(status, u) of one control tick; u is always finite and inside the limits."""
        u = np.zeros(self.nu)
        s = self._f["tick"](self._o, float(t), _ptr(u))
        return s, u

    def mode(self) -> int:
        return self._f["mode"](self._o)

    def mode_name(self) -> str:
        m = self.mode()
        return ONBOARD_MODES[m] if 0 <= m < len(ONBOARD_MODES) else f"status {m}"

    def stats(self) -> dict:
        s = self.Stats()
        self.L.check("onboard_stats_get", self._f["stats_get"](self._o, ctypes.byref(s)))
        return _struct_dict(s)

    def plan_info(self) -> dict:
        s = self.PlanInfo()
        self.L.check("onboard_plan_info_get", self._f["plan_info_get"](self._o, ctypes.byref(s)))
        return _struct_dict(s)

    def plan(self):
        """(t0, T, X (N+1, nx), U (N, nu)) of the newest plan (published or active)."""
        n = self.N_plan
        X, U = np.empty((n + 1, self.nx)), np.empty((n, self.nu))
        x, u = np.empty(self.nx), np.empty(self.nu)
        t0, T = ctypes.c_double(), ctypes.c_double()
        for k in range(n + 1):
            self.L.check("onboard_plan_node", self._f["plan_node"](
                self._o, k, _ptr(x), _ptr(u) if k < n else _NULL,
                ctypes.cast(ctypes.byref(t0), _D), ctypes.cast(ctypes.byref(T), _D)))
            X[k] = x
            if k < n:
                U[k] = u
        return t0.value, T.value, X, U

    def last_reference(self):
        """(x_ref (nx), u_ref (nu), f_ext (3)) of the last tick at stage 0."""
        x, u, f = np.empty(self.nx), np.empty(self.nu), np.empty(3)
        self.L.check("onboard_last_reference",
                     self._f["last_reference"](self._o, _ptr(x), _ptr(u), _ptr(f)))
        return x, u, f

    def target(self, t: float):
        """(P (3), v (3), facing, yaw rate) predicted by the target filter at t."""
        P, v, f, r = np.empty(3), np.empty(3), np.empty(1), np.empty(1)
        self.L.check("onboard_target", self._f["target"](self._o, float(t), _ptr(P), _ptr(v),
                                                          _ptr(f), _ptr(r)))
        return P, v, float(f[0]), float(r[0])

    def goal(self, P, v, facing: float, yaw_rate: float) -> np.ndarray:
        g = np.empty(self.nx)
        Pa, va = _vec(P, 3, "P"), _vec(v, 3, "v")
        self.L.check("onboard_goal", self._f["goal"](self._o, _ptr(Pa), _ptr(va), float(facing),
                                                      float(yaw_rate), _ptr(g)))
        return g

    def equilibrium(self, f_ext, yaw: float, velocity=(0.0, 0.0, 0.0)):
        """(status, roll, pitch, thrust): the C equilibrium attitude holding f_ext."""
        out = np.zeros(3)
        fa, va = _vec(f_ext, 3, "f_ext"), _vec(velocity, 3, "velocity")
        D = ctypes.POINTER(ctypes.c_double)
        ptrs = [ctypes.cast(out.ctypes.data + 8 * i, D) for i in range(3)]
        st = self._f["equilibrium"](_ptr(fa), float(yaw), _ptr(va), *ptrs)
        return int(st), float(out[0]), float(out[1]), float(out[2])

    def goal_wind(self, P, v, facing: float, yaw_rate: float, f_ext):
        """(status, goal (nx), u_goal (nu)): the wind-aware eq. 3 goal of the core."""
        g, u = np.empty(self.nx), np.empty(self.nu)
        Pa, va, fa = _vec(P, 3, "P"), _vec(v, 3, "v"), _vec(f_ext, 3, "f_ext")
        st = self._f["goal_wind"](self._o, _ptr(Pa), _ptr(va), float(facing), float(yaw_rate),
                                  _ptr(fa), _ptr(g), _ptr(u))
        return int(st), g, u

    def image_target(self):
        """The target the tracker's perception-aware term holds (None: none set)."""
        P = np.empty(3)
        st = self._f["image_target"](self._o, _ptr(P))
        return P if st == 0 else None

    def yaw_rate(self):
        """The core's yaw-rate compensator state (a dict), None without onboard.yaw_rate."""
        c = YawRateState()
        st = self._f["yaw_rate_get"](self._o, ctypes.byref(c))
        return _struct_dict(c) if st == 0 else None

    def references(self, t: float):
        """(X (N+1, nx), U (N, nu)): what the tracker would get at time t."""
        X, U = np.empty((self.N + 1, self.nx)), np.empty((self.N, self.nu))
        self.L.check("onboard_references", self._f["references"](self._o, float(t), _ptr(X),
                                                                  _ptr(U)))
        return X, U

    def safe_command(self) -> np.ndarray:
        u = np.empty(self.nu)
        self._safe(_ptr(u))
        return u

    def call_raw(self, name: str, *args) -> int:
        """A raw C call (for tests of the API error paths)."""
        return self._f[name](*args)


class YawRateCompensator:
    """A standalone tavn_onboard_yaw_rate of a built library (its own C struct), for tests
    and offline use: ``command`` returns (status, u_sent)."""

    def __init__(self, lib, gain, tau, tau_closed, bandwidth=0.0, dt=0.01, u_min=-1.5,
                 u_max=1.5):
        self.L = _lib(lib)
        p = self.L.prefix
        vp, ip, dp = ctypes.c_void_p, ctypes.c_int, ctypes.c_double
        self._init = getattr(self.L.lib, f"{p}_onboard_yaw_rate_init")
        self._init.argtypes, self._init.restype = [vp] + [dp] * 7, ctypes.c_int
        self._cmd = getattr(self.L.lib, f"{p}_onboard_yaw_rate_command")
        self._cmd.argtypes, self._cmd.restype = [vp, dp, dp, ip, _D], ctypes.c_int
        self.c = YawRateState()
        self.init_status = self._init(ctypes.byref(self.c), float(gain), float(tau),
                                      float(tau_closed), float(bandwidth), float(dt),
                                      float(u_min), float(u_max))

    def command(self, u_track: float, psi_meas: float = 0.0, have_meas: bool = False):
        u = np.zeros(1)
        st = self._cmd(ctypes.byref(self.c), float(u_track), float(psi_meas), int(bool(have_meas)),
                       _ptr(u))
        return int(st), float(u[0])

    def state(self) -> dict:
        return _struct_dict(self.c)
