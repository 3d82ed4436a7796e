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
    # f_max = 1e-160: the force's squares underflow (the clamp's norm is scaled since);
    # the fuzzer's input that found it (|f_ext| 2e-4 above f_max), verbatim
    yield "tiny_f_max", bytes([0, 2, 10]) + edge(4) + reset + loop + bytes([4, 0])
    yield "tiny_f_max_crash", bytes.fromhex(
        "00026204c4d40000270000002d0455d0000000000000000001000000eb01aaff001e0000000099020075"
        "7362ff000000010000000001400000013f00000000000b1bd4c4d4d4d4d4d4d4d4d4d4d4d4d402000410"
        "00000001000000fbff89000001000000fbff89ff001e00000000990200757362ff000000010000000001"
        "4000001b0200ff0000000000000001400000010000000000000b1bd4d4d4d4d4d4d4d4d4d4d4d4d4d40a"
        "00041000000001000000fbff89ff00000000990000000000000300000000000000000000000000000300"
        "000000d4d4d4d4d436343231383680808080808080808080808080801080808080808080808080808080"
        "808080808080757362ff00000001d4d4d4d4d4d4d4d4d4d42b0000d4b6d4d4d4d4d4d4d40000000099ff"
        "ffff014000001bd4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4b6d4d4d4d4d4d4d4d4d42ad4d4d4d4d4d4"
        "d4d4d438383838383838383838383838383838383838383f3838383838383838d4d4d4d4d4d4d4d48080"
        "8080d4d4d4d4d4d4d4d4d4b6d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d438383838380000000141d4"
        "d4d4d4d4d4d4d4d4d4d4d4d4b6d4d4d4d4d4d4d4d4d4d4d4d480808082808080808080800002d4c9d4d4"
        "d4d4d4d4ddd400041000000000959595d4d4d4d4d4363432313836808080808080808080808080808010"
        "808080808080808080808080808080808080808080808080808082808080808080800002d4c9d4d4d4d4"
        "d4d4ddd4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4d4b6d4d4d4d4d4d4d4d4383838d40000d4b6d4"
        "d4000410000000d4d4d4d4d400d4000004000095959500c400d40000270000002d0455d000000002d4c9"
        "383838ffffffff3838d4d4d40100ff3800390001d4d4010000")


def main():
    for name, gen in (("fuzz_tracker", tracker_seeds), ("fuzz_planner", planner_seeds),
                      ("fuzz_observer", observer_seeds)):
        d = ROOT / name
        d.mkdir(parents=True, exist_ok=True)
        for seed, data in gen():
            (d / f"seed-{seed}").write_bytes(data)


if __name__ == "__main__":
    main()
