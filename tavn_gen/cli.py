"""The ``tavn-gen`` command line."""
from __future__ import annotations

import argparse
import sys

from .config import ConfigError, load_config

_COMMANDS = {
    "config": "show the resolved, validated vehicle config",
    "identify": "identify the controller model (tau, k, K_D, thrust map) from plant step responses or a flight log (--log)",
    "build": "generate the standalone C tracker and planner (and --build to compile)",
    "plan": "compute an OVS or PBVS trajectory for a scenario",
    "fly": "fly one closed-loop simulation with the generated tracker",
    "experiment": "run the paper-sim experiment and print the paper's tables",
    "bench": "benchmark the generated C code against a peer solver",
    "sweep": "fly experiment flights over a grid of scenario and config values",
}


class NotAvailable(RuntimeError):
    """A subcommand whose implementation has not landed yet."""


def _add_config(p):
    from .commands.args import add_config_argument
    add_config_argument(p)


def _cmd_config(args) -> int:
    import yaml
    cfg = load_config(args.config)
    print(f"# source: {cfg.source}\n# config_hash: {cfg.hash()}\n"
          f"# codegen_hash: {cfg.codegen_hash()} (what generated code depends on)")
    d = cfg.to_dict()
    d["derived"] = {"H": [float(h) for h in cfg.H.diagonal()]}
    print(yaml.safe_dump(d, sort_keys=False, default_flow_style=None), end="")
    return 0


# Subcommands implemented in their own modules: tavn_gen.commands.<name> provides
# add_arguments(parser) and run(args) -> exit code.
_MODULES = ("identify", "build", "plan", "fly", "experiment", "bench", "sweep")


def _command_module(name):
    import importlib
    try:
        return importlib.import_module(f"tavn_gen.commands.{name}")
    except ModuleNotFoundError as e:
        if e.name == f"tavn_gen.commands.{name}":
            return None
        raise


def _not_available(name):
    def run(args):
        raise NotAvailable(f"'tavn-gen {name}' is not available yet")
    return run


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="tavn-gen", description=(
        "Code-generating controller toolkit for target-aware visual navigation of multirotors."))
    from . import __version__
    ap.add_argument("--version", action="version", version=f"tavn-gen {__version__}")
    sub = ap.add_subparsers(dest="command", metavar="COMMAND")
    sub.required = True
    p = sub.add_parser("config", help=_COMMANDS["config"], description=_COMMANDS["config"])
    csub = p.add_subparsers(dest="action", metavar="ACTION")
    csub.required = True
    show = csub.add_parser("show", help="print the resolved config as YAML")
    _add_config(show)
    for name in _MODULES:
        p = sub.add_parser(name, help=_COMMANDS[name], description=_COMMANDS[name])
        mod = _command_module(name)
        if mod is None:
            _add_config(p)
            p.set_defaults(_run=_not_available(name))
        else:
            mod.add_arguments(p)
            p.set_defaults(_run=mod.run)
    return ap


def main(argv=None) -> int:
    ap = build_parser()
    args = ap.parse_args(argv)
    handler = getattr(args, "_run", None) or _cmd_config
    try:
        return handler(args)
    except KeyboardInterrupt:
        print("tavn-gen: interrupted", file=sys.stderr)
        return 130
    except ConfigError as e:
        print(f"tavn-gen: config error: {e}", file=sys.stderr)
        return 2
    except NotAvailable as e:
        print(f"tavn-gen: {e}", file=sys.stderr)
        return 3
    except (ValueError, RuntimeError, OSError) as e:
        print(f"tavn-gen {args.command}: error: {e}", file=sys.stderr)
        return 1


if __name__ == "__main__":
    sys.exit(main())
