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
