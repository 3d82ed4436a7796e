"""tavn-gen build: reproducible files, manifest, C model functions vs NumPy, symbols, flags."""
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from tavn_gen import binding, codegen, reference
from tavn_gen.camera import Camera
from tavn_gen.config import default_dict, from_dict

REPO = Path(__file__).resolve().parent.parent
BINARY = (".o", ".a", ".so")


def _files(d):
    return {p.name: p.read_bytes() for p in Path(d).iterdir()
            if p.is_file() and not p.name.endswith(BINARY)}


def test_build_is_byte_identical(tmp_path, cfg):
    codegen.generate(cfg, tmp_path / "a")
    codegen.generate(cfg, tmp_path / "b")
    assert _files(tmp_path / "a") == _files(tmp_path / "b")


def test_committed_generated_neo_is_current(tmp_path, cfg):
    committed = REPO / "generated" / "neo"
    assert committed.is_dir(), "generated/neo/ missing: run `tavn-gen build`"
    codegen.generate(cfg, tmp_path)
    fresh, old = _files(tmp_path), _files(committed)
    assert sorted(fresh) == sorted(old)
    for name in fresh:
        assert fresh[name] == old[name], f"generated/neo/{name} differs: run `tavn-gen build`"
    tracked = subprocess.run(["git", "ls-files", "generated/neo"], cwd=REPO, capture_output=True,
                             text=True).stdout.split()
    assert not [t for t in tracked if t.endswith(BINARY)]


def test_manifest(tmp_path, cfg):
    res = codegen.generate(cfg, tmp_path)
    m = json.loads((tmp_path / "tavn_manifest.json").read_text())
    assert m == res.manifest
    for key in ("prefix", "generator_version", "config_hash", "nx", "nu", "state_order",
                "control_order", "model", "camera", "tracker"):
        assert key in m
    assert m["config_hash"] == cfg.codegen_hash() and m["nx"] == 9 and m["nu"] == 4
    assert set(m["model"]) >= {"tau_roll", "k_roll", "tau_pitch", "k_pitch", "drag_kd", "g"}
    assert set(m["camera"]) >= {"width", "height", "fx", "fy", "cx", "cy", "p_cb", "R_bc"}
    assert set(m["tracker"]) >= {"N", "dt", "rk4_substeps", "Q", "R", "P", "u_min", "u_max"}
    assert m["tracker"]["Q"] == list(cfg.tracker.Q) and m["tracker"]["u_max"] == list(cfg.limits.u_max)
    assert m["camera"]["R_bc"] == [list(r) for r in cfg.camera.R_bc]
    assert "tavn_tracker.h" in m["files"] and "Makefile" in m["files"]


def test_every_plain_source_is_compiled(tmp_path, cfg):
    codegen.generate(cfg, tmp_path)
    mk = (tmp_path / "Makefile").read_text()
    srcs = mk.split("SRCS = ")[1].split("\n")[0].split()
    plain = [n for n in codegen.plain_sources() if n.endswith(".c")]
    assert set(plain) <= set(srcs) and "tavn_model.c" in srcs and srcs == sorted(srcs)


@pytest.mark.compiler
def test_strict_warning_flags(tmp_path, cfg):
    codegen.generate(cfg, tmp_path)
    for c in sorted(tmp_path.glob("*.c")):
        subprocess.run(["gcc", "-std=c99", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-O2",
                        "-c", str(c), "-o", str(tmp_path / (c.stem + ".o"))], check=True,
                       capture_output=True)


def _nm(path, *flags):
    out = subprocess.run(["nm", *flags, str(path)], capture_output=True, text=True, check=True).stdout
    return [line.split()[-1] for line in out.splitlines() if line.strip() and not line.endswith(":")]


@pytest.mark.compiler
def test_symbols_prefixed_and_no_allocation(lib):
    a = lib.folder / "libtavn.a"
    defined = _nm(a, "-g", "--defined-only")
    assert defined and all(s.startswith("tavn_") for s in defined), \
        [s for s in defined if not s.startswith("tavn_")]
    undefined = set(_nm(a, "-u"))
    banned = {"malloc", "calloc", "realloc", "free", "printf", "fprintf", "puts", "exit", "abort"}
    assert not undefined & banned, undefined & banned


@pytest.mark.compiler
def test_other_prefix(tmp_path):
    d = default_dict()
    d["prefix"] = "quad"
    cfg = from_dict(d)
    res = codegen.generate(cfg, tmp_path)
    assert all(not n.startswith("tavn_") for n in res.files)
    for n in res.files:
        text = (tmp_path / n).read_text()
        assert "tavn_" not in text.replace("tavn-gen", "") or n.endswith(".md"), n
    codegen.compile_library(tmp_path, make_args=("CFLAGS=-std=c99 -O1 -Wall -Wextra -Wpedantic -Werror",))
    defined = _nm(tmp_path / "libquad.a", "-g", "--defined-only")
    assert all(s.startswith("quad_") for s in defined)
    t = binding.Tracker(tmp_path)
    assert np.all(np.isfinite(t.step(np.zeros(9))))


@pytest.mark.compiler
@pytest.mark.skipif(shutil.which("aarch64-linux-gnu-gcc") is None, reason="no aarch64 cross compiler")
def test_cross_build_aarch64(tmp_path, cfg):
    codegen.generate(cfg, tmp_path)
    subprocess.run(["make", "-C", str(tmp_path), "CC=aarch64-linux-gnu-gcc", "AR=aarch64-linux-gnu-ar"],
                   check=True, capture_output=True)
    info = subprocess.run(["file", str(tmp_path / "libtavn.so")], capture_output=True, text=True).stdout
    assert "aarch64" in info or "ARM" in info


def _richardson(f, x, i, h=1e-2):
    """d f / d x_i by central differences with two Richardson steps (error O(h^6))."""
    def D(hh):
        e = np.zeros_like(x)
        e[i] = hh
        return (f(x + e) - f(x - e)) / (2 * hh)
    D1, D2, D3 = D(h), D(h / 2), D(h / 4)
    E1, E2 = (4 * D2 - D1) / 3, (4 * D3 - D2) / 3
    return (16 * E2 - E1) / 15


@pytest.mark.compiler
def test_model_functions_match_numpy_reference(lib, cfg):
    rng = np.random.default_rng(9)
    stage = binding.ModelFunction(lib, "tracker_stage")
    gn = binding.ModelFunction(lib, "planner_gn")
    dyn = binding.ModelFunction(lib, "dynamics")
    img = binding.ModelFunction(lib, "image_residual")
    h, ns = cfg.tracker.dt, cfg.tracker.rk4_substeps
    for _ in range(10):
        x = np.concatenate([rng.normal(size=3) * 5, rng.uniform(-0.4, 0.4, 2), rng.uniform(-3, 3, 1),
                            rng.normal(size=3)])
        u = np.array([rng.uniform(-0.4, 0.4), rng.uniform(-0.4, 0.4), rng.uniform(-1, 1),
                      rng.uniform(6, 18)])
        fe = rng.normal(size=3)
        (xdot,) = dyn(x, u, fe)
        assert np.abs(xdot - reference.dynamics(cfg, x, u, fe)).max() <= 1e-10
        xn, A, B = stage(x, u, fe)
        assert np.abs(xn - reference.rk4(cfg, x, u, fe, h, ns)).max() <= 1e-10
        fx = lambda z: reference.rk4(cfg, z, u, fe, h, ns)
        fu = lambda z: reference.rk4(cfg, x, z, fe, h, ns)
        A_ref = np.column_stack([_richardson(fx, x, i) for i in range(9)])
        B_ref = np.column_stack([_richardson(fu, u, i) for i in range(4)])
        assert np.abs(A - A_ref).max() <= 1e-10
        assert np.abs(B - B_ref).max() <= 1e-10
        hp = 0.12
        P = x[:3] + np.array([6.0, 1.0, -1.0])
        pi = np.array([376.0, 240.0])
        xn2, A2, B2, r2, J2 = gn(x, u, fe, hp, P, pi)
        nsp = cfg.planner.rk4_substeps
        assert np.abs(xn2 - reference.rk4(cfg, x, u, fe, hp, nsp)).max() <= 1e-10
        A2_ref = np.column_stack([_richardson(lambda z: reference.rk4(cfg, z, u, fe, hp, nsp), x, i)
                                  for i in range(9)])
        B2_ref = np.column_stack([_richardson(lambda z: reference.rk4(cfg, x, z, fe, hp, nsp), u, i)
                                  for i in range(4)])
        assert np.abs(A2 - A2_ref).max() <= 1e-10 and np.abs(B2 - B2_ref).max() <= 1e-10
        r, J = img(x, P, pi)
        assert np.abs(r2 - r).max() <= 1e-12 * (1 + np.abs(r).max())
        assert np.abs(J2 - J).max() <= 1e-12 * (1 + np.abs(J).max())
        r_ref = reference.image_residual(cfg, x, P, pi)
        assert np.abs(r - r_ref).max() <= 1e-10 * (1 + np.abs(r_ref).max())
        J_ref = np.column_stack([_richardson(lambda z: reference.image_residual(cfg, z, P, pi), x, i,
                                             h=1e-3) for i in range(9)])
        assert np.abs(J - J_ref).max() <= 1e-8 * (1 + np.abs(J_ref).max())


@pytest.mark.compiler
def test_cli_build(tmp_path):
    from tavn_gen.cli import main
    assert main(["build", "--out", str(tmp_path), "--build"]) == 0
    assert (tmp_path / "libtavn.a").is_file() and (tmp_path / "libtavn.so").is_file()


def _planner_stage_case(cfg, rng):
    """(x, u, h, λ, P): a planner stage with the target 4-10 m in front of the camera."""
    x = np.concatenate([rng.normal(size=3) * 3, rng.uniform(-0.3, 0.3, 2),
                        rng.uniform(-3, 3, 1), rng.normal(size=3)])
    u = np.array([rng.uniform(-0.3, 0.3), rng.uniform(-0.3, 0.3), rng.uniform(-1, 1),
                  rng.uniform(7, 14)])
    h = rng.uniform(0.08, 0.2)
    lam = rng.normal(size=9) * 50
    R_IC, t_IC = Camera.from_config(cfg).camera_pose(x)
    P = t_IC + R_IC @ np.array([rng.uniform(-1, 1), rng.uniform(-1, 1), rng.uniform(4, 10)])
    return x, u, h, lam, P


@pytest.mark.compiler
def test_planner_newton_stage_matches_numpy(lib, cfg):
    """tavn_planner_newton: RK4 end, A, B, r, J and the Hessian of λᵀRK4 + ½|r|² (its
    RK4 with the manifest's newton_hessian_substeps), against the NumPy reference (second
    differences, Richardson)."""
    fn = binding.ModelFunction(lib, "planner_newton")
    rng = np.random.default_rng(17)
    ns = cfg.planner.rk4_substeps
    hs = lib.manifest["planner"]["newton_hessian_substeps"]
    assert hs == max(1, ns // 2)
    pi = np.array(cfg.planner.pixel_target)
    for _ in range(3):
        x, u, h, lam, P = _planner_stage_case(cfg, rng)
        xn, A, B, Hxx, Hux, Huu, r, J = fn(x, u, np.zeros(3), h, lam, P, pi)
        assert np.abs(xn - reference.rk4(cfg, x, u, np.zeros(3), h, ns)).max() <= 1e-10
        # A, B and J of the full model (the QP's constraints and gradients are exact)
        A_ref = np.column_stack([_richardson(lambda z: reference.rk4(cfg, z, u, np.zeros(3), h, ns),
                                             x, i) for i in range(9)])
        B_ref = np.column_stack([_richardson(lambda z: reference.rk4(cfg, x, z, np.zeros(3), h, ns),
                                             u, i) for i in range(4)])
        assert np.abs(A - A_ref).max() <= 1e-10 and np.abs(B - B_ref).max() <= 1e-10
        assert np.abs(r - reference.image_residual(cfg, x, P, pi)).max() <= 1e-9
        z0 = np.concatenate([x, u])

        def L(z):
            return (lam @ reference.rk4(cfg, z[:9], z[9:], np.zeros(3), h, hs)
                    + 0.5 * np.sum(reference.image_residual(cfg, z[:9], P, pi) ** 2))

        def d2(i, j, s):
            e_i, e_j = np.zeros(13), np.zeros(13)
            e_i[i], e_j[j] = s, s
            return (L(z0 + e_i + e_j) - L(z0 + e_i - e_j) - L(z0 - e_i + e_j)
                    + L(z0 - e_i - e_j)) / (4 * s * s)

        H = np.empty((13, 13))
        for i in range(13):
            for j in range(i, 13):
                H[i, j] = H[j, i] = (4 * d2(i, j, 5e-3) - d2(i, j, 1e-2)) / 3
        Hc = np.block([[Hxx, Hux.T], [Hux, Huu]])
        assert np.abs(Hc - Hc.T).max() <= 1e-9 * (1 + np.abs(Hc).max())
        assert np.abs(Hc - H).max() <= 1e-5 * (1 + np.abs(H).max())


@pytest.mark.compiler
def test_planner_kkt_stage_matches_numpy(lib, cfg):
    """tavn_planner_kkt: RK4 end, ∇_(x,u) λᵀRK4, ∂(½|r|²)/∂x and r against NumPy
    (Richardson central differences of the reference RK4 and image residual)."""
    fn = binding.ModelFunction(lib, "planner_kkt")
    rng = np.random.default_rng(23)
    ns = cfg.planner.rk4_substeps
    pi = np.array(cfg.planner.pixel_target)
    for _ in range(5):
        x, u, h, lam, P = _planner_stage_case(cfg, rng)
        xn, gdyn, gimg, r = fn(x, u, np.zeros(3), h, lam, P, pi)
        assert np.abs(xn - reference.rk4(cfg, x, u, np.zeros(3), h, ns)).max() <= 1e-10
        r_ref = reference.image_residual(cfg, x, P, pi)
        assert np.abs(r - r_ref).max() <= 1e-9 * (1 + np.abs(r_ref).max())
        z0 = np.concatenate([x, u])
        Ld = lambda z: lam @ reference.rk4(cfg, z[:9], z[9:], np.zeros(3), h, ns)
        Li = lambda z: 0.5 * np.sum(reference.image_residual(cfg, z, P, pi) ** 2)
        g_ref = np.array([_richardson(Ld, z0, i) for i in range(13)])
        gi_ref = np.array([_richardson(Li, x, i, h=1e-3) for i in range(9)])
        assert np.abs(gdyn - g_ref).max() <= 1e-8 * (1 + np.abs(g_ref).max())
        assert np.abs(gimg - gi_ref).max() <= 1e-7 * (1 + np.abs(gi_ref).max())


def test_build_without_plant_is_byte_identical(tmp_path, cfg):
    """plant: and sensors: are host-only: a config without them generates the same bytes,
    and changing a plant value does not change generated code."""
    d = default_dict()
    del d["plant"], d["sensors"]
    codegen.generate(from_dict(d), tmp_path / "noplant")
    d = default_dict()
    d["plant"]["mass"] = 2.0
    codegen.generate(from_dict(d), tmp_path / "mass")
    codegen.generate(cfg, tmp_path / "neo")
    assert _files(tmp_path / "noplant") == _files(tmp_path / "neo") == _files(tmp_path / "mass")


def test_a_build_of_another_generator_is_not_reused(neo_build, tmp_path, cfg):
    """A folder whose manifest has this config's hash but another generator's (an older
    tavn-gen, other templates) is not taken as built for the config: it is regenerated."""
    import json
    from tavn_gen.codegen import generator_hash
    from tavn_gen.flight import _built_for, cache_dir
    man = json.loads((neo_build / "tavn_manifest.json").read_text())
    assert man["generator_hash"] == generator_hash()
    assert _built_for(neo_build, cfg)
    old = tmp_path / "old"
    old.mkdir()
    man["generator_hash"] = "0" * 64
    (old / "tavn_manifest.json").write_text(json.dumps(man))
    assert not _built_for(old, cfg)
    assert generator_hash()[:8] in cache_dir(cfg).name


def test_interrupted_generate_leaves_no_manifest(tmp_path, cfg, monkeypatch):
    """A generate that fails mid-way (here: replacing the config header) leaves no
    manifest, so the folder does not pass for built; no temporary file is left; the next
    generate completes it to the same bytes as a fresh one."""
    from tavn_gen import flight
    out = tmp_path / "gen"
    codegen.generate(cfg, out)
    d = default_dict()
    d["planner"]["N"] = cfg.planner.N + 1
    other = from_dict(d, "test")
    real = codegen.os.replace

    def failing(src, dst):
        if Path(dst).name == f"{other.prefix}_config.h":
            raise OSError("disk full")
        real(src, dst)

    monkeypatch.setattr(codegen.os, "replace", failing)
    with pytest.raises(OSError, match="disk full"):
        codegen.generate(other, out)
    monkeypatch.setattr(codegen.os, "replace", real)
    assert not list(out.glob("*_manifest.json"))
    assert not [p for p in out.iterdir() if p.name.startswith(".") and p.name != ".gitignore"]
    assert not flight._built_for(out, cfg) and not flight._built_for(out, other)
    codegen.generate(other, out)
    codegen.generate(other, tmp_path / "fresh")
    assert _files(out) == _files(tmp_path / "fresh")
    assert flight._built_for(out, other)
    assert all(p.stat().st_mode & 0o777 == 0o644 for p in out.iterdir()
               if p.is_file() and not p.name.endswith(BINARY))
