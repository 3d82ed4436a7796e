# tavn-gen: `make run` (build, fly the paper scenario, print tables) and `make test`.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.installed

.PHONY: run test venv clean

venv: $(STAMP)

$(STAMP): requirements.txt pyproject.toml
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -r requirements.txt
	$(PY) -m pip install --quiet --disable-pip-version-check --no-deps -e .
	@touch $@

run: $(STAMP)
	$(VENV)/bin/tavn-gen build --build
	$(VENV)/bin/tavn-gen experiment paper-sim --out results

test: $(STAMP)
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) build *.egg-info

# --- hardening (issue 13): sanitizers, strict warnings, fuzzing, bare metal -------------
# Each target works on the committed generated/neo (GEN=... for another folder).
GEN      ?= generated/neo
SAN      := -fsanitize=address,undefined -fno-sanitize-recover=all
STRICT   := -std=c99 -O2 -Wall -Wextra -Wpedantic -Wconversion -Wshadow -Werror
SAN_ENV  := ASAN_OPTIONS=detect_leaks=1:abort_on_error=1 UBSAN_OPTIONS=print_stacktrace=1:halt_on_error=1

.PHONY: warnings sanitize fuzz-ci fuzz-long cortex-m7 stack-usage

# the generated C with the strict warning set: gcc, and clang when installed
warnings:
	@mkdir -p build/warnings
	@for cc in gcc $$(command -v clang >/dev/null 2>&1 && echo clang); do \
	    for f in $(GEN)/*.c; do \
	        $$cc $(STRICT) -I$(GEN) -c $$f -o build/warnings/$$(basename $$f .c).$$cc.o || exit 1; \
	    done; echo "warnings: $$cc $(STRICT): clean"; done

# the C regression checks and a 300-tick closed loop under ASan + UBSan (zero reports)
sanitize: warnings
	@mkdir -p build/sanitize
	gcc -std=c99 -O1 -g $(SAN) -Wall -Wextra -Wno-unused-const-variable -I$(GEN) -Itests/c \
	    tests/c/hardening.c $(GEN)/*.c -lm -o build/sanitize/hardening
	$(SAN_ENV) build/sanitize/hardening

# bounded fuzz for CI (clang with libFuzzer), 110 s in all: 90 s shared by every
# fuzz/fuzz_*.c, then 20 s of the runner's MAVLink input path (firmware_host); seed 1,
# so every CI run replays the same input sequence (fuzz-long explores with fresh seeds)
fuzz-ci: $(STAMP)
	FUZZ_SEED=1 fuzz/run.sh --budget 90 $(GEN)
	$(MAKE) -C firmware_host fuzz-parser GEN=$(CURDIR)/$(GEN) OUT=$(CURDIR)/build/fuzz-parser \
	    FUZZ_SECONDS=20 FUZZ_SEED=1

# the longer run of fuzz/README.md (FUZZ_SECONDS per harness, default 1800)
fuzz-long:
	fuzz/run.sh $${FUZZ_SECONDS:-1800} $(GEN)

# tracker + observer (and with the planner) linked bare metal for Cortex-M7
cortex-m7:
	.ci/cortex_m7.sh $(GEN)

# worst-case stack per entry point on the host (gcc -O3, as the generated Makefile)
stack-usage:
	@mkdir -p build/stack && rm -f build/stack/*.ci
	@for f in $(GEN)/*.c; do gcc -std=c99 -O3 -fno-math-errno -fcallgraph-info=su -I$(GEN) \
	    -c $$f -o build/stack/$$(basename $$f .c).o || exit 1; done
	python3 .ci/stack_usage.py build/stack tavn_tracker_step tavn_tracker_preparation \
	    tavn_tracker_feedback tavn_planner_solve tavn_planner_cold_start \
	    tavn_observer_update tavn_observer_predict
