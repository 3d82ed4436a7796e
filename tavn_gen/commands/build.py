"""``tavn-gen build``: generate the standalone C folder (and compile it with --build)."""
from __future__ import annotations

from pathlib import Path

from .args import add_config_argument


def add_arguments(p):
    add_config_argument(p)
    p.add_argument("--out", default=None, metavar="DIR",
                   help="output folder (default: generated/<config name>/)")
    p.add_argument("--build", action="store_true",
                   help="also compile lib<prefix>.a and lib<prefix>.so with make")


def run(args) -> int:
    from ..codegen import compile_library, default_out, generate
    from ..config import load_config
    from .args import check_out_dir
    if args.out:
        check_out_dir("--out", args.out)
    cfg = load_config(args.config)
    out = Path(args.out) if args.out else default_out(cfg)
    res = generate(cfg, out)
    print(f"tavn-gen build: {len(res.files)} files in {out}/ (config_hash {cfg.codegen_hash()[:12]})")
    if args.build:
        so = compile_library(out)
        print(f"tavn-gen build: built {so.parent / res.manifest['library']['static']} and {so}")
    return 0
