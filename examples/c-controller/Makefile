# The example controller board: `make` builds build/eha-controller from src/ and the C that
# cantools generates from the DBC at build time (never committed). BUILD=DIR builds elsewhere.
ROOT ?= ../..
PYTHON ?= $(ROOT)/.venv/bin/python
CANTOOLS ?= $(PYTHON) -m cantools
DBC ?= $(ROOT)/protocols/eha.dbc
E2E_DIR ?= $(ROOT)/protocols/c
BUILD ?= build
ifeq ($(origin CC),default)
CC := gcc
endif
CFLAGS ?= -O2
# the contract's flags: a warning is an error, whatever CFLAGS says
override CFLAGS += -std=c99 -Wall -Wextra -Werror -pedantic
CPPFLAGS += -I$(BUILD) -I$(E2E_DIR) -Isrc
LDLIBS += -lm

SRC := src/main.c src/cli.c src/board.c src/law.c src/report.c src/selftest.c
OBJ := $(patsubst src/%.c,$(BUILD)/%.o,$(SRC)) $(BUILD)/eha.o
BIN := $(BUILD)/eha-controller

.PHONY: all clean
all: $(BIN)

$(BIN): $(OBJ)
	$(CC) $(CFLAGS) $(LDFLAGS) -o $@ $(OBJ) $(LDLIBS)

# the generated codec: both files from one cantools run
$(BUILD)/eha.h: $(DBC)
	@mkdir -p $(BUILD)
	$(CANTOOLS) generate_c_source --database-name eha --use-round -o $(BUILD) $(DBC)
$(BUILD)/eha.c: $(BUILD)/eha.h

$(BUILD)/eha.o: $(BUILD)/eha.c $(BUILD)/eha.h
	$(CC) $(CPPFLAGS) $(CFLAGS) -c -o $@ $<

$(BUILD)/%.o: src/%.c $(wildcard src/*.h) $(BUILD)/eha.h $(E2E_DIR)/e2e_p01.h
	$(CC) $(CPPFLAGS) $(CFLAGS) -c -o $@ $<

clean:
	rm -rf $(BUILD)
