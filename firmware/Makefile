# The flexlink reference device: the portable core (src/), its unit tests (test/) and the host
# port that runs it over UDP against the simulated rig (host/), and its bench (bench/). `make`
# builds them all into $(O); `make check` runs the unit tests. From the repository's top:
# `make firmware`.
O ?= ../build/firmware
CC = gcc
WARN := -std=c99 -Wall -Wextra -Werror -pedantic
CFLAGS ?= -O2 -g
ALL_CFLAGS := $(WARN) $(CFLAGS) -Isrc

CORE_SRC := $(wildcard src/*.c)
CORE_HDR := $(wildcard src/*.h)
TEST_SRC := $(wildcard test/*.c)
HOST_SRC := $(wildcard host/*.c)
CORE_OBJ := $(patsubst src/%.c,$(O)/core/%.o,$(CORE_SRC))

.PHONY: all check clean
all: $(O)/libflexlink_device.a $(O)/fl_unit_tests $(O)/flexlink_device $(O)/fl_bench

$(O)/core/%.o: src/%.c $(CORE_HDR) Makefile
	@mkdir -p $(dir $@)
	$(CC) $(ALL_CFLAGS) -c $< -o $@

$(O)/libflexlink_device.a: $(CORE_OBJ)
	rm -f $@
	ar rcs $@ $^

$(O)/fl_unit_tests: $(TEST_SRC) $(wildcard test/*.h) $(O)/libflexlink_device.a
	$(CC) $(ALL_CFLAGS) -Itest $(TEST_SRC) $(O)/libflexlink_device.a -o $@

# The host port uses POSIX (sockets, clocks, processes): outside the portable core.
$(O)/flexlink_device: $(HOST_SRC) $(wildcard host/*.h) $(O)/libflexlink_device.a
	$(CC) $(ALL_CFLAGS) -Ihost $(HOST_SRC) $(O)/libflexlink_device.a -o $@

# The per-period cost (bench/bench_firmware.py runs it).
$(O)/fl_bench: bench/fl_bench.c $(O)/libflexlink_device.a
	$(CC) $(ALL_CFLAGS) bench/fl_bench.c $(O)/libflexlink_device.a -o $@

check: $(O)/fl_unit_tests
	$(O)/fl_unit_tests

clean:
	rm -rf $(O)
