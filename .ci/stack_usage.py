"""Worst-case stack per entry point from GCC's -fcallgraph-info=su output (*.ci files).

    python3 .ci/stack_usage.py DIR [ENTRY ...]

Every function's own frame (-fstack-usage) plus the deepest chain of its callees; calls
to functions without a frame in DIR (libm: sin, cos, sqrt, ...) count 0 and are listed.
Recursion or a dynamic frame is reported, never silently bounded.  Default entries:
every non-static tavn_* function found.
"""
import re
import sys
from pathlib import Path

NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"]*)"')
EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
BYTES = re.compile(r"\\n(\d+) bytes \(([^)]*)\)")


def load(folder: Path):
    frames, kinds, calls = {}, {}, {}
    for ci in sorted(folder.glob("*.ci")):
        text = ci.read_text()
        for title, label in NODE.findall(text):
            m = BYTES.search(label)
            if m:
                frames[title] = int(m.group(1))
                kinds[title] = m.group(2)
        for src, dst in EDGE.findall(text):
            calls.setdefault(src, set()).add(dst)
    return frames, kinds, calls


def worst(fn, frames, kinds, calls, stack=()):
    """(bytes, chain, notes) of the deepest path from fn."""
    if fn in stack:
        return float("inf"), [fn], {"recursion"}
    own = frames.get(fn, 0)
    notes = set()
    if fn not in frames:
        notes.add(f"external {fn}")
    elif kinds[fn] != "static":
        notes.add(f"{fn}: {kinds[fn]} frame")
    best, chain = 0, []
    for callee in sorted(calls.get(fn, ())):
        b, c, n = worst(callee, frames, kinds, calls, stack + (fn,))
        notes |= n
        if b > best:
            best, chain = b, c
    return own + best, [fn] + chain, notes


def short(name: str) -> str:
    return name.rsplit(":", 1)[-1]


def main(argv):
    folder = Path(argv[1])
    frames, kinds, calls = load(folder)
    entries = argv[2:] or sorted(n for n in frames if re.fullmatch(r"tavn_\w+", n))
    print(f"{'entry point':34s}{'stack (B)':>10s}  deepest chain")
    for e in entries:
        if e not in frames:
            print(f"{e:34s}{'?':>10s}  (not found)")
            continue
        b, chain, notes = worst(e, frames, kinds, calls)
        ext = sorted(n.split(" ", 1)[1] for n in notes if n.startswith("external "))
        other = sorted(n for n in notes if not n.startswith("external "))
        print(f"{e:34s}{b:>10}  {' > '.join(short(c) for c in chain)}"
              + (f"  [{'; '.join(other)}]" if other else ""))
        if ext:
            print(f"{'':46s}(+ libm/libc: {', '.join(short(x) for x in ext)})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv))
