"""Checks of command-line values shared by the subcommands, and the option blocks more
than one subcommand declares.  Each check raises :class:`~tavn_gen.config.ConfigError`
(exit 2) naming the option and the allowed range, before any work is done."""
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


# --------------------------------------------------------------- shared option blocks
def add_config_argument(p) -> None:
    """--config, of every subcommand that loads a vehicle config."""
    p.add_argument("--config", default=None, metavar="FILE",
                   help="vehicle config YAML, or a built-in name (default: neo)")


def add_plan_latency_argument(p) -> None:
    """--plan-latency of ``tavn-gen fly`` and ``tavn-gen experiment``."""
    p.add_argument("--plan-latency", type=float, default=None, metavar="S",
                   help="modelled planning latency: a plan is handed to the control loop this "
                        "long after its detection, rounded up to whole ticks (default: one "
                        "control period; 0 = idealised, planned before the tick)")


def add_scenario_arguments(p) -> None:
    """The scenario (positional) and --config of ``tavn-gen experiment`` and ``sweep``."""
    p.add_argument("scenario", nargs="?", default="paper-sim", metavar="NAME|FILE",
                   help="built-in scenario name or scenario YAML (default: paper-sim)")
    add_config_argument(p)


def add_cluster_arguments(p) -> None:
    """--scheduler, --retries, --worker-lib of ``tavn-gen experiment`` and ``tavn-gen sweep``."""
    p.add_argument("--scheduler", default=None, metavar="ADDRESS",
                   help="fly on a Dask distributed cluster: a scheduler address "
                        "(tcp://host:8786) or local[:N] for N local worker processes "
                        "(default: this machine's process pool)")
    p.add_argument("--retries", type=int, default=1,
                   help="with --scheduler: retries of a flight that raised (default 1)")
    p.add_argument("--worker-lib", choices=("ship", "build"), default="ship",
                   help="with --scheduler: ship the generated sources to the workers "
                        "(compiled there) or let each worker generate them from the config")


def check_cluster_arguments(args) -> None:
    """ConfigError (exit 2) for a bad --scheduler local:N or --retries, before any flight."""
    from ..cluster import check_retries, parse_local
    if args.scheduler is not None:
        parse_local(args.scheduler)
    check_retries(args.retries)
