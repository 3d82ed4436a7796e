# tavn_runner: the onboard executable (MAVLink 2 over UDP or serial around the onboard
# core), included by the Makefile here and built by its `all`: $(OUT)/tavn_runner.
#
# The MAVLink C headers are generated at build time by pymavlink's mavgen from the
# common.xml that ships inside the pymavlink package (nothing is downloaded, nothing
# generated is committed): $(OUT)/mavlink/.  PYTHON (the Makefile's: the project's .venv,
# else python3) must have pymavlink.  tavn_runner.c calls the core, so it is copied with the
# output folder's prefix substituted, like the core itself.
MAVLINK_DIR   = $(OUT)/mavlink
MAVLINK_STAMP = $(MAVLINK_DIR)/common/mavlink.h
RUNNER_MODS   = runner_parse runner_frames runner_thrust runner_stats runner_transport runner_inputs
RUNNER_HDRS   = $(RUNNER_MODS:%=%.h) runner_mavlink.h
RUNNER_OBJS   = $(RUNNER_MODS:%=$(OUT)/%.o)
RUNNER_MAIN_C = $(OUT)/$(P)_runner_main.c
RUNNER_MAIN_O = $(OUT)/$(P)_runner_main.o
# mavgen's headers are third-party output: -isystem keeps -Wpedantic on our code only
RUNNER_CFLAGS = -isystem $(MAVLINK_DIR) -D_POSIX_C_SOURCE=200809L
RUNNER_LDLIBS = -lpthread -lm

.PHONY: runner mavlink-headers

runner: $(OUT)/tavn_runner

mavlink-headers: $(MAVLINK_STAMP)

$(MAVLINK_STAMP): | $(OUT)
	@$(PYTHON) -c "import pymavlink" 2>/dev/null || { echo "firmware_host: $(PYTHON) has no pymavlink: pip install -r requirements.txt, or make PYTHON=/path/to/python" >&2; exit 1; }
	$(PYTHON) -m pymavlink.tools.mavgen --lang=C --wire-protocol=2.0 --output=$(MAVLINK_DIR) \
	    "$$($(PYTHON) -c 'import os, pymavlink; print(os.path.join(os.path.dirname(pymavlink.__file__), "dialects", "v20", "common.xml"))')" >/dev/null

$(OUT)/runner_%.o: runner_%.c $(RUNNER_HDRS) $(MAVLINK_STAMP) | $(OUT)
	$(CC) $(CFLAGS) $(RUNNER_CFLAGS) -I. -c $< -o $@

$(RUNNER_MAIN_C): tavn_runner.c | $(OUT)
	$(SUBST) $< > $@

$(RUNNER_MAIN_O): $(RUNNER_MAIN_C) $(CORE_H) $(RUNNER_HDRS) $(MAVLINK_STAMP) $(wildcard $(GEN)/*.h)
	$(CC) $(CFLAGS) $(RUNNER_CFLAGS) -I. -I$(OUT) -I$(GEN) -c $(RUNNER_MAIN_C) -o $@

$(OUT)/tavn_runner: $(RUNNER_MAIN_O) $(RUNNER_OBJS) $(CORE_O) $(GEN_OBJS)
	$(CC) $(CFLAGS) -o $@ $^ $(LDFLAGS) $(RUNNER_LDLIBS)

# libFuzzer harness of the input path (clang; ASan + UBSan): make fuzz-parser [FUZZ_SECONDS=60]
# [FUZZ_SEED=N: libFuzzer's random seed, fixed in CI]
CLANG ?= clang
FUZZ_SECONDS ?= 60
FUZZ_SAN = -fsanitize=fuzzer,address,undefined -fno-sanitize-recover=all
.PHONY: fuzz-parser
$(OUT)/fuzz_runner_parser: fuzz_runner_parser.c runner_parse.c runner_inputs.c runner_frames.c $(RUNNER_HDRS) $(MAVLINK_STAMP)
	$(CLANG) -std=c99 -O1 -g $(FUZZ_SAN) $(RUNNER_CFLAGS) -I. fuzz_runner_parser.c runner_parse.c runner_inputs.c runner_frames.c -lm -o $@

fuzz-parser: $(OUT)/fuzz_runner_parser
	@mkdir -p $(OUT)/fuzz-corpus
	$(PYTHON) fuzz_seeds.py $(OUT)/fuzz-seeds
	$(OUT)/fuzz_runner_parser -max_total_time=$(FUZZ_SECONDS) $(if $(FUZZ_SEED),-seed=$(FUZZ_SEED)) \
	    -print_final_stats=1 \
	    $(OUT)/fuzz-corpus $(OUT)/fuzz-seeds
