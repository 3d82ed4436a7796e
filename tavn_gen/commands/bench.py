"""``tavn-gen bench tracker|planner``: time the generated C code against a peer solver."""
from __future__ import annotations

import importlib

from .args import add_config_argument


def add_arguments(p):
    p.add_argument("target", choices=("tracker", "planner", "plant"), help="what to benchmark")
    add_config_argument(p)
    p.add_argument("--N", type=int, default=None, help="horizon (default: from the config)")
    p.add_argument("--steps", type=int, default=2000, help="closed-loop steps to time")
    p.add_argument("--solves", type=int, default=52,
                   help="planner: paper-sim problems to solve (default 52)")
    p.add_argument("--repeat", type=int, default=1, metavar="K",
                   help="planner: time every solve K times and keep the fastest (default 1)")
    p.add_argument("--long", action="store_true",
                   help="tracker: at least 100000 closed-loop steps and the tail of the step "
                        "times (p99.9 and max): the bounded worst case")
    p.add_argument("--random", type=int, default=0, metavar="N",
                   help="planner: also solve N random problems with C and IPOPT and report "
                        "how often they agree (default 0)")
    p.add_argument("--image-weight", type=float, default=None, metavar="W",
                   help="tracker: also time the perception-aware tracker (tracker.image_weight "
                        "= W, a target in view) on the same flight, against the plain one")
    p.add_argument("--constraints", default=None, metavar="SPEC",
                   help="soft state constraints SPEC, the keys of a constraints: block as "
                        "key=value pairs (e.g. 'z_min=8,z_max=15'); tracker: also time the "
                        "tracker with them on the same flight, against the plain one; "
                        "planner: bench with them (they replace the config's own)")
    p.add_argument("--generator", choices=("bench", "field"), default="bench",
                   help="planner --random: problems like the bench's (bench) or from any "
                        "side, target possibly behind the camera at the start (field)")


def run(args) -> int:
    from ..cli import NotAvailable
    from ..config import ConfigError
    if args.N is not None and not 1 <= args.N <= 500:
        raise ConfigError(f"--N = {args.N}: allowed [1, 500]")
    if not 1 <= args.steps <= 10_000_000:
        raise ConfigError(f"--steps = {args.steps}: allowed [1, 10000000]")
    if not 1 <= args.solves <= 10_000:
        raise ConfigError(f"--solves = {args.solves}: allowed [1, 10000]")
    if not 1 <= args.repeat <= 100:
        raise ConfigError(f"--repeat = {args.repeat}: allowed [1, 100]")
    if not 0 <= args.random <= 10_000:
        raise ConfigError(f"--random = {args.random}: allowed [0, 10000]")
    if args.long:
        if args.target != "tracker":
            raise ConfigError("--long: only for 'bench tracker'")
        args.steps = max(args.steps, 100_000)
    w = getattr(args, "image_weight", None)
    if w is not None and not (0.0 < w <= 1e6):
        raise ConfigError(f"--image-weight = {w}: allowed (0, 1000000]")
    spec = getattr(args, "constraints", None)
    if spec is not None:
        if args.target not in ("tracker", "planner"):
            raise ConfigError("--constraints: only for 'bench tracker' and 'bench planner'")
        if args.target == "tracker":
            from ..bench_tracker import parse_constraints
            args.constraints = parse_constraints(spec)
    name = f"tavn_gen.bench_{args.target}"
    try:
        mod = importlib.import_module(name)
    except ModuleNotFoundError as e:
        if e.name == name:
            raise NotAvailable(f"'tavn-gen bench {args.target}' is not available yet") from None
        raise
    return mod.run(args)
