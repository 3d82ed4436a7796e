"""Checks of command-line values shared by the subcommands: each raises
:class:`~tavn_gen.config.ConfigError` (exit 2) naming the option and the allowed range,
before any work is done."""
from __future__ import annotations

from pathlib import Path

from ..config import PLANNER_TF_MAX as TF_MAX
from ..config import PLANNER_TF_MIN as TF_MIN
from ..config import ConfigError, cut
from ..config import check_tf as config_check_tf

SEED_MAX = 2 ** 63 - 1


def check_tf(option: str, tf) -> float:
    """A final time in [TF_MIN, TF_MAX] s (:func:`tavn_gen.config.check_tf`)."""
    return config_check_tf(tf, option)


def check_int(option: str, value, lo: int, hi: int) -> int:
    """An integer option in [lo, hi] (None passes: the option's default applies)."""
    if value is None:
        return value
    if not lo <= value <= hi:
        raise ConfigError(f"{option} = {value}: allowed [{lo}, {hi}]")
    return int(value)


def check_seed(value):
    """A seed in [0, 2^63 - 1] (None passes)."""
    return check_int("--seed", value, 0, SEED_MAX)


def check_out_file(option: str, path) -> Path:
    """A file to write: not a directory, in a directory that exists."""
    p = Path(path)
    if p.is_dir():
        raise ConfigError(f"{option} {cut(str(p))!r}: is a directory; expected a file path")
    if not p.parent.is_dir():
        raise ConfigError(f"{option} {cut(str(p))!r}: directory {cut(str(p.parent))!r} "
                          "does not exist")
    return p


def check_out_dir(option: str, path) -> Path:
    """A directory to write into (created when missing): neither it nor a parent a file."""
    p = Path(path)
    for q in (p, *p.parents):
        if q.exists():
            if not q.is_dir():
                raise ConfigError(f"{option} {cut(str(p))!r}: {cut(str(q))!r} is a file; "
                                  "expected a directory")
            break
    return p
