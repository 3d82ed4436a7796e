"""firmware_host/runner_frames.c (the runner's NED/FRD <-> ENU/FLU conversions) against the
NumPy ones of tavn_gen.sil / tavn_gen.rotations, written apart."""
import ctypes
import shutil
import subprocess

import numpy as np
import pytest

from tavn_gen import sil
from tavn_gen.rotations import euler_to_R, euler_to_quat, quat_to_R

pytestmark = pytest.mark.compiler


@pytest.fixture(scope="module")
def frames(tmp_path_factory):
    cc = shutil.which("gcc") or shutil.which("cc")
    so = tmp_path_factory.mktemp("frames") / "librunner_frames.so"
    subprocess.run([cc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror", "-fPIC",
                    "-shared", str(sil.firmware_dir() / "runner_frames.c"), "-lm", "-o", str(so)],
                   check=True)
    lib = ctypes.CDLL(str(so))
    return lib


def _call(fn, x, n_out):
    a = (ctypes.c_double * len(x))(*x)
    out = (ctypes.c_double * n_out)()
    fn(a, out)
    return np.array(out[:])


def _same_rotation(q1, q2):
    return np.allclose(quat_to_R(q1), quat_to_R(q2), atol=1e-12)


def test_attitude_conversions_match_numpy(frames, rng):
    for _ in range(300):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        c = _call(frames.runner_q_enu_flu_to_ned_frd, q, 4)
        assert _same_rotation(c, sil.q_enu_flu_to_ned_frd(q))
        back = _call(frames.runner_q_ned_frd_to_enu_flu, c, 4)
        assert _same_rotation(back, q)
    # yaw_NED = pi/2 - yaw_ENU for a level attitude; roll kept, pitch negated
    for yaw in np.linspace(-3, 3, 13):
        c = _call(frames.runner_q_enu_flu_to_ned_frd, euler_to_quat(0.1, 0.2, yaw), 4)
        R = quat_to_R(c)
        assert np.isclose(np.arctan2(R[1, 0], R[0, 0]), np.angle(np.exp(1j * (np.pi / 2 - yaw))))


def test_euler_and_vectors_match_numpy(frames, rng):
    for _ in range(200):
        rpy = rng.uniform([-1.5, -1.5, -3.1], [1.5, 1.5, 3.1])
        q = _call(frames.runner_q_from_euler, rpy, 3 + 1)
        assert _same_rotation(q, euler_to_quat(*rpy))
        R = euler_to_R(*rpy).ravel()
        assert np.allclose(_call(frames.runner_euler_from_R, R, 3), rpy, atol=1e-10)
        v = rng.normal(size=3)
        assert np.allclose(_call(frames.runner_enu_ned, v, 3), sil.enu_to_ned(v))
        assert np.allclose(_call(frames.runner_flu_frd, v, 3), sil.D_FLU_FRD @ v)
