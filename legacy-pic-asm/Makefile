# Builds the legacy joint-board firmware (one image per link, links 1..6) and
# the gpsim bridge module used by the system tests (tests/src/gpsim.rs).
#
#   make            both
#   make hex        build/joint-link{1..6}.hex   (needs gputils: gpasm)
#   make bridge     build/libgpsim-bridge.so     (needs gpsim-dev, libglib2.0-dev, g++, pkg-config)
#   make clean

BUILD  := build
LINKS  := 1 2 3 4 5 6
HEXES  := $(foreach l,$(LINKS),$(BUILD)/joint-link$(l).hex)
GPASM  ?= gpasm
# Extra assembly-time options, e.g. GPASM_FLAGS="-D CMD_WATCHDOG_MS=0" (with
# BUILD=build-nowatchdog to keep such images apart from the default ones).
GPASM_FLAGS ?=
CXX    ?= g++
# gpsim-dev ships headers in /usr/include/gpsim and libgpsim.so but no .pc file;
# its headers include glib.
GPSIM_CFLAGS ?= -I/usr/include/gpsim $(shell pkg-config --cflags glib-2.0)
GPSIM_LIBS   ?= -lgpsim $(shell pkg-config --libs glib-2.0)

.PHONY: all hex bridge clean
all: hex bridge
hex: $(HEXES)
bridge: $(BUILD)/libgpsim-bridge.so

$(BUILD):
	mkdir -p $@

# The link number is an assembly-time define; joint.asm sets `radix dec`
# before using it, so LINK=10..15 mean what they say.
$(BUILD)/joint-link%.hex: joint.asm | $(BUILD)
	$(GPASM) -D LINK=$* $(GPASM_FLAGS) -o $@ joint.asm

$(BUILD)/libgpsim-bridge.so: gpsim-bridge/bridge.cc | $(BUILD)
	$(CXX) -std=c++17 -O2 -g -Wall -fPIC -shared $(GPSIM_CFLAGS) -o $@ $< $(GPSIM_LIBS)

clean:
	rm -rf $(BUILD)
