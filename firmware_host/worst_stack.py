"""Worst-case stack depth of the onboard entry points from GCC's -fcallgraph-info=su
output (the .ci files): the largest sum of frame sizes along any call path, every
frame as -fstack-usage reports it.  Library calls (libm, memset) have no .ci and count
0 bytes (named in the report).  Usage: python3 worst_stack.py FILE.ci ... (make stack)."""
import re
import sys
from functools import lru_cache

NODE = re.compile(r'node: \{ title: "([^"]+)" label: "([^"\\]+)(?:\\n[^"]*?(\d+) bytes \((\w+)\))?')
EDGE = re.compile(r'edge: \{ sourcename: "([^"]+)" targetname: "([^"]+)"')
ENTRIES = ("tick", "plan_step", "plan_begin", "plan_solve", "plan_end", "set_state",
           "detection", "detection_std", "set_mission", "init")


def main(paths) -> int:
    size, edges, names = {}, {}, {}
    for p in paths:
        for line in open(p):
            m = NODE.search(line)
            if m:
                title, label, nbytes, _kind = m.groups()
                if nbytes is not None:
                    size[title] = int(nbytes)
                    names.setdefault(label, title)
                continue
            m = EDGE.search(line)
            if m:
                edges.setdefault(m.group(1), []).append(m.group(2))

    def resolve(t):          # a call into another file is named without the file
        return t if t in size else names.get(t.split(":")[-1], t)

    missing = set()

    @lru_cache(maxsize=None)
    def depth(t, stack=()):
        if t in stack:
            raise SystemExit(f"recursion through {t}")
        if t not in size:
            missing.add(t.split(":")[-1])
            return 0, (t.split(":")[-1],)
        best, path = 0, ()
        for c in edges.get(t, ()):
            d, pth = depth(resolve(c), stack + (t,))
            if d > best:
                best, path = d, pth
        return size[t] + best, (t.split(":")[-1],) + path

    prefix = next((lbl[: -len("_onboard_tick")] for lbl in names if lbl.endswith("_onboard_tick")), "tavn")
    print("| entry point | worst stack (bytes) | deepest path |")
    print("|---|---|---|")
    for e in ENTRIES:
        t = names.get(f"{prefix}_onboard_{e}")
        if t is None:
            continue
        d, path = depth(t)
        print(f"| `{prefix}_onboard_{e}` | {d} | {' → '.join(path)} |")
    print(f"\n(0 bytes counted for library calls: {', '.join(sorted(missing)) or 'none'})")
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
