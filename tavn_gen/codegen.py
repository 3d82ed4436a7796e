"""Code generation: config → standalone C99 folder (docs/design.md §7).

A fixed pipeline: export the per-stage CasADi functions with ``casadi.CodeGenerator``,
copy the plain C numerics of ``templates/c`` with the configured prefix substituted,
render the explicit list of jinja2 templates (``StrictUndefined``), write the manifest
and a ``.gitignore``.  Every file is byte-identical across builds (no timestamps,
sorted JSON keys, files only rewritten when their content changes).
"""
from __future__ import annotations

import functools
import json
import os
import re
import subprocess
import tempfile
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

import casadi as ca
import jinja2

from . import __version__, model
from .observer import observer_params
from .config import CONTROL_ORDER, NU, NX, STATE_ORDER, Config

# (template, output name with the literal prefix tavn_ substituted)
TEMPLATES = (
    ("tavn_config.h.j2", "tavn_config.h"),
    ("tavn_tracker_params.h.j2", "tavn_tracker_params.h"),
    ("tavn_planner_params.h.j2", "tavn_planner_params.h"),
    ("tavn_observer_params.h.j2", "tavn_observer_params.h"),
    ("tavn_onboard_params.h.j2", "tavn_onboard_params.h"),
    ("Makefile.j2", "Makefile"),
    ("README.md.j2", "README.md"),
)

from .config import PLANNER_TF_MAX, PLANNER_TF_MIN  # noqa: E402  (s: the t_f range)
TRACKER_IMAGE_MIN_DEPTH = 0.5   # m: tracker stages with the target nearer (or behind) skip the image term

_PRAGMA = ("/* tavn-gen: CasADi leaves some parameters unused, and its if_else tests a double\n"
           " * (well-defined C that clang's -Wconversion reports). */\n"
           "#if defined(__GNUC__)\n#pragma GCC diagnostic ignored \"-Wunused-parameter\"\n#endif\n"
           "#if defined(__clang__)\n#pragma clang diagnostic ignored \"-Wfloat-conversion\"\n#endif\n")


@dataclass(frozen=True)
class BuildResult:
    out: Path
    files: tuple
    manifest: dict


def substitute_prefix(text: str, prefix: str) -> str:
    """Whole-identifier replacement of ``tavn_`` / ``TAVN_`` by the configured prefix."""
    if prefix == "tavn":
        return text
    text = re.sub(r"(?<![A-Za-z0-9_])tavn_", prefix + "_", text)
    return re.sub(r"(?<![A-Za-z0-9_])TAVN_", prefix.upper() + "_", text)


def _dense(f: ca.Function, name: str, cse: bool = False) -> ca.Function:
    """The same function with dense outputs (column-major arrays in C); ``cse``: with
    common-subexpression elimination (shared work between its outputs)."""
    ins = [ca.SX.sym(f.name_in(i), f.sparsity_in(i)) for i in range(f.n_in())]
    outs = [ca.densify(o) for o in f.call(ins)]
    return ca.Function(name, ins, outs, f.name_in(), f.name_out(), {"cse": True} if cse else {})


def newton_full_h(cfg: Config) -> float:
    """The interval length beyond which the planner's Newton Hessian uses the model's full
    RK4 substeps: where the halved substep (model.newton_hessian_substeps) exceeds the
    fastest attitude time constant, its Hessian is too far off for Newton's convergence
    (on the quad and light configs at long t_f the SQP then crawls)."""
    hs = model.newton_hessian_substeps(cfg.planner.rk4_substeps)
    return float(hs * min(cfg.model.tau_roll, cfg.model.tau_pitch))


def model_functions(cfg: Config) -> list:
    """The exported CasADi functions: one RK4 interval and its sensitivities, not the horizon."""
    p = cfg.prefix
    t = cfg.tracker
    return [
        _dense(model.stage_sensitivities(cfg, t.rk4_substeps, t.dt), f"{p}_tracker_stage"),
        _dense(model.discrete_step(cfg, cfg.planner.rk4_substeps), f"{p}_planner_step"),
        _dense(model.planner_gn_stage(cfg, cfg.planner.rk4_substeps), f"{p}_planner_gn",
               cse=True),
        _dense(model.planner_kkt_stage(cfg, cfg.planner.rk4_substeps), f"{p}_planner_kkt",
               cse=True),
        _dense(model.planner_newton_stage(cfg, cfg.planner.rk4_substeps), f"{p}_planner_newton",
               cse=True),
        _dense(model.planner_newton_stage(cfg, cfg.planner.rk4_substeps, cfg.planner.rk4_substeps),
               f"{p}_planner_newton_full", cse=True),
        _dense(model.dynamics(cfg), f"{p}_dynamics"),
        _dense(model.image_residual(cfg), f"{p}_image_residual"),
    ] + ([_dense(model.tracker_image(cfg), f"{p}_tracker_image", cse=True)]
         if t.image_weight > 0 else [])


def jacobian_structure(f: ca.Function) -> tuple:
    """Column-major 0/1 masks of the structural non-zeros of a stage function's A and B."""
    return tuple(ca.DM.ones(f.sparsity_out(i)).full().ravel(order="F").astype(int).tolist()
                 for i in (1, 2))


def tracker_structure(cfg: Config) -> tuple:
    """Structural non-zeros of the tracker's A and B (one RK4 interval of dt)."""
    return jacobian_structure(model.stage_sensitivities(cfg, cfg.tracker.rk4_substeps,
                                                        cfg.tracker.dt))


def planner_structure(cfg: Config) -> tuple:
    """Structural non-zeros of the planner's A and B (the interval length is an input)."""
    return jacobian_structure(model.stage_sensitivities(cfg, cfg.planner.rk4_substeps))


def _generate_casadi(cfg: Config) -> dict:
    name = f"{cfg.prefix}_model"
    cg = ca.CodeGenerator(f"{name}.c", {"with_header": True, "casadi_real": "double",
                                        "casadi_int": "long long int", "main": False,
                                        "mex": False, "prefix": f"{cfg.prefix}_model_",
                                        "verbose": False})
    for f in model_functions(cfg):
        cg.add(f)
    with tempfile.TemporaryDirectory() as d:
        cg.generate(d + "/")
        c = (Path(d) / f"{name}.c").read_text()
        h = (Path(d) / f"{name}.h").read_text()
    if not h.endswith("\n"):
        h += "\n"
    return {f"{name}.c": _PRAGMA + c, f"{name}.h": h}


def plain_sources() -> list:
    """Names of the plain C sources and headers in templates/c (sorted)."""
    root = resources.files("tavn_gen.templates.c")
    return sorted(p.name for p in root.iterdir() if p.name.endswith((".c", ".h")))


# The onboard core: one source in firmware_host/ (package tavn_gen.firmware_host), copied
# into every generated folder with the prefix substituted and compiled into its library.
ONBOARD_SOURCES = ("tavn_onboard.c", "tavn_onboard.h")


def onboard_source(name: str) -> str:
    """The text of one onboard core source (``ONBOARD_SOURCES``) as packaged."""
    return resources.files("tavn_gen.firmware_host").joinpath(name).read_text()


@functools.lru_cache(maxsize=1)
def generator_hash() -> str:
    """SHA-256 of what shapes the generated code besides the config: the templates, the
    plain C sources, the onboard core and the model/codegen modules.  A folder or cache
    built by another tavn-gen (another hash) is rebuilt, not reused."""
    import hashlib
    h = hashlib.sha256()
    parts = []
    for pkg, ends in (("tavn_gen.templates", (".j2",)), ("tavn_gen.templates.c", (".c", ".h"))):
        root = resources.files(pkg)
        parts += [(f"{pkg}/{f.name}", f.read_bytes()) for f in root.iterdir()
                  if f.name.endswith(ends)]
    parts += [(f"onboard/{n}", onboard_source(n).encode()) for n in ONBOARD_SOURCES]
    parts += [(f"py/{mod.__name__}", Path(mod.__file__).read_bytes())
              for mod in (model, __import__("tavn_gen.codegen", fromlist=["x"]))]
    for name, data in sorted(parts):
        h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    return h.hexdigest()


def _floats(v) -> str:
    return ", ".join(repr(float(x)) for x in v)


def manifest(cfg: Config, files: list) -> dict:
    t, m, c, pl = cfg.tracker, cfg.model, cfg.camera, cfg.planner
    return {
        "prefix": cfg.prefix,
        "name": cfg.name,
        "generator_version": __version__,
        "casadi_version": ca.__version__,
        "config_hash": cfg.codegen_hash(),
        "generator_hash": generator_hash(),
        "nx": NX,
        "nu": NU,
        "state_order": list(STATE_ORDER),
        "control_order": list(CONTROL_ORDER),
        "model": {"tau_roll": m.tau_roll, "k_roll": m.k_roll, "tau_pitch": m.tau_pitch,
                  "k_pitch": m.k_pitch, "drag_kd": m.drag_kd, "g": m.g},
        "camera": {"width": c.width, "height": c.height, "fx": c.fx, "fy": c.fy,
                   "cx": c.cx, "cy": c.cy, "p_cb": list(c.p_cb),
                   "R_bc": [list(r) for r in c.R_bc]},
        "tracker": {"N": t.N, "dt": t.dt, "rk4_substeps": t.rk4_substeps, "Q": list(t.Q),
                    "R": list(t.R), "P": list(t.P), "u_min": list(cfg.limits.u_min),
                    "u_max": list(cfg.limits.u_max), "qp_max_iter": t.qp_max_iter,
                    "qp_method": "riccati_primal_dual_active_set",
                    "cost": "sum_k<N |x_k-x_ref_k|^2_Q + |u_k-u_ref_k|^2_R + |x_N-x_ref_N|^2_P",
                    **({"image": {
                        "weight": t.image_weight, "H": [float(v) for v in cfg.H.diagonal()],
                        "pixel_target": list(pl.pixel_target),
                        "min_depth": TRACKER_IMAGE_MIN_DEPTH,
                        "cost": "+ weight * sum_k<=N e(x_k)'H e(x_k), e = pi(x_k, target) - "
                                "pixel_target; stages with the target nearer than min_depth "
                                "(optical z) leave it out; target: set_target (world)"}}
                       if t.image_weight > 0 else {})},
        "planner": {"N": pl.N, "rk4_substeps": pl.rk4_substeps, "Q": list(pl.Q), "R": list(pl.R),
                    "H": [float(v) for v in cfg.H.diagonal()], "u_ref": list(pl.u_ref),
                    "u_min": list(cfg.limits.u_min), "u_max": list(cfg.limits.u_max),
                    "pixel_target": list(pl.pixel_target), "max_iter": pl.max_iter,
                    "qp_max_iter": pl.qp_max_iter, "tol": pl.tol, "t_f_max": PLANNER_TF_MAX,
                    "t_f_min": PLANNER_TF_MIN,
                    "newton_hessian_substeps": model.newton_hessian_substeps(pl.rk4_substeps),
                    "method": "sqp_gauss_newton_then_newton_l1_merit_line_search",
                    "cost": "sum_k<N 1/2|x_k-x_N|^2_Q + 1/2|u_k-u_ref|^2_R + 1/2 e(x_k)'H e(x_k),"
                            " x_N = x_goal"},
        "functions": [{"name": f.name(),
                       "inputs": [[f.name_in(i), f.size1_in(i) * f.size2_in(i)]
                                  for i in range(f.n_in())],
                       "outputs": [[f.name_out(i), f.size1_out(i), f.size2_out(i)]
                                   for i in range(f.n_out())]}
                      for f in model_functions(cfg)],
        "library": {"static": f"lib{cfg.prefix}.a", "shared": f"lib{cfg.prefix}.so",
                    "header": f"{cfg.prefix}_tracker.h"},
        "files": sorted(files),
        **_constraints_manifest(cfg),
        **_yaw_rate_manifest(cfg),
    }


def _yaw_rate_manifest(cfg: Config) -> dict:
    y = cfg.onboard.yaw_rate
    if y is None:
        return {}
    return {"onboard_yaw_rate": {
        "gain": y.gain, "tau": y.tau, "tau_closed": y.tau_closed, "bandwidth": y.bandwidth,
        "method": "the vehicle's yaw rate r' = (gain u - r)/tau inverted: u_sent = (r_hat + "
                  "(1 - b)/(1 - a)(u - r_hat))/gain clipped to the limits, a = exp(-dt/tau), "
                  "b = exp(-dt/tau_closed); r_hat the model driven by u_sent (Luenberger "
                  "correction from the measured yaw at bandwidth > 0)"}}


def render(cfg: Config) -> dict:
    """All generated files as {name: text}."""
    p = cfg.prefix
    files = _generate_casadi(cfg)
    root = resources.files("tavn_gen.templates.c")
    for name in plain_sources():
        out = substitute_prefix(name, p)
        files[out] = substitute_prefix(root.joinpath(name).read_text(), p)
    for name in ONBOARD_SOURCES:
        files[substitute_prefix(name, p)] = substitute_prefix(onboard_source(name), p)
    names = sorted(set(files) | {substitute_prefix(o, p) for _, o in TEMPLATES}
                   | {f"{p}_manifest.json", ".gitignore"})
    ctx = {
        "prefix": p, "PREFIX": p.upper(), "name": cfg.name, "version": __version__,
        "config_hash": cfg.codegen_hash(), "nx": NX, "nu": NU, "t": cfg.tracker, "m": cfg.model,
        "u_min": _floats(cfg.limits.u_min), "u_max": _floats(cfg.limits.u_max),
        "Q": _floats(cfg.tracker.Q), "R": _floats(cfg.tracker.R), "P": _floats(cfg.tracker.P),
        "g": repr(float(cfg.model.g)), "dt": repr(float(cfg.tracker.dt)),
        "image_weight": repr(float(cfg.tracker.image_weight)),
        "image_min_depth": repr(TRACKER_IMAGE_MIN_DEPTH),
        "A_nz": ", ".join(map(str, tracker_structure(cfg)[0])),
        "B_nz": ", ".join(map(str, tracker_structure(cfg)[1])),
        "pl_A_nz": ", ".join(map(str, planner_structure(cfg)[0])),
        "pl_B_nz": ", ".join(map(str, planner_structure(cfg)[1])),
        "observer_params": _floats(observer_params(cfg).values()),
        "pl": cfg.planner, "pl_Q": _floats(cfg.planner.Q), "pl_R": _floats(cfg.planner.R),
        "pl_u_ref": _floats(cfg.planner.u_ref), "pl_pixel": _floats(cfg.planner.pixel_target),
        "pl_newton_full_h": repr(newton_full_h(cfg)),
        "pl_tol": repr(float(cfg.planner.tol)), "pl_tf_max": repr(PLANNER_TF_MAX),
        "pl_tf_min": repr(PLANNER_TF_MIN),
        "p_cb": _floats(cfg.camera.p_cb), "R_bc": _floats(v for row in cfg.camera.R_bc for v in row),
        "sources": sorted(n for n in names if n.endswith(".c")),
        "headers": sorted(n for n in names if n.endswith(".h")),
        "state_order": STATE_ORDER, "control_order": CONTROL_ORDER,
        **_onboard_context(cfg),
        **_constraints_context(cfg),
    }
    env = jinja2.Environment(loader=jinja2.FileSystemLoader(str(resources.files("tavn_gen.templates"))),
                             undefined=jinja2.StrictUndefined, keep_trailing_newline=True,
                             autoescape=False)
    for tpl, out in TEMPLATES:
        files[substitute_prefix(out, p)] = env.get_template(tpl).render(**ctx)
    files[".gitignore"] = "*.o\n*.a\n*.so\n"
    files[f"{p}_manifest.json"] = json.dumps(manifest(cfg, names), indent=2, sort_keys=True) + "\n"
    return files


QP_INF = 1e10   # TAVN_QP_INF: a bound this large is no bound


def _constraints_context(cfg: Config) -> dict:
    """The soft state-constraint rows of the config (none: empty, the header unchanged)."""
    c = cfg.constraints
    rows = [] if c is None else c.rows()
    side = lambda v, inf: repr(float(inf if v is None else v))
    return {"sc_rows": rows,
            "sc_kind": ", ".join("1" if n == "speed" else "0" for n, *_ in rows),
            "sc_index": ", ".join(str(idx[0]) for _, idx, _, _ in rows),
            "sc_lo": ", ".join(side(lo, -QP_INF) for _, _, lo, _ in rows),
            "sc_hi": ", ".join(side(hi, QP_INF) for _, _, _, hi in rows),
            "sc_weight": repr(float(c.weight)) if c else "0.0",
            "sc_tol": repr(float(c.tolerance)) if c else "0.0"}


def _constraints_manifest(cfg: Config) -> dict:
    c = cfg.constraints
    if c is None:
        return {}
    return {"constraints": {
        "rows": [{"name": n, "state_index": list(idx), "lo": lo, "hi": hi}
                 for n, idx, lo, hi in c.rows()],
        "weight": c.weight, "tolerance": c.tolerance,
        "method": "soft, exact l1 penalty weight*(s_lo + s_hi), slacks s >= 0, at nodes 1..N; "
                  "speed linearised at the iterate; QP: exact Riccati solve of the sides' "
                  "classification (warm, else from a Mehrotra interior point); planner and "
                  "tracker (the tracker's QP takes the rows only when its unconstrained step "
                  "violates one)"}}


def _onboard_context(cfg: Config) -> dict:
    ob = cfg.onboard
    hz = 1.0 / cfg.observer.dt if ob.control_hz is None else ob.control_hz
    st = cfg.model.g if ob.safe_thrust is None else ob.safe_thrust
    return {"ob": ob, "ob_control_hz": repr(float(hz)), "ob_safe_thrust": repr(float(st)),
            "ob_meas_std": _floats(ob.meas_std), "ob_rate_prior_std": _floats(ob.rate_prior_std),
            "ob_view": _floats(ob.desired_view),
            "ob_thrust_c0": repr(float(ob.thrust_map.coefficients(cfg.model.g)[0])),
            "ob_thrust_c1": repr(float(ob.thrust_map.coefficients(cfg.model.g)[1])),
            "k_roll": repr(float(cfg.model.k_roll)), "k_pitch": repr(float(cfg.model.k_pitch)),
            "drag_kd": repr(float(cfg.model.drag_kd))}


def _write_if_changed(path: Path, data: bytes):
    """Replace ``path`` by ``data`` through a temporary file in the same folder, so that an
    interrupted write leaves the old file or the new one, never a truncated one."""
    if path.is_file() and path.read_bytes() == data:
        return
    mode = path.stat().st_mode & 0o777 if path.is_file() else 0o644
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
        os.chmod(tmp, mode)   # mkstemp's 0600 would make every generated file private
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def generate(cfg: Config, out: str | Path) -> BuildResult:
    """Write the generated folder (only files whose content changed are rewritten).  An
    outdated manifest is removed first and the new one written last, so a folder with a
    manifest holds exactly the sources it names (``flight._built_for`` trusts it), even
    after an interrupted generate."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    files = render(cfg)
    manifest = f"{cfg.prefix}_manifest.json"
    man_path = out / manifest
    if man_path.is_file() and man_path.read_bytes() != files[manifest].encode():
        man_path.unlink()
    for name in sorted(files, key=lambda n: (n == manifest, n)):
        _write_if_changed(out / name, files[name].encode())
    return BuildResult(out, tuple(sorted(files)), json.loads(files[manifest]))


def compile_library(out: str | Path, jobs: int = 2, env: dict | None = None,
                    make_args: tuple = ()) -> Path:
    """Run ``make`` in a generated folder; returns the shared library's path."""
    out = Path(out)
    proc = subprocess.run(["make", "-C", str(out), f"-j{jobs}", *make_args], env=env,
                          capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"make in {out} failed:\n{proc.stdout}\n{proc.stderr}")
    m = json.loads(next(out.glob("*_manifest.json")).read_text())
    return out / m["library"]["shared"]


def default_out(cfg: Config) -> Path:
    return Path("generated") / cfg.name
