"""``tavn-gen identify``: fit the controller model's τ, k and K_D to plant flights, or to
a flight log (``--log``: PX4 ULog, ROS 1/ROS 2 bag, CSV) with the thrust map and the
yaw-rate response."""
from __future__ import annotations

import math
import sys
from importlib import resources
from pathlib import Path

from ..config import ConfigError, load_config
from ..identify import identify, replace_model_block, stderr_progress
from .args import add_config_argument


def add_arguments(parser) -> None:
    add_config_argument(parser)
    parser.add_argument("--write", default=None, metavar="FILE",
                        help="write a copy of the config YAML with the model: values replaced "
                             "by the identified ones (everything else, comments included, kept)")
    g = parser.add_argument_group("identification from a flight log")
    g.add_argument("--log", default=None, metavar="FILE",
                   help="flight log: PX4 ULog (.ulg), ROS 1 bag (.bag), rosbag2 folder, or "
                        "CSV (.csv, columns: see --help-csv); fits τ, k, K_D, the thrust map "
                        "and the yaw-rate response on its excited windows")
    g.add_argument("--format", dest="log_format", choices=("ulog", "bag", "csv"), default=None,
                   help="log format (default: from the file suffix)")
    g.add_argument("--from", dest="t_from", type=float, default=None, metavar="S",
                   help="use the log from this time on (log time, s)")
    g.add_argument("--to", dest="t_to", type=float, default=None, metavar="S",
                   help="use the log up to this time (log time, s)")
    g.add_argument("--cmd-topic", default=None, metavar="TOPIC",
                   help="bag: mav_msgs/RollPitchYawrateThrust topic (default: the only one)")
    g.add_argument("--odom-topic", default=None, metavar="TOPIC",
                   help="bag: nav_msgs/Odometry topic (default: the only one)")
    g.add_argument("--mass", type=float, default=None, metavar="KG",
                   help="vehicle mass for thrust logged in N (bags; default: plant.mass)")
    g.add_argument("--figures", default=None, metavar="DIR",
                   help="write measured-vs-simulated figures per axis (PNG) to DIR "
                        "(default: identify-<log name>/)")
    g.add_argument("--no-figures", action="store_true", help="do not write figures")
    parser.add_argument("--help-csv", action="store_true",
                        help="print the CSV log format and exit")


def _source_text(cfg) -> str:
    if cfg.source.startswith("builtin:"):
        name = cfg.source.split(":", 1)[1]
        return resources.files("tavn_gen.configs").joinpath(f"{name}.yaml").read_text()
    return Path(cfg.source).read_text()


def _run_log(args, cfg) -> int:
    from ..identify import identify_log
    from ..logs import read_log
    for name, v in (("--from", args.t_from), ("--to", args.t_to), ("--mass", args.mass)):
        if v is not None and not math.isfinite(v):
            raise ConfigError(f"{name} = {v!r}: must be a finite number")
    if args.t_from is not None and args.t_to is not None and not args.t_from < args.t_to:
        raise ConfigError(f"--from = {args.t_from:g} must be < --to = {args.t_to:g}")
    if args.mass is not None and not args.mass > 0:
        raise ConfigError(f"--mass = {args.mass!r}: allowed (0, inf) kg")
    mass = args.mass if args.mass is not None else (cfg.plant.mass if cfg.plant else None)
    log = read_log(args.log, cmd_topic=args.cmd_topic, odom_topic=args.odom_topic,
                   fmt=args.log_format)
    res = identify_log(log, cfg.model.g, t_from=args.t_from, t_to=args.t_to, mass=mass)
    stderr_progress(f"identify: {log.fmt} log {log.source}: {len(log.t_cmd)} commands, "
                    f"{len(log.t_state)} states over {log.t_state[-1] - log.t_state[0]:.1f} s")
    print(f"# controller model identified from {log.source} (control period {res.h * 1e3:.1f} ms)")
    print(res.table())
    if not args.no_figures:
        out = args.figures or f"identify-{Path(args.log).stem or Path(args.log).name}"
        for f in res.figures(out):
            print(f"figure: {f}")
    if args.write:
        text = replace_model_block(_source_text(cfg), res.model_values())
        tm = res.thrust
        src = Path(log.source).name
        if tm.unit == "throttle":
            text += (f"\n# Thrust map identified from {src} by `tavn-gen identify --log`:\n"
                     f"# throttle = c0 + c1*T (T mass-normalised, m/s^2; hover throttle "
                     f"{tm.hover:.4f}, {tm.mode} fit, thrust delay {tm.delay:.3f} s).\n"
                     f"# For the onboard runner:\n# onboard:\n#   thrust_map: "
                     f"{{c0: {tm.c0:.6g}, c1: {tm.c1:.6g}}}\n")
        else:
            text += (f"\n# Thrust identified from {src} by `tavn-gen identify --log`: the "
                     f"commanded thrust (m/s^2{', N / mass' if tm.unit == 'newton' else ''}) = "
                     f"{tm.c0:.6g} + {tm.c1:.6g}*T measured (hover {tm.hover:.4g} m/s^2, "
                     f"delay {tm.delay:.3f} s).\n")
        Path(args.write).write_text(text)
        stderr_progress(f"identify: wrote {args.write} (model: section replaced, thrust map "
                        "as a comment at the end)")
    return 0


def run(args) -> int:
    if args.help_csv:
        from ..logs import CSV_DOC
        print(CSV_DOC)
        return 0
    from .args import check_out_file
    if args.write:
        check_out_file("--write", args.write)       # before the identification flights
    cfg = load_config(args.config)
    if args.log is not None:
        from ..logs import LogError
        try:
            return _run_log(args, cfg)
        except LogError as e:        # a log that cannot be used: one line, exit 2
            print(f"tavn-gen identify: log error: {e}", file=sys.stderr)
            return 2
    cfg.require("plant", "`tavn-gen identify` without --log")
    stderr_progress(f"identify: flying the reference plant of {cfg.source}")
    result = identify(cfg, progress=stderr_progress)
    print(f"# controller model identified from the plant ({cfg.source})")
    print(result.table())
    if args.write:
        from ..identify import replace_yaw_rate_block
        text = replace_model_block(_source_text(cfg), result.model_values())
        yaw = result.yaw_rate_values()
        with_yaw = replace_yaw_rate_block(text, yaw) if yaw is not None else None
        Path(args.write).write_text(with_yaw or text)
        stderr_progress(f"identify: wrote {args.write} (model: section replaced"
                        + (", onboard.yaw_rate gain and tau too)" if with_yaw else
                           "; no onboard.yaw_rate block to update)"))
    return 0


if __name__ == "__main__":   # pragma: no cover
    from ..cli import main
    sys.exit(main(["identify", *sys.argv[1:]]))
