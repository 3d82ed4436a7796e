"""Write the committed seed corpus fuzz/corpus/<harness>/ (python3 fuzz/seeds.py).

Byte layout as decoded by fuzz/fuzz_input.h: per call an op byte and a flags byte, then
its arguments; per value a selector byte (0: the nominal value, 1: nominal + b/16,
4: edge value number b) and its payload.  Seeds start the fuzzer on working call
sequences (converging solves, a tracked reference) and on each hole fixed in issue 13.
"""
from pathlib import Path

ROOT = Path(__file__).resolve().parent / "corpus"


def nominal(n):
    return bytes(n)                                  # n values, selector 0


def plus(b):
    return bytes([1, b & 0xFF])                      # nominal + b/16


def edge(i):
    return bytes([4, i])                             # FZ_EDGES[i]


def tracker_seeds():
    refs = b"".join(bytes([0, 0, k]) + plus(32) + nominal(8) + nominal(4) for k in range(21))
    steps = b"".join(bytes([4, 0]) + nominal(9) + bytes([5, 0]) for _ in range(10))
    yield "track_offset", refs + steps
    yield "feedback_split", refs + bytes([2, 0]) + bytes([3, 0]) + nominal(9) + bytes([7, 0, 3])
    yield "disturbance_edges", (bytes([1, 0]) + edge(14) + nominal(2) + bytes([4, 0]) + nominal(9)
                                + bytes([1, 0]) + edge(24) + nominal(2) + bytes([4, 0]) + nominal(9))
    yield "guess_out_of_box", (bytes([6, 0, 3]) + nominal(9) + plus(40) + nominal(3)
                               + bytes([4, 0]) + nominal(9))
    yield "null_state", bytes([4, 1]) + bytes([3, 1]) + bytes([0, 3, 250])


def planner_seeds():
    solve = bytes([0, 0]) + nominal(9 + 9 + 3 + 1)
    yield "solve", solve + bytes([4, 0, 10]) + bytes([5, 0])
    yield "solve_warm", solve + solve
    yield "cold_then_solve", bytes([1, 0]) + nominal(19) + solve
    yield "tiny_tf", bytes([0, 0]) + nominal(21) + edge(3) + bytes([1, 0]) + nominal(18) + edge(4)
    yield "null_target", solve + bytes([0, 4]) + nominal(21) + nominal(1)
    yield "guess_then_solve", bytes([2, 0, 5]) + nominal(9) + plus(100) + nominal(3) + solve
    yield "long_tf", bytes([0, 0]) + nominal(21) + edge(12)
    # found by the fuzzer: a target at (5.95, 1e-160, 0) ends at the SQP iteration limit
    # after 2073 QP iterations (0.36-0.39 s natively): the planner's worst case class
    yield "iteration_limit", bytes([0, 0]) + nominal(19) + bytes([4, 4, 12])


def observer_seeds():
    init, reset = bytes([0, 0]), bytes([1, 0]) + nominal(9)
    loop = b"".join(bytes([2, 0]) + plus(i) + nominal(8) + bytes([3, 0]) + nominal(4)
                    for i in range(20))
    yield "filter", init + reset + loop + bytes([4, 0]) + bytes([5, 0])
    yield "param_edges", bytes([0, 2, 10]) + edge(0) + init + reset + loop[:60]
    yield "before_reset", bytes([2, 0]) + nominal(9) + init + bytes([4, 0]) + bytes([3, 0]) + edge(14)
    yield "input_range", init + reset + bytes([2, 0]) + edge(16) + nominal(8)


def main():
    for name, gen in (("fuzz_tracker", tracker_seeds), ("fuzz_planner", planner_seeds),
                      ("fuzz_observer", observer_seeds)):
        d = ROOT / name
        d.mkdir(parents=True, exist_ok=True)
        for seed, data in gen():
            (d / f"seed-{seed}").write_bytes(data)


if __name__ == "__main__":
    main()
