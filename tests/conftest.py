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
