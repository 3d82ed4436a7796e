"""``tavn-gen identify``: fit the controller model's τ, k and K_D to plant flights."""
from __future__ import annotations

import sys
from importlib import resources
from pathlib import Path

from ..config import load_config
from ..identify import identify, replace_model_block, stderr_progress


def add_arguments(parser) -> None:
    parser.add_argument("--config", default=None, metavar="FILE",
                        help="vehicle config YAML, or a built-in name (default: neo)")
    parser.add_argument("--write", default=None, metavar="FILE",
                        help="write a copy of the config YAML with the model: values replaced "
                             "by the identified ones (everything else, comments included, kept)")


def _source_text(cfg) -> str:
    if cfg.source.startswith("builtin:"):
        name = cfg.source.split(":", 1)[1]
        return resources.files("tavn_gen.configs").joinpath(f"{name}.yaml").read_text()
    return Path(cfg.source).read_text()


def run(args) -> int:
    from .args import check_out_file
    if args.write:
        check_out_file("--write", args.write)       # before the identification flights
    cfg = load_config(args.config)
    stderr_progress(f"identify: flying the reference plant of {cfg.source}")
    result = identify(cfg, progress=stderr_progress)
    print(f"# controller model identified from the plant ({cfg.source})")
    print(result.table())
    if args.write:
        text = replace_model_block(_source_text(cfg), result.model_values())
        Path(args.write).write_text(text)
        stderr_progress(f"identify: wrote {args.write} (model: section replaced)")
    return 0


if __name__ == "__main__":   # pragma: no cover
    from ..cli import main
    sys.exit(main(["identify", *sys.argv[1:]]))
