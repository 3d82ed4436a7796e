# The onboard core (tavn_onboard.c/.h) built against a tavn-gen output folder:
#   make -C firmware_host GEN=../generated/neo            -> build/libtavn_onboard.a
#   make -C firmware_host GEN=DIR CC=aarch64-linux-gnu-gcc AR=aarch64-linux-gnu-ar
#   make -C firmware_host GEN=DIR stack                    -> frame sizes (-fstack-usage)
#   make -C firmware_host GEN=DIR sizes                    -> code size (size) of the objects
# The generated folder's prefix (its *_manifest.json) is substituted for tavn_/TAVN_,
# as `tavn-gen build` does when it copies the core into the folder's own library.
GEN    ?= ../generated/neo
CC     ?= cc
AR     ?= ar
SIZE   ?= size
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

all: $(OUT)/lib$(P)_onboard.a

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

# frame sizes of every function the core runs (core and generated solvers), largest first
stack: $(CORE_O) $(GEN_OBJS)
	@cat $(OUT)/*.su $(OUT)/gen/*.su | sed 's/^[^:]*:[0-9]*:[0-9]*://' | sort -t'	' -k2 -n -r | head -n 25

sizes: $(CORE_O) $(GEN_OBJS)
	@$(SIZE) $(CORE_O) $(GEN_OBJS)

clean:
	rm -rf $(OUT)
