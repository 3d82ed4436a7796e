#!/usr/bin/env bash
# Bare-metal Cortex-M7 build: the tracker and the observer (and, separately, with the
# planner) compiled and linked with arm-none-eabi-gcc + newlib (nosys stubs) into a test
# ELF; prints text/data/bss and the worst-case stack per entry point (-fcallgraph-info).
#   .ci/cortex_m7.sh [GENERATED_DIR (default generated/neo)]
set -euo pipefail
cd "$(dirname "$0")/.."
gen=${1:-generated/neo}
out=${CM7_OUT:-build/cortex-m7}
cc=${ARM_CC:-arm-none-eabi-gcc}
cpu="-mthumb -mcpu=cortex-m7 -mfpu=fpv5-d16 -mfloat-abi=hard"
cflags="-std=c99 -O2 -fno-math-errno -ffunction-sections -fdata-sections -Wall -Wextra -Wpedantic -Werror"
mkdir -p "$out/tracker" "$out/planner"
objs() {   # objs DIR EXTRA_FLAGS: compile the library and the test main into DIR
    local d=$1; shift
    for src in "$gen"/*.c tests/c/cortex_m7_main.c; do
        # shellcheck disable=SC2086
        $cc $cpu $cflags -fcallgraph-info=su "$@" -I"$gen" -c "$src" -o "$d/$(basename "${src%.c}").o"
    done
}
objs "$out/tracker"
# shellcheck disable=SC2086
$cc $cpu --specs=nosys.specs --specs=nano.specs -Wl,--gc-sections -Wl,-Map="$out/tracker.map" \
    "$out"/tracker/*.o -lm -o "$out/tracker_observer.elf"
objs "$out/planner" -DWITH_PLANNER
# shellcheck disable=SC2086
$cc $cpu --specs=nosys.specs --specs=nano.specs -Wl,--gc-sections \
    "$out"/planner/*.o -lm -o "$out/tracker_observer_planner.elf"
echo "cortex-m7: arm-none-eabi-size (bytes; the structs are in .bss):"
arm-none-eabi-size "$out/tracker_observer.elf" "$out/tracker_observer_planner.elf"
echo "cortex-m7: worst-case stack per entry point (bytes, from -fcallgraph-info=su):"
python3 .ci/stack_usage.py "$out/planner" tavn_tracker_step tavn_tracker_preparation \
    tavn_tracker_feedback tavn_observer_update tavn_observer_predict tavn_planner_solve
