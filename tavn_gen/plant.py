"""Reference plant: a multirotor simulator more detailed than the controller model.

What it models (DESIGN §5, after RotorS ``neo11.xacro`` and its motor plugin, and the
mav_control_rw PID attitude controller):

* rigid body: mass ``m``, inertia ``J = diag(Jx, Jy, Jz)``, gravity ``(0, 0, -g)``;
  world ENU, body FLU; attitude kept as a unit quaternion (no Euler singularity),
  body rates ``ω = (p, q, r)``;
* n rotors (any frame: ``plant.frame`` quad/hexa/octo X or +, an explicit
  ``plant.rotors`` list, or ``rotor_angles_deg`` on arms of ``arm_length``; hubs in the
  body x-y plane, per-rotor k_f and k_m allowed), thrust ``k_f·Ω²`` along body z, reaction torque ``−dir·k_m·k_f·Ω²`` about
  body z (a ccw rotor, dir +1, pushes the body cw), rotor drag ``−Ω·c_d·v⊥`` with v⊥
  the hub's air-relative velocity (vehicle velocity + ω×r_i − wind) with the axial
  part removed; every rotor force acts at its hub, so drag also yields (yaw) torque;
* motors: first-order lag ``τ_m`` towards the commanded speed, ``0 ≤ Ω ≤ Ω_max``;
* low-level attitude loop (mav_control_rw PID): angular-acceleration command
  ``α_x = kp_roll(φ_ref−φ) − kd_roll·p + ki_roll·∫e_φ`` (same for pitch),
  ``α_z = kp_yaw_rate(r_ref − r)``, torque ``J·α + ω×Jω``, total force ``m·T_cmd``,
  mixer (pseudo-inverse of the 4×n allocation matrix) and
  ``Ω_ref = sqrt(max(f_i, 0)/k_f)`` clipped to ``Ω_max``; φ, θ are the ZYX Euler
  angles of the current attitude; integrators are time integrals of the errors,
  clamped to ``±integrator_limit``.

Integration scheme, one step of ``cfg.plant.dt`` (1 ms for the NEO):

1. the attitude controller samples the state and holds its rotor-speed command over
   the step (zero-order hold, as a digital controller does);
2. the motors are integrated exactly, ``Ω⁺ = Ω_ref + (Ω − Ω_ref)·exp(−dt/τ_m)``; the
   forces use the exact interval mean of Ω;
3. the rigid body advances by semi-implicit (symplectic) Euler: body rates first,
   then the attitude by the exact quaternion exponential of the new rates, velocity
   from the step's acceleration, position from the new velocity.

Linearised about hover, the NEO roll loop has poles at −25.9 ± 23.2j (PD with the
motor lag), −3.15 and −0.029 (the integrator, nearly cancelled by its zero), so
dt·|λ| ≤ 0.035 at 1 kHz: a 10° roll step of this plant stays within 0.25% of the
continuous linearised loop (``tests/test_plant.py``), and the hover equilibrium is
reproduced exactly (no drift).

The inner loop is written with Python floats and :mod:`math`, unrolled over the
three axes and the rotors (its source is generated once per rotor count), because NumPy's per-call overhead on 3-vectors would
dominate (10 s of flight at 1 kHz takes about 0.05 s on a 2-core shared machine).
"""
from __future__ import annotations

import math

import numpy as np

from .config import Config

__all__ = ["Plant", "Sensors", "PlantDiverged", "allocation_matrix"]


class PlantDiverged(RuntimeError):
    """The simulated state became non-finite."""


def _finite_vector(name, value, n):
    """``value`` as a tuple of ``n`` finite floats, else ValueError naming ``name``."""
    try:
        vals = tuple(float(v) for v in value)
    except (TypeError, ValueError):
        raise ValueError(f"{name}: expected {n} numbers, got {value!r}") from None
    if len(vals) != n:
        raise ValueError(f"{name}: expected {n} numbers, got {len(vals)} ({value!r})")
    if not all(math.isfinite(v) for v in vals):
        raise ValueError(f"{name}: must be finite, got {list(vals)!r}")
    return vals


def allocation_matrix(cfg: Config) -> np.ndarray:
    """4×n map from rotor thrusts (N) to [F, τx, τy, τz] (N, N·m) in the body frame."""
    rotors = cfg.require("plant", "the allocation matrix").rotor_list()
    rx = np.array([xy[0] for xy, *_ in rotors])
    ry = np.array([xy[1] for xy, *_ in rotors])
    d = np.array([float(d) for _, d, _, _ in rotors])
    km = np.array([float(km) for *_, km in rotors])
    # r_i × (0, 0, f_i) = (ry f, −rx f, 0); reaction torque −dir·k_m·f about z.
    return np.vstack([np.ones(len(rotors)), ry, -rx, -d * km])


def _quat_from_euler(roll, pitch, yaw):
    """(w, x, y, z) of R = Rz(yaw)·Ry(pitch)·Rx(roll)."""
    cr, sr = math.cos(roll / 2), math.sin(roll / 2)
    cp, sp = math.cos(pitch / 2), math.sin(pitch / 2)
    cy, sy = math.cos(yaw / 2), math.sin(yaw / 2)
    return (cy * cp * cr + sy * sp * sr,
            cy * cp * sr - sy * sp * cr,
            cy * sp * cr + sy * cp * sr,
            sy * cp * cr - cy * sp * sr)


def _wrap(a):
    """Wrap to (−π, π]."""
    if -math.pi < a <= math.pi:
        return a
    a = math.fmod(a + math.pi, 2.0 * math.pi)
    if a <= 0.0:
        a += 2.0 * math.pi
    return a - math.pi


class Plant:
    """Multirotor plant with motors, rotor drag and the low-level attitude PID.

    Inputs per :meth:`step`: the command ``u = [φ_cmd, θ_cmd, ψ̇_cmd, T_cmd]`` (rad,
    rad, rad/s, m/s²) held for ``duration`` seconds, wind (m/s, world) and an
    external force (N, world) applied at the centre of mass.
    """

    def __init__(self, cfg: Config):
        self.cfg = cfg
        pc = cfg.require("plant", "the plant simulator")
        self.dt = float(pc.dt)
        self.mass = float(pc.mass)
        self.inertia = tuple(float(j) for j in pc.inertia)
        self.g = float(cfg.model.g)
        rotors = pc.rotor_list()
        self.n_rotors = len(rotors)
        self._rx = tuple(xy[0] for xy, *_ in rotors)
        self._ry = tuple(xy[1] for xy, *_ in rotors)
        self._dir = tuple(float(d) for _, d, _, _ in rotors)
        self._kf = tuple(float(kf) for *_, kf, _ in rotors)
        self._km = tuple(float(km) for *_, km in rotors)
        self._inv_kf = tuple(1.0 / kf for kf in self._kf)
        self._rho2 = tuple(x * x + y * y for x, y in zip(self._rx, self._ry))
        self.allocation = allocation_matrix(cfg)
        self.mixer = np.linalg.pinv(self.allocation)          # n×4
        if np.linalg.matrix_rank(self.allocation) < 4:
            raise ValueError("plant: the allocation matrix has rank < 4, the mixer cannot "
                             "command thrust and 3 torques")
        uniform = len(set(self._kf)) == 1 and len(set(self._km)) == 1
        f = self.mixer[:, 0] * self.mass * self.g        # the mixer's hover thrusts (N)
        share = self.mass * self.g / self.n_rotors
        if uniform and np.abs(f - share).max() <= 1e-9 * share:
            # symmetric frame: every rotor carries m·g/n (closed form, exact equilibrium)
            self.hover_speeds = (math.sqrt(share / pc.k_f),) * self.n_rotors
        else:
            if np.any(f <= 0):
                raise ValueError("plant.rotors: the mixer's hover solution needs a rotor to "
                                 "push down; check the rotor positions")
            self.hover_speeds = tuple(float(math.sqrt(fi / kf)) for fi, kf in zip(f, self._kf))
        #: RMS hover rotor speed (rad/s): the speed of every rotor for a uniform frame
        self.hover_speed = float(math.sqrt(np.mean(np.square(self.hover_speeds))))
        self._loop = _rotor_loop(self.n_rotors, uniform)
        self._nsteps = 0
        self._t0 = 0.0
        self.reset([0.0] * 9)

    # ----------------------------------------------------------------- state
    def reset(self, x9, t: float = 0.0) -> None:
        """Start at ``x9`` with zero body rates, rotors at hover speed, integrators zero."""
        x = _finite_vector("x9", x9, 9)
        t = float(t)
        if not math.isfinite(t):
            raise ValueError(f"t: must be finite, got {t!r}")
        if abs(x[4]) >= math.pi / 2:
            raise ValueError(f"x9[4] (pitch) = {x[4]!r}: must be inside (-pi/2, pi/2)")
        self._p = list(x[0:3])
        self._v = list(x[6:9])
        self._q = list(_quat_from_euler(x[3], x[4], x[5]))
        self._w = [0.0, 0.0, 0.0]
        self._omega = list(self.hover_speeds)
        self._integ = [0.0, 0.0]
        self._acc = [0.0, 0.0, 0.0]
        self._t0 = t
        self._nsteps = 0

    @property
    def t(self) -> float:
        """Simulated time (s); an integer step count times dt, so it does not drift."""
        return self._t0 + self._nsteps * self.dt

    @property
    def rotor_speeds(self) -> np.ndarray:
        return np.array(self._omega)

    @property
    def body_rates(self) -> np.ndarray:
        return np.array(self._w)

    @property
    def quaternion(self) -> np.ndarray:
        """Attitude (w, x, y, z), body to world."""
        return np.array(self._q)

    @property
    def integrators(self) -> np.ndarray:
        """Roll and pitch PID integrator states (rad·s)."""
        return np.array(self._integ)

    def state(self) -> np.ndarray:
        """True 9-state [p, φ, θ, ψ, v] in DESIGN §1 conventions (yaw in (−π, π])."""
        qw, qx, qy, qz = self._q
        r20 = 2.0 * (qx * qz - qw * qy)
        r21 = 2.0 * (qy * qz + qw * qx)
        r22 = 1.0 - 2.0 * (qx * qx + qy * qy)
        r10 = 2.0 * (qx * qy + qw * qz)
        r00 = 1.0 - 2.0 * (qy * qy + qz * qz)
        roll = math.atan2(r21, r22)
        pitch = -math.asin(max(-1.0, min(1.0, r20)))
        yaw = _wrap(math.atan2(r10, r00))
        return np.array([*self._p, roll, pitch, yaw, *self._v])

    def acceleration(self) -> np.ndarray:
        """World-frame acceleration (m/s²) applied in the last integration step."""
        return np.array(self._acc)

    # ------------------------------------------------------------- stepping
    def step(self, u_cmd, duration: float, wind=(0.0, 0.0, 0.0), force=(0.0, 0.0, 0.0)) -> None:
        """Hold ``u_cmd`` for ``duration`` s (rounded to a whole number of plant steps)."""
        u = _finite_vector("u_cmd", u_cmd, 4)
        wind = _finite_vector("wind", wind, 3)
        force = _finite_vector("force", force, 3)
        try:
            duration = float(duration)
        except (TypeError, ValueError):
            raise ValueError(f"duration: expected a number of seconds, got {duration!r}") from None
        if not math.isfinite(duration) or duration < 0.0:
            raise ValueError(f"duration: must be finite and >= 0, got {duration!r}")
        n = int(round(duration / self.dt))
        if n:
            try:
                self._run(n, u, wind, force)
            except (OverflowError, ValueError) as e:     # math domain errors on inf/nan
                raise PlantDiverged(f"plant state became non-finite near t = {self.t:.3f} s "
                                    f"({e}; u_cmd = {list(u)}, wind = {list(wind)}, "
                                    f"force = {list(force)})") from None

    def _run(self, n, u, wind, force):
        """The inner loop: ``n`` plant steps with constant inputs (see module docstring)."""
        self._loop(self, n, u, wind, force)


def _rotor_loop(nr: int, uniform: bool):
    """The inner loop of :class:`Plant` unrolled over ``nr`` rotors (compiled once per
    rotor count; ``uniform``: all rotors share k_f and k_m, factored out of the sums)."""
    key = (nr, uniform)
    if key in _LOOPS:
        return _LOOPS[key]
    R = range(nr)

    def each(fmt, sep=" + "):
        return sep.join(fmt.format(i=i) for i in R)

    def names(fmt):
        return ", ".join(fmt.format(i=i) for i in R) + ("," if nr == 1 else "")

    mixer_rows = "\n".join(
        f"            f = m{i}0 * F_cmd + m{i}1 * tx + m{i}2 * ty + m{i}3 * tz\n"
        f"            c = sqrt(f * ikf{i}) if f > 0.0 else 0.0\n"
        f"            c = wmax if c > wmax else c\n"
        f"            a{i} = c + (o{i} - c) * cmean\n"
        f"            o{i} = c + (o{i} - c) * em" for i in R)
    if uniform:
        forces = (f"            Fbz = kf * ({each('s{i}')})\n"
                  f"            Tbx = kf * ({each('ry{i} * s{i}')})\n"
                  f"            Tby = -kf * ({each('rx{i} * s{i}')})\n"
                  f"            Tbz = (-km * kf * ({each('d{i} * s{i}')})\n")
    else:
        forces = (f"            Fbz = {each('kf{i} * s{i}')}\n"
                  f"            Tbx = {each('kf{i} * ry{i} * s{i}')}\n"
                  f"            Tby = -({each('kf{i} * rx{i} * s{i}')})\n"
                  f"            Tbz = (-({each('km{i} * kf{i} * d{i} * s{i}')})\n")
    src = f"""
def run(self, n, u, wind, force):
    pc = self.cfg.plant
    gains = pc.attitude
    dt = self.dt
    m = self.mass
    Jx, Jy, Jz = self.inertia
    g = self.g
    kf, km, cd = pc.k_f, pc.k_m, pc.rotor_drag
    wmax = pc.omega_max
    em = math.exp(-dt / pc.motor_tau)
    cmean = pc.motor_tau * (1.0 - em) / dt   # mean of exp(-s/τ) over the step
    kpr, kdr, kir = gains.kp_roll, gains.kd_roll, gains.ki_roll
    kpp, kdp, kip = gains.kp_pitch, gains.kd_pitch, gains.ki_pitch
    kpy = gains.kp_yaw_rate
    ilim = gains.integrator_limit
    {names('rx{i}')} = self._rx
    {names('ry{i}')} = self._ry
    {names('d{i}')} = self._dir
    {names('h{i}')} = self._rho2
    {names('kf{i}')} = self._kf
    {names('km{i}')} = self._km
    {names('ikf{i}')} = self._inv_kf
    {names('(m{i}0, m{i}1, m{i}2, m{i}3)')} = self.mixer.tolist()
    roll_ref, pitch_ref, r_ref, T_cmd = u
    F_cmd = m * T_cmd
    wx, wy, wz = wind
    fx_m, fy_m, fz_m = force[0] / m, force[1] / m, force[2] / m - g
    inv_m = 1.0 / m
    dJzy, dJxz, dJyx = Jz - Jy, Jx - Jz, Jy - Jx
    sqrt, atan2, asin, cos, sin = math.sqrt, math.atan2, math.asin, math.cos, math.sin

    px, py, pz = self._p
    vx, vy, vz = self._v
    qw, qx, qy, qz = self._q
    p, q, r = self._w
    {names('o{i}')} = self._omega
    ix, iy = self._integ
    ax = ay = az = 0.0

    for _ in range(n):
            # rotation matrix (body→world) of the unit quaternion
            xx, yy, zz = qx * qx, qy * qy, qz * qz
            xy, xz, yz = qx * qy, qx * qz, qy * qz
            wx_, wy_, wz_ = qw * qx, qw * qy, qw * qz
            R00 = 1.0 - 2.0 * (yy + zz)
            R01 = 2.0 * (xy - wz_)
            R02 = 2.0 * (xz + wy_)
            R10 = 2.0 * (xy + wz_)
            R11 = 1.0 - 2.0 * (xx + zz)
            R12 = 2.0 * (yz - wx_)
            R20 = 2.0 * (xz - wy_)
            R21 = 2.0 * (yz + wx_)
            R22 = 1.0 - 2.0 * (xx + yy)

            # --- attitude PID (ZYX Euler roll/pitch of the current attitude)
            roll = atan2(R21, R22)
            pitch = -asin(R20 if -1.0 <= R20 <= 1.0 else (1.0 if R20 > 0 else -1.0))
            er = roll_ref - roll
            ep = pitch_ref - pitch
            ix += er * dt
            if ix > ilim:
                ix = ilim
            elif ix < -ilim:
                ix = -ilim
            iy += ep * dt
            if iy > ilim:
                iy = ilim
            elif iy < -ilim:
                iy = -ilim
            tx = Jx * (kpr * er - kdr * p + kir * ix) + q * r * dJzy
            ty = Jy * (kpp * ep - kdp * q + kip * iy) + r * p * dJxz
            tz = Jz * (kpy * (r_ref - r)) + p * q * dJyx

            # --- mixer → rotor speed references → exact motor lag
{mixer_rows}

            # --- rotor forces and torques (a_i: mean rotor speed over the step)
            {names('s{i}')} = {each('a{i} * a{i}', ', ')}
            S1 = {each('a{i}')}
            Sx1 = {each('rx{i} * a{i}')}
            Sy1 = {each('ry{i} * a{i}')}
            Sh1 = {each('h{i} * a{i}')}
            # air-relative velocity of the centre in the body frame
            ux, uy, uz = vx - wx, vy - wy, vz - wz
            bx = R00 * ux + R10 * uy + R20 * uz
            by = R01 * ux + R11 * uy + R21 * uz
            # hub i: v⊥ = (bx − r·ry_i, by + r·rx_i, 0) after removing the axial part
            Fbx = -cd * (bx * S1 - r * Sy1)
            Fby = -cd * (by * S1 + r * Sx1)
{forces}                   - cd * (by * Sx1 - bx * Sy1 + r * Sh1))

            # --- rigid body, semi-implicit Euler
            ax = (R00 * Fbx + R01 * Fby + R02 * Fbz) * inv_m + fx_m
            ay = (R10 * Fbx + R11 * Fby + R12 * Fbz) * inv_m + fy_m
            az = (R20 * Fbx + R21 * Fby + R22 * Fbz) * inv_m + fz_m
            dp = (Tbx - q * r * dJzy) / Jx
            dq = (Tby - r * p * dJxz) / Jy
            dr = (Tbz - p * q * dJyx) / Jz
            p += dp * dt
            q += dq * dt
            r += dr * dt
            nw = sqrt(p * p + q * q + r * r)
            half = 0.5 * nw * dt
            if half > 1e-12:
                ch = cos(half)
                sh = sin(half) / nw
            else:
                ch = 1.0
                sh = 0.5 * dt
            ex, ey, ez = sh * p, sh * q, sh * r
            qw, qx, qy, qz = (qw * ch - qx * ex - qy * ey - qz * ez,
                              qw * ex + qx * ch + qy * ez - qz * ey,
                              qw * ey - qx * ez + qy * ch + qz * ex,
                              qw * ez + qx * ey - qy * ex + qz * ch)
            nq = 1.0 / sqrt(qw * qw + qx * qx + qy * qy + qz * qz)
            qw *= nq
            qx *= nq
            qy *= nq
            qz *= nq
            vx += ax * dt
            vy += ay * dt
            vz += az * dt
            px += vx * dt
            py += vy * dt
            pz += vz * dt

    omega = [{each('o{i}', ', ')}]
    vals = (px, py, pz, vx, vy, vz, qw, qx, qy, qz, p, q, r, *omega, ix, iy)
    if not all(math.isfinite(v) for v in vals):
        raise PlantDiverged(f"plant state became non-finite at t = {{self.t + n * dt:.3f}} s "
                            f"(u_cmd = {{list(u)}}, wind = {{list(wind)}}, force = {{list(force)}})")
    self._p = [px, py, pz]
    self._v = [vx, vy, vz]
    self._q = [qw, qx, qy, qz]
    self._w = [p, q, r]
    self._omega = omega
    self._integ = [ix, iy]
    self._acc = [ax, ay, az]
    self._nsteps += n
"""
    ns = {"math": math, "PlantDiverged": PlantDiverged}
    exec(compile(src, f"<tavn_gen.plant loop, {nr} rotors>", "exec"), ns)
    _LOOPS[key] = ns["run"]
    return ns["run"]


_LOOPS: dict = {}


class Sensors:
    """State estimate = true state + white Gaussian noise (``cfg.sensors`` stds × ``scale``)."""

    def __init__(self, cfg: Config, seed: int = 0, scale: float = 1.0):
        scale = float(scale)
        if not math.isfinite(scale) or scale < 0.0:
            raise ValueError(f"scale: must be finite and >= 0, got {scale!r}")
        s = cfg.require("sensors", "the simulated sensors")
        self.std = scale * np.array([s.position_std] * 3 + [s.attitude_std] * 3
                                    + [s.velocity_std] * 3)
        self.rng = np.random.default_rng(seed)

    def measure(self, x9) -> np.ndarray:
        """Noisy copy of the 9-state; yaw re-wrapped to (−π, π]."""
        x = np.array(_finite_vector("x9", x9, 9))
        y = x + self.std * self.rng.standard_normal(9)
        y[5] = _wrap(float(y[5]))
        return y
