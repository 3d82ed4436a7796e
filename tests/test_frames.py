"""Any multirotor frame in the plant: named frames and rotor lists give the allocation,
hover is an equilibrium for each, yaw and roll respond with the right signs; the quad-X
example config identifies, builds and flies paper-sim geometry to the goal."""
import copy
import math

import numpy as np
import pytest

from tavn_gen.config import FRAMES, ConfigError, default_dict, from_dict, load_config
from tavn_gen.plant import Plant, allocation_matrix


def _cfg(**plant):
    d = copy.deepcopy(default_dict())
    for k in ("rotor_angles_deg", "rotor_directions", "arm_length"):
        del d["plant"][k]
    d["plant"].update(plant)
    return from_dict(d)


def test_quad_x_allocation_by_hand():
    """Quad X, arm l: hubs at (±l/√2, ±l/√2); F = Σf, τx = Σ y f, τy = −Σ x f,
    τz = −Σ dir k_m f (written out, not computed from the config)."""
    c = _cfg(frame="quad_x", arm_length=0.2)
    s, km = 0.2 / math.sqrt(2), c.plant.k_m
    want = np.array([[1, 1, 1, 1],
                     [s, s, -s, -s],          # y of FL, RL, RR, FR
                     [-s, s, s, -s],          # −x
                     [-km, km, -km, km]])     # dirs +1, −1, +1, −1
    assert np.allclose(allocation_matrix(c), want, rtol=0, atol=1e-15)


@pytest.mark.parametrize("frame", sorted(FRAMES))
def test_named_frame_equals_rotor_list_and_hovers(frame):
    """A named frame and the same rotors listed explicitly fly the same; T = g from the
    hover state holds position and rotor speeds (exact equilibrium)."""
    c = _cfg(frame=frame, arm_length=0.25)
    rotors = [{"position": [0.25 * math.cos(math.radians(a)), 0.25 * math.sin(math.radians(a))],
               "direction": 1 if i % 2 == 0 else -1} for i, a in enumerate(FRAMES[frame])]
    c2 = _cfg(rotors=rotors)
    assert c.codegen_hash() == c2.codegen_hash()
    x0 = [1.0, 2.0, 10.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0]
    out = []
    for cc in (c, c2):
        p = Plant(cc)
        assert p.n_rotors == len(FRAMES[frame])
        assert p.n_rotors * cc.plant.k_f * p.hover_speed ** 2 == pytest.approx(
            cc.plant.mass * cc.model.g, rel=1e-14)
        p.reset(x0)
        p.step([0.0, 0.0, 0.0, cc.model.g], 2.0)
        assert np.abs(p.state() - x0).max() < 1e-9
        p.step([0.1, -0.05, 0.3, 10.5], 1.0)
        out.append(p.state())
    assert np.allclose(out[0], out[1], rtol=0, atol=1e-9)


@pytest.mark.parametrize("frame", ["quad_x", "quad_plus", "octo_x"])
def test_frame_yaw_and_roll_respond(frame):
    """+ψ̇ command: steady body rate kp/(kp + c_d ρ² ΣΩ/Jz)·r_ref (as for the hexacopter);
    a +roll command (φ > 0 about body x, FLU) tilts the thrust R·e3 = (0, −sin φ, cos φ)
    towards −y."""
    c = _cfg(frame=frame, arm_length=0.2)
    pc = c.plant
    p = Plant(c)
    p.reset([0.0] * 9)
    p.step([0.0, 0.0, 0.5, c.model.g], 10.0)
    kp = pc.attitude.kp_yaw_rate
    damping = pc.rotor_drag * 0.2 ** 2 * p.rotor_speeds.sum() / pc.inertia[2]
    assert p.body_rates[2] == pytest.approx(0.5 * kp / (kp + damping), rel=1e-3)
    p.reset([0.0] * 9)
    p.step([0.1, 0.0, 0.0, c.model.g / math.cos(0.1)], 2.0)
    x = p.state()
    assert x[3] == pytest.approx(0.1, abs=0.01) and x[7] < -0.5     # R e3 has −y for φ > 0


def test_rotor_list_with_own_constants_hovers():
    """An asymmetric 4-rotor list with per-rotor k_f and k_m: the mixer's hover thrusts
    give an equilibrium (rotor speeds sqrt(f_i/k_f,i))."""
    rotors = [{"position": [0.20, 0.15], "direction": 1, "k_f": 1.2e-5},
              {"position": [-0.18, 0.17], "direction": -1},
              {"position": [-0.18, -0.17], "direction": 1, "k_m": 0.02},
              {"position": [0.20, -0.15], "direction": -1, "k_f": 1.4e-5}]
    c = _cfg(rotors=rotors)
    p = Plant(c)
    f = np.array([kf * w * w for kf, w in zip((1.2e-5, c.plant.k_f, c.plant.k_f, 1.4e-5),
                                                   p.hover_speeds)])
    assert allocation_matrix(c) @ f == pytest.approx([c.plant.mass * c.model.g, 0, 0, 0], abs=1e-12)
    x0 = [0.0, 0.0, 5.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    p.reset(x0)
    p.step([0.0, 0.0, 0.0, c.model.g], 2.0)
    assert np.abs(p.state() - x0).max() < 1e-9


@pytest.mark.parametrize("plant,words", [
    ({"frame": "quad_x"}, ["arm_length", "missing"]),
    ({"frame": "tri", "arm_length": 0.2}, ["plant.frame", "quad_x"]),
    ({"frame": "quad_x", "arm_length": 0.2, "rotor_angles_deg": [0, 90, 180, 270],
      "rotor_directions": [1, -1, 1, -1]}, ["exactly one", "frame, rotor_angles_deg"]),
    ({"arm_length": 0.2}, ["exactly one", "none"]),
    ({"rotor_angles_deg": [45, 135, -135, -45], "rotor_directions": [1, 1, 1, 1],
      "arm_length": 0.2}, ["rank < 4"]),
    ({"rotor_angles_deg": [45, 135, -135], "rotor_directions": [1, -1, 1, -1],
      "arm_length": 0.2}, ["plant.rotor_directions", "4 entries", "3"]),
    ({"rotors": [{"position": [0.1, 0.1], "direction": 0}] * 4}, ["plant.rotors[0].direction"]),
    ({"rotors": [{"position": [0.1], "direction": 1}] * 4}, ["plant.rotors[0].position"]),
    ({"rotors": [{"position": [0.1, 0.1], "direction": 1, "kf": 1e-5}] * 4},
     ["plant.rotors[0].kf", "unknown key"]),
])
def test_bad_layouts_name_the_key(plant, words):
    with pytest.raises(ConfigError) as e:
        _cfg(**plant)
    for w in words:
        assert w in str(e.value), str(e.value)


def test_shipped_quad_is_a_quad_x_and_identified():
    """quad.yaml: a quad-X plant whose model: block holds its identified values."""
    from tavn_gen.identify import identify
    c = load_config("quad")
    assert c.plant.frame == "quad_x" and Plant(c).n_rotors == 4
    r = identify(c)
    for k, v in r.model_values().items():
        assert getattr(c.model, k) == pytest.approx(v, rel=1e-3), k
    assert min(r.roll.r2, r.pitch.r2, r.drag.r2) > 0.99


@pytest.mark.compiler
@pytest.mark.slow
def test_quad_builds_and_flies_paper_sim(tmp_path):
    """The quad-X config builds and flies the paper-sim geometry (OVS, t_f = 6.6 s) to
    the goal within its tighter limits (±0.35 rad, 4-18 m/s²)."""
    from tavn_gen import codegen
    from tavn_gen.flight import fly
    from tavn_gen.scenario import load_scenario
    c = load_config("quad")
    codegen.generate(c, tmp_path / "quad")
    codegen.compile_library(tmp_path / "quad")
    res = fly(c, load_scenario("paper-sim"), "ovs", 6.6, seed=0, lib=tmp_path / "quad")
    m = res.metrics
    assert m["final_pos_err"] < 0.1 and m["tracker_failures"] == 0
    assert m["in_view_frac"] == 1.0 and m["avg_px"] < 60.0
    assert np.all(np.abs(res.u[:, :2]) <= 0.35 + 1e-9)
    assert np.all((res.u[:, 3] >= 4.0 - 1e-9) & (res.u[:, 3] <= 18.0 + 1e-9))
