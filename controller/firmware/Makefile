# AHS-II reference ECU firmware: portable core + Linux SocketCAN platform layer.
#
#   make -C controller/firmware            # everything: build/libahs2core.so, build/ahs2_ecu,
#                                          # build/ahs2_ecu.a2l (its A2L, addresses from the ELF)
#   make -C controller/firmware lib        # the core as a shared library (controller/ccore.py)
#   make -C controller/firmware size stack # text/data/bss of the core, worst stack (-fstack-usage)
#
# The codec (cantools generate_c_source) and the calibration header (controller/export_c.py)
# are generated into build/gen by every make run (gen.py rewrites a file only when its
# content changes), never committed: they cannot be stale. See docs/ecu.md.

ROOT := $(abspath ../..)
PYTHON ?= $(shell test -x $(ROOT)/.venv/bin/python && echo $(ROOT)/.venv/bin/python || echo python3)
CALIBRATION ?=
DBC ?=
CC ?= gcc

BUILD ?= build
GEN := $(BUILD)/gen
OBJ := $(BUILD)/obj

CFLAGS_BASE := -std=c11 -Wall -Wextra -Werror -O2 -ffp-contract=off -fno-fast-math \
               -fPIC -fstack-usage -fcallgraph-info=su -Isrc -I$(GEN)
CFLAGS ?=
ALL_CFLAGS := $(CFLAGS_BASE) $(CFLAGS)

CORE_SRC := src/ahs2_core.c src/ahs2_e2e.c
CORE_OBJ := $(CORE_SRC:src/%.c=$(OBJ)/%.o)
ECU_SRC := src/ahs2_node.c src/ahs2_xcp.c src/platform_linux.c
ECU_OBJ := $(ECU_SRC:src/%.c=$(OBJ)/%.o) $(OBJ)/ahs2_bench.o

GEN_FILES := $(GEN)/ahs2_cal.h $(GEN)/ahs2_cal_page.h $(GEN)/ahs2_xcp_map.h $(GEN)/ahs2_bench.h $(GEN)/ahs2_bench.c $(GEN)/ahs2_build_info.h
GEN_ARGS := $(if $(CALIBRATION),--calibration $(abspath $(CALIBRATION))) \
            $(if $(DBC),--dbc $(abspath $(DBC)))

.PHONY: all lib ecu a2l bench gen size stack clean FORCE

all: lib ecu a2l

lib: $(BUILD)/libahs2core.so
ecu: $(BUILD)/ahs2_ecu
# the A2L with the addresses the linker gave the ECU's calibration page (controller/firmware/a2l.py)
a2l: $(BUILD)/ahs2_ecu.a2l
bench: $(BUILD)/bench_decide

# Runs on every make: regenerates from the DBC and the calibration, rewrites only what
# changed, so the objects below recompile exactly when their generated inputs changed.
$(GEN)/inputs.json: FORCE
	@mkdir -p $(GEN)
	cd $(ROOT) && $(PYTHON) -m controller.firmware.gen --out $(abspath $(GEN)) $(GEN_ARGS)

$(GEN_FILES): $(GEN)/inputs.json ;

gen: $(GEN)/inputs.json

$(OBJ)/%.o: src/%.c $(GEN_FILES) $(wildcard src/*.h) Makefile
	@mkdir -p $(OBJ)
	$(CC) $(ALL_CFLAGS) -c -o $@ $<

$(OBJ)/ahs2_bench.o: $(GEN)/ahs2_bench.c $(GEN)/ahs2_bench.h Makefile
	@mkdir -p $(OBJ)
	$(CC) $(ALL_CFLAGS) -c -o $@ $<

# host tool for benchmarks/bench_firmware.py (not part of the firmware)
$(BUILD)/bench_decide: src/host/bench_decide.c $(CORE_OBJ)
	$(CC) $(ALL_CFLAGS) -o $@ $^ -lm

# the library also carries the portable node and the generated codec, so that tests and the
# runner's offline C node can drive the whole firmware (without a CAN socket) from Python,
# and a host clock for the node's ExecTime
$(BUILD)/libahs2core.so: $(CORE_OBJ) $(OBJ)/ahs2_node.o $(OBJ)/ahs2_xcp.o $(OBJ)/ahs2_bench.o \
                         $(OBJ)/ahs2_host_clock.o
	$(CC) -shared -o $@ $^ -lm

$(BUILD)/ahs2_ecu: $(ECU_OBJ) $(CORE_OBJ)
	$(CC) -o $@ $^ -lm -Wl,-Map=$(BUILD)/ahs2_ecu.map

$(BUILD)/ahs2_ecu.a2l: $(BUILD)/ahs2_ecu $(GEN)/inputs.json
	cd $(ROOT) && $(PYTHON) -m controller.firmware.a2l --elf $(abspath $<) --out $(abspath $@) \
	    $(GEN_ARGS)

size: $(CORE_OBJ)
	size $(CORE_OBJ)

stack: $(CORE_OBJ)
	@cat $(CORE_OBJ:.o=.su) | sort -t'	' -k2 -n -r

clean:
	rm -rf $(BUILD)

FORCE:
