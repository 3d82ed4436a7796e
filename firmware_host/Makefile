# The onboard core (tavn_onboard.c/.h) built against a tavn-gen output folder:
#   make -C firmware_host GEN=../generated/neo            -> build/libtavn_onboard.a
#   make -C firmware_host GEN=DIR CC=aarch64-linux-gnu-gcc AR=aarch64-linux-gnu-ar
#   make -C firmware_host GEN=DIR stack                    -> worst stack per entry point
#                                                             (GCC >= 10: -fcallgraph-info=su)
#   make -C firmware_host GEN=DIR sizes                    -> code size (size) of the objects
#   make -C firmware_host GEN=DIR runner                   -> build/tavn_runner (runner.mk)
# The generated folder's prefix (its *_manifest.json) is substituted for tavn_/TAVN_,
# as `tavn-gen build` does when it copies the core into the folder's own library.
GEN    ?= ../generated/neo
CC     ?= cc
AR     ?= ar
SIZE   ?= size
# the project's .venv when there is one (it has pymavlink, for runner.mk's mavgen)
PYTHON ?= $(if $(wildcard $(CURDIR)/../.venv/bin/python),$(CURDIR)/../.venv/bin/python,python3)
CFLAGS ?= -std=c99 -O2 -fno-math-errno -Wall -Wextra -Wpedantic
OUT    ?= build

P  := $(shell sed -n 's/.*"prefix": *"\([a-z][a-z0-9_]*\)".*/\1/p' $(wildcard $(GEN)/*_manifest.json) | head -n 1)
PU := $(shell echo $(P) | tr a-z A-Z)
ifeq ($(P),)
$(error GEN=$(GEN) is not a tavn-gen output folder (no *_manifest.json with a prefix))
endif

SUBST = sed -e 's/\([^A-Za-z0-9_]\)tavn_/\1$(P)_/g' -e 's/^tavn_/$(P)_/' \
            -e 's/\([^A-Za-z0-9_]\)TAVN_/\1$(PU)_/g' -e 's/^TAVN_/$(PU)_/'
CORE_C  = $(OUT)/$(P)_onboard.c
CORE_H  = $(OUT)/$(P)_onboard.h
CORE_O  = $(OUT)/$(P)_onboard.o
GEN_SRCS = $(filter-out $(GEN)/$(P)_onboard.c,$(wildcard $(GEN)/$(P)_*.c))
GEN_OBJS = $(patsubst $(GEN)/%.c,$(OUT)/gen/%.o,$(GEN_SRCS))

.PHONY: all stack sizes clean

all: $(OUT)/lib$(P)_onboard.a $(OUT)/tavn_runner

$(OUT) $(OUT)/gen:
	mkdir -p $@

$(CORE_C): tavn_onboard.c | $(OUT)
	$(SUBST) $< > $@

$(CORE_H): tavn_onboard.h | $(OUT)
	$(SUBST) $< > $@

$(CORE_O): $(CORE_C) $(CORE_H) $(wildcard $(GEN)/*.h)
	$(CC) $(CFLAGS) -fstack-usage -I$(OUT) -I$(GEN) -c $(CORE_C) -o $@

$(OUT)/lib$(P)_onboard.a: $(CORE_O)
	$(AR) rcs $@ $(CORE_O)

$(OUT)/gen/%.o: $(GEN)/%.c $(wildcard $(GEN)/*.h) | $(OUT)/gen
	$(CC) $(CFLAGS) -fstack-usage -I$(GEN) -c $< -o $@

# the worst stack depth of every entry point: frame sizes (as -fstack-usage reports them)
# summed along the deepest path of GCC's call graph
CI_OBJS = $(OUT)/ci/$(P)_onboard.o $(patsubst $(GEN)/%.c,$(OUT)/ci/%.o,$(GEN_SRCS))

$(OUT)/ci:
	mkdir -p $@

$(OUT)/ci/$(P)_onboard.o: $(CORE_C) $(CORE_H) | $(OUT)/ci
	$(CC) $(CFLAGS) -fcallgraph-info=su -I$(OUT) -I$(GEN) -c $(CORE_C) -o $@

$(OUT)/ci/%.o: $(GEN)/%.c $(wildcard $(GEN)/*.h) | $(OUT)/ci
	$(CC) $(CFLAGS) -fcallgraph-info=su -I$(GEN) -c $< -o $@

stack: $(CI_OBJS)
	@$(PYTHON) worst_stack.py $(OUT)/ci/*.ci

sizes: $(CORE_O) $(GEN_OBJS)
	@$(SIZE) $(CORE_O) $(GEN_OBJS)

clean:
	rm -rf $(OUT)

include runner.mk
