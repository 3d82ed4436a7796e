"""The perception-aware tracker (``tracker.image_weight`` > 0): the converged RTI equals
IPOPT on the tracker OCP with the image term, both rebuilt independently from the
manifest; the default build has no image term; the target setter checks its input."""
import casadi as ca
import numpy as np
import pytest

from tavn_gen import binding, codegen
from tavn_gen.config import default_dict, from_dict

pytestmark = [pytest.mark.compiler, pytest.mark.slow]

WEIGHT = 2.0


@pytest.fixture(scope="module")
def img_lib(tmp_path_factory):
    d = default_dict()
    d["tracker"]["image_weight"] = WEIGHT
    cfg = from_dict(d)
    out = tmp_path_factory.mktemp("img")
    codegen.generate(cfg, out)
    codegen.compile_library(out, make_args=(
        "CFLAGS=-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror",))
    return binding.Library(out)


def _rot(ph, th, ps, lib=ca):
    c, s = lib.cos, lib.sin
    Rz = [[c(ps), -s(ps), 0], [s(ps), c(ps), 0], [0, 0, 1]]
    Ry = [[c(th), 0, s(th)], [0, 1, 0], [-s(th), 0, c(th)]]
    Rx = [[1, 0, 0], [0, c(ph), -s(ph)], [0, s(ph), c(ph)]]
    if lib is ca:
        M = lambda a: ca.vertcat(*[ca.horzcat(*r) for r in a])  # noqa: E731
        return M(Rz) @ M(Ry) @ M(Rx)
    return np.array(Rz, float) @ np.array(Ry, float) @ np.array(Rx, float)


def image_ocp_from_manifest(man):
    """Paper eq. 5 plus weight·Σ_k e(x_k)ᵀH e(x_k) (k = 0..N), from the manifest's numbers:
    model, camera (K, p_CB, R_BC), H, p_i and the weight; IPOPT, exact Hessian."""
    m, t, cam = man["model"], man["tracker"], man["camera"]
    img = t["image"]
    N, dt, ns = t["N"], t["dt"], t["rk4_substeps"]
    Q, R, P = (np.array(t[k]) for k in ("Q", "R", "P"))
    H, p_i, w = np.array(img["H"]), np.array(img["pixel_target"]), img["weight"]
    R_bc, p_cb = np.array(cam["R_bc"]), np.array(cam["p_cb"])

    def f(x, u, fe):
        Rm = _rot(x[3], x[4], x[5])
        T = u[3]
        vb = Rm.T @ x[6:9]
        acc = Rm @ ca.vertcat(-T * m["drag_kd"] * vb[0], -T * m["drag_kd"] * vb[1], T) + fe \
            + ca.vertcat(0, 0, -m["g"])
        return ca.vertcat(x[6:9], (m["k_roll"] * u[0] - x[3]) / m["tau_roll"],
                          (m["k_pitch"] * u[1] - x[4]) / m["tau_pitch"], u[2], acc)

    def F(x, u, fe):
        h = dt / ns
        for _ in range(ns):
            k1 = f(x, u, fe)
            k2 = f(x + h / 2 * k1, u, fe)
            k3 = f(x + h / 2 * k2, u, fe)
            k4 = f(x + h * k3, u, fe)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def e(x, Pw):
        pc = R_bc.T @ (_rot(x[3], x[4], x[5]).T @ (Pw - x[0:3]) - p_cb)
        return ca.vertcat(cam["fx"] * pc[0] / pc[2] + cam["cx"] - p_i[0],
                          cam["fy"] * pc[1] / pc[2] + cam["cy"] - p_i[1])

    opti = ca.Opti()
    X, U = opti.variable(9, N + 1), opti.variable(4, N)
    x0, Xr, Ur = opti.parameter(9), opti.parameter(9, N + 1), opti.parameter(4, N)
    fe, Pw = opti.parameter(3), opti.parameter(3)
    J = 0
    for k in range(N + 1):
        ek = e(X[:, k], Pw)
        J += w * (H[0] * ek[0] ** 2 + H[1] * ek[1] ** 2)
        if k == N:
            break
        J += ca.sumsqr(np.sqrt(Q) * (X[:, k] - Xr[:, k])) + ca.sumsqr(np.sqrt(R) * (U[:, k] - Ur[:, k]))
        opti.subject_to(X[:, k + 1] == F(X[:, k], U[:, k], fe))
        opti.subject_to(opti.bounded(np.array(t["u_min"]), U[:, k], np.array(t["u_max"])))
    J += ca.sumsqr(np.sqrt(P) * (X[:, N] - Xr[:, N]))
    opti.subject_to(X[:, 0] == x0)
    opti.minimize(J)
    opti.solver("ipopt", {"print_time": False},
                {"print_level": 0, "sb": "yes", "tol": 1e-12, "max_iter": 1000})
    return dict(opti=opti, X=X, U=U, x0=x0, Xr=Xr, Ur=Ur, fe=fe, Pw=Pw, e=e)


def _target_in_view(rng, man, x):
    """A world point the camera at state x sees at a random depth 4-10 m, off centre."""
    cam = man["camera"]
    pc = np.array([rng.uniform(-1.5, 1.5), rng.uniform(-1.0, 1.0), rng.uniform(4, 10)])
    return x[:3] + _rot(*x[3:6], lib=np) @ (np.array(cam["p_cb"]) + np.array(cam["R_bc"]) @ pc)


def test_manifest_describes_the_image_term(img_lib, lib):
    img = img_lib.manifest["tracker"]["image"]
    assert img["weight"] == WEIGHT and len(img["H"]) == 2 and img["min_depth"] > 0
    assert "tavn_tracker_image" in {f["name"] for f in img_lib.manifest["functions"]}
    assert "image" not in lib.manifest["tracker"]          # the default: paper eq. 5
    assert "tavn_tracker_image" not in {f["name"] for f in lib.manifest["functions"]}


def test_converged_tracker_equals_ipopt_with_the_image_term(img_lib):
    man = img_lib.manifest
    o = image_ocp_from_manifest(man)
    N = man["tracker"]["N"]
    hover = np.array([0, 0, 0, man["model"]["g"]])
    u_min, u_max = np.array(man["tracker"]["u_min"]), np.array(man["tracker"]["u_max"])
    rng = np.random.default_rng(77)
    moved = []
    for case in range(8):
        x0 = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.2, 0.2, 2),
                             rng.uniform(-0.5, 0.5, 1), rng.uniform(-0.5, 0.5, 3)])
        xr = np.zeros(9)
        xr[:3] = rng.uniform(-1, 1, 3)
        xr[5] = rng.uniform(-0.5, 0.5)
        fe = rng.uniform(-0.5, 0.5, 3)
        Pw = _target_in_view(rng, man, x0)
        Xr, Ur = np.tile(xr, (N + 1, 1)), np.tile(hover, (N, 1))
        t = binding.Tracker(img_lib)
        t.set_references(Xr, Ur)
        t.set_disturbance(fe)
        t.set_target(Pw)
        for k in range(N + 1):
            t.set_guess(k, x0, hover if k < N else None)
        for it in range(300):
            s, _ = t.step_status(x0)
            assert s in (0, binding.QP_MAX_ITER)
            X, U = t.solution()
            assert np.all(U >= u_min) and np.all(U <= u_max)
            if it > 6 and s == 0 and np.abs(X - Xp).max() < 1e-11 and np.abs(U - Up).max() < 1e-11:
                break
            Xp, Up = X, U
        opti = o["opti"]
        for key, val in (("x0", x0), ("Xr", Xr.T), ("Ur", Ur.T), ("fe", fe), ("Pw", Pw)):
            opti.set_value(o[key], val)
        opti.set_initial(o["X"], np.tile(x0, (N + 1, 1)).T)
        opti.set_initial(o["U"], Ur.T)
        sol = opti.solve()
        Xi, Ui = np.array(sol.value(o["X"])).T, np.array(sol.value(o["U"])).T
        assert np.abs(X - Xi).max() <= 1e-6, case
        assert np.abs(U - Ui).max() <= 1e-6, case
        # the image term matters: without it the tracker ends elsewhere
        t0 = binding.Tracker(img_lib)
        t0.set_references(Xr, Ur)
        t0.set_disturbance(fe)
        for k in range(N + 1):
            t0.set_guess(k, x0, hover if k < N else None)
        for _ in range(60):
            t0.step_status(x0)
        moved.append(np.abs(t0.solution()[1] - U).max())
    assert min(moved) > 1e-3


def test_set_target_checks_its_input(img_lib):
    t = binding.Tracker(img_lib)
    for bad in ([np.nan, 0, 0], [0, np.inf, 0]):
        with pytest.raises(binding.TrackerError, match="set_target"):
            t.set_target(bad)
    with pytest.raises(ValueError):
        t.set_target([1.0, 2.0])
    # a target behind the camera: no image term at those stages, a finite command
    t.set_target([-50.0, 0.0, 0.0])
    s, u = t.step_status(np.zeros(9))
    assert s == 0 and np.all(np.isfinite(u))


def test_flight_with_the_image_term(cfg, img_lib, neo_build):
    """A short flight (2 m hop to the paper-sim goal): the flight loop gives the tracker the
    detected target; it keeps the tag nearer p_i than the plain tracker on the same seed,
    and still reaches the goal without tracker failures, though more slowly (the image
    term resists the tilt that accelerates the vehicle: 0.10 m off 1 s after t_f)."""
    from tavn_gen.config import default_dict as cdict
    from tavn_gen.flight import fly
    from tavn_gen.scenario import default_dict as sdict, from_dict as sfrom
    d = sdict("paper-sim")
    d.update(name="hop", start=[6.0, 0.0, 9.4, 0.0, 0.0, 1.57, 0.0, 0.0, 0.0],
             extra_time=3.0, t_f_values=[3.0], trials=1)
    hop = sfrom(d)
    c = cdict()
    c["tracker"]["image_weight"] = WEIGHT
    cfg_img = from_dict(c)
    r_img = fly(cfg_img, hop, "ovs", 3.0, seed=4, lib=img_lib.folder)
    r = fly(cfg, hop, "ovs", 3.0, seed=4, lib=neo_build)
    assert r_img.metrics["tracker_failures"] == 0 and r_img.metrics["final_pos_err"] < 0.05
    assert r_img.metrics["avg_px"] < r.metrics["avg_px"]
    assert not np.array_equal(r_img.u, r.u)
