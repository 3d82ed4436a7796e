#!/usr/bin/env bash
# Bounded fuzzing: build every fuzz/fuzz_*.c with libFuzzer, AddressSanitizer and UBSan
# against a generated folder and run each for SECONDS from its committed seed corpus
# fuzz/corpus/<name>/ (new inputs go to build/fuzz/corpus/<name>/, never into the repo).
#
#   fuzz/run.sh [SECONDS_PER_HARNESS (default 25) | --budget TOTAL_SECONDS] [GENERATED_DIR]
#
# --budget shares TOTAL_SECONDS of fuzzing among all harnesses (CI: make fuzz-ci), so the
# bound holds however many harnesses there are.  GENERATED_DIR defaults to generated/neo.
#
# Harness convention (fuzz/README.md): fuzz/fuzz_<name>.c defines LLVMFuzzerTestOneInput,
# is linked with every GENERATED_DIR/*.c and with the sources named on an optional line
#   /* fuzz-extra-sources: path/a.c path/b.c */
# (their folders are added to the include path), and checks its invariants with abort().
# FUZZ_ONLY=fuzz_<name> runs one harness, FUZZ_OUT=DIR builds elsewhere than build/fuzz.
# FUZZ_SEED=N fixes libFuzzer's random seed (CI: 1), so a run explores the same inputs
# in the same order on every machine (a faster one further along the same sequence).
# Exit status: non-zero when a harness fails to build or finds a crash.
set -euo pipefail
cd "$(dirname "$0")/.."
harnesses=(fuzz/${FUZZ_ONLY:-fuzz_*}.c)    # FUZZ_ONLY=fuzz_tracker: one harness
if [ "${1:-}" = "--budget" ]; then
    secs=$(( ${2:?--budget needs seconds} / ${#harnesses[@]} ))
    shift 2
else
    secs=${1:-25}
    shift $(( $# > 0 ? 1 : 0 ))
fi
[ "$secs" -ge 1 ] || secs=1
gen=${1:-generated/neo}
out=${FUZZ_OUT:-build/fuzz}
cc=${CLANG:-clang}
san="-fsanitize=address,undefined -fno-sanitize-recover=all"
mkdir -p "$out/obj"
for src in "$gen"/*.c; do                 # the library once, instrumented for coverage
    obj="$out/obj/$(basename "${src%.c}").o"
    case "$src" in                        # CasADi's straight-line model code: sanitized,
        *_model.c) cov="-O2" ;;           # optimised, no coverage (nothing to explore)
        *) cov="-O2 -fsanitize=fuzzer-no-link" ;;
    esac
    if [ ! "$obj" -nt "$src" ]; then
        # shellcheck disable=SC2086
        $cc -std=c99 -g $cov $san -I"$gen" -c "$src" -o "$obj"
    fi
done
status=0
for h in "${harnesses[@]}"; do
    name=$(basename "${h%.c}")
    extra=$(sed -n 's|^/\* fuzz-extra-sources: \(.*\) \*/$|\1|p' "$h")
    incs=""
    for e in $extra; do incs="$incs -I$(dirname "$e")"; done
    echo "fuzz: building $name"
    # shellcheck disable=SC2086
    $cc -std=c99 -O1 -g $san -fsanitize=fuzzer -I"$gen" -Itests/c -Ifuzz $incs "$h" $extra \
        "$out"/obj/*.o -lm -o "$out/$name"
    mkdir -p "$out/corpus/$name" "fuzz/corpus/$name"
    echo "fuzz: running $name for ${secs} s"
    if ! "$out/$name" -max_total_time="$secs" ${FUZZ_SEED:+-seed="$FUZZ_SEED"} \
            -timeout=180 -rss_limit_mb=2048 \
            -print_final_stats=1 -artifact_prefix="$out/$name-" \
            "$out/corpus/$name" "fuzz/corpus/$name" >"$out/$name.log" 2>&1; then
        echo "fuzz: $name FAILED (log $out/$name.log, input $out/$name-*)"
        tail -40 "$out/$name.log"
        status=1
    fi
    grep -E "^stat::number_of_executed_units|^stat::peak_rss_mb|^#[0-9]+.*DONE" "$out/$name.log" \
        | sed "s/^/fuzz: $name: /" || true
done
exit $status
