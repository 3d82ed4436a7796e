"""A discrete reference trajectory: N+1 state nodes and N interval controls over [0, t_f].

Shared by the PBVS interpolation (:mod:`tavn_gen.pbvs`) and the OVS planner
(:mod:`tavn_gen.planner`); the flight runner samples it at the tracker's prediction
steps with :meth:`Trajectory.sample`.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .config import NU, NX

HOVER_G = 9.81


@dataclass(frozen=True, eq=False)
class Trajectory:
    """t (N+1,), x (N+1, 9) at the nodes, u (N, 4) held over [t_k, t_{k+1}).

    ``u_hover`` is the control returned after t_f (level hover: 0, 0, 0, g).
    """
    t: np.ndarray
    x: np.ndarray
    u: np.ndarray
    u_hover: np.ndarray = field(default_factory=lambda: np.array([0.0, 0.0, 0.0, HOVER_G]))

    def __post_init__(self):
        t = np.array(self.t, dtype=float)
        x = np.array(self.x, dtype=float)
        u = np.array(self.u, dtype=float)
        uh = np.array(self.u_hover, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise ValueError(f"Trajectory.t: expected N+1 >= 2 times, got shape {t.shape}")
        n = t.size - 1
        if x.shape != (n + 1, NX):
            raise ValueError(f"Trajectory.x: expected shape ({n + 1}, {NX}), got {x.shape}")
        if u.shape != (n, NU):
            raise ValueError(f"Trajectory.u: expected shape ({n}, {NU}), got {u.shape}")
        if uh.shape != (NU,):
            raise ValueError(f"Trajectory.u_hover: expected {NU} values, got shape {uh.shape}")
        for name, a in (("t", t), ("x", x), ("u", u), ("u_hover", uh)):
            if not np.all(np.isfinite(a)):
                raise ValueError(f"Trajectory.{name}: contains non-finite values")
        if t[0] != 0.0 or not np.all(np.diff(t) > 0):
            raise ValueError("Trajectory.t: must start at 0 and be strictly increasing")
        for name, a in (("t", t), ("x", x), ("u", u), ("u_hover", uh)):
            a.setflags(write=False)
            object.__setattr__(self, name, a)

    @property
    def N(self) -> int:
        return self.t.size - 1

    @property
    def t_f(self) -> float:
        return float(self.t[-1])

    def sample(self, t_query, u_interp: str = "hold"):
        """(x_ref, u_ref) at time(s) ``t_query`` (scalar → (9,), (4,); array → (M, 9), (M, 4)).

        x: linear interpolation between nodes, clamped to x_0 before 0 and to x_N after
        t_f.  u: ``"hold"`` (default) returns u_k on [t_k, t_{k+1}) — the zero-order hold
        the planner's model integrates; ``"linear"`` interpolates u_k placed at t_k
        (u_{N−1} held on the last interval).  After t_f, u is ``u_hover``; before 0, u_0.
        """
        if u_interp not in ("hold", "linear"):
            raise ValueError(f"u_interp = {u_interp!r}: allowed 'hold' or 'linear'")
        tq = np.asarray(t_query, dtype=float)
        scalar = tq.ndim == 0
        tq = np.atleast_1d(tq)
        if not np.all(np.isfinite(tq)):
            raise ValueError("Trajectory.sample: t_query must be finite")
        xs = np.column_stack([np.interp(tq, self.t, self.x[:, i]) for i in range(NX)])
        if u_interp == "hold":
            k = np.clip(np.searchsorted(self.t, tq, side="right") - 1, 0, self.N - 1)
            us = self.u[k].copy()
        else:
            tu = self.t[:-1]
            us = np.column_stack([np.interp(tq, tu, self.u[:, i]) for i in range(NU)])
        us[tq >= self.t[-1]] = self.u_hover
        if scalar:
            return xs[0], us[0]
        return xs, us

    def to_dict(self) -> dict:
        return {"t": self.t.tolist(), "x": self.x.tolist(), "u": self.u.tolist(),
                "u_hover": self.u_hover.tolist()}

    @classmethod
    def from_dict(cls, d: dict) -> "Trajectory":
        kw = {k: d[k] for k in ("t", "x", "u")}
        if "u_hover" in d:
            kw["u_hover"] = d["u_hover"]
        return cls(**kw)
