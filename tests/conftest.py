import shutil

import numpy as np
import pytest

from tavn_gen.config import load_config


@pytest.fixture(scope="session")
def cfg():
    return load_config("neo")


@pytest.fixture
def rng():
    return np.random.default_rng(12345)


def pytest_collection_modifyitems(config, items):
    if shutil.which("gcc") or shutil.which("cc"):
        return
    skip = pytest.mark.skip(reason="no C compiler on PATH")
    for item in items:
        if "compiler" in item.keywords:
            item.add_marker(skip)


@pytest.fixture(scope="session")
def neo_build(tmp_path_factory):
    """The default config generated and compiled once per session (shared with test_qp)."""
    from tavn_gen import codegen
    out = tmp_path_factory.getbasetemp() / "tavn_neo_build"
    if not (out / "libtavn.so").is_file():
        codegen.generate(load_config("neo"), out)
        codegen.compile_library(out)
    return out


@pytest.fixture(scope="session")
def lib(neo_build):
    """The default build loaded (binding.Library)."""
    from tavn_gen import binding
    return binding.Library(neo_build)


@pytest.fixture(scope="session")
def runner_exe(neo_build, tmp_path_factory):
    """tavn_runner built warning-free (-Werror) against the session's generated folder."""
    from tavn_gen import sil
    out = tmp_path_factory.getbasetemp() / "tavn_runner_build"
    return sil.build_runner(neo_build, out,
                            cflags="-std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic -Werror")


@pytest.fixture
def onb(neo_build):
    """A fresh onboard core of the default build (tests/test_onboard*.py)."""
    from tavn_gen.binding import Onboard
    return Onboard(neo_build)


@pytest.fixture(scope="module")
def cam(cfg):
    """The default config's camera."""
    from tavn_gen.camera import Camera
    return Camera.from_config(cfg)


HOP_START = [6.0, 0.0, 9.4, 0.0, 0.0, 1.57, 0.0, 0.0, 0.0]


@pytest.fixture(scope="session")
def hop_dict():
    """``hop_dict(**changes)``: paper-sim as a mapping with the start 2 m short of the goal
    (level, facing the tag), named ``hop``, for short flights (tests of flights, sweeps and
    the cluster); ``changes`` set its extra_time, t_f_values, trials, ..."""
    from tavn_gen.scenario import default_dict

    def make(**changes):
        d = default_dict("paper-sim")
        d.update(name="hop", start=list(HOP_START))
        d.update(changes)
        return d
    return make
