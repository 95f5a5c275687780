# C golden test of the TMF C ABI (issue 10).
#
#   make -C examples/c run        build libtmf_ffi.a, export the golden data, run; exit 0 iff all match
#                                 (f32 blobs vs tier 2, int8 blobs vs tier 3, the pipeline vs its tier 2,
#                                 the int8 pipeline vs its tier 3)
#   make -C examples/c valgrind   the same under valgrind memcheck (any error fails)
#   make -C examples/c clean
#
# Cargo decides whether the library is stale, so it is asked every time (cheap when up to date).
ROOT       := $(abspath ../..)
CARGO      ?= cargo
CARGOFLAGS ?= --locked
PROFILE    ?= release
TARGET_DIR ?= $(ROOT)/target
BUILD      ?= build
VALGRIND   ?= valgrind

LIB      := $(TARGET_DIR)/$(PROFILE)/libtmf_ffi.a
PROFILE_FLAG := $(if $(filter release,$(PROFILE)),--release,--profile $(PROFILE))
CC       ?= cc
CFLAGS   ?= -O2 -g
# The issue's bar: strict C99, every warning an error.
CFLAGS   += -std=c99 -Wall -Wextra -Werror -pedantic
CPPFLAGS += -I$(ROOT)/tmf-ffi/include
# What the host staticlib needs besides itself (`cargo rustc ... --print native-static-libs`):
# it carries Rust's std runtime, for the panic handler only.
LDLIBS   += -lgcc_s -lutil -lrt -lpthread -lm -ldl -lc

DATA := $(BUILD)/golden-fusion.bin $(BUILD)/golden-visual.bin \
        $(BUILD)/golden-fusion.int8.bin $(BUILD)/golden-visual.int8.bin $(BUILD)/golden-pipeline-fusion.bin \
        $(BUILD)/golden-pipeline-fusion.int8.bin
# f32 blobs against tier 2 (24 words), int8 blobs against tier 3 (11 raw head words).
PAIRS := $(ROOT)/fixtures/blobs/fusion-random.f32.postcard $(BUILD)/golden-fusion.bin \
         $(ROOT)/fixtures/blobs/visual-random.f32.postcard $(BUILD)/golden-visual.bin \
         $(ROOT)/fixtures/blobs/fusion-random.int8.postcard $(BUILD)/golden-fusion.int8.bin \
         $(ROOT)/fixtures/blobs/visual-random.int8.postcard $(BUILD)/golden-visual.int8.bin \
         --pipeline $(ROOT)/fixtures/blobs/fusion-random.f32.postcard $(ROOT)/fixtures/blobs/crop-fusion-random.f32.postcard \
           $(BUILD)/golden-pipeline-fusion.bin \
         --pipeline $(ROOT)/weights/tmf-net-s.int8.postcard $(ROOT)/fixtures/blobs/crop-fusion-random.int8.postcard \
           $(BUILD)/golden-pipeline-fusion.int8.bin

.PHONY: all run valgrind clean FORCE

all: $(BUILD)/golden $(DATA)

run: all
	$(BUILD)/golden $(PAIRS)

valgrind: all
	$(VALGRIND) --error-exitcode=1 --leak-check=full --errors-for-leak-kinds=all --track-origins=yes \
	  $(BUILD)/golden $(PAIRS)

$(LIB): FORCE
	$(CARGO) build $(CARGOFLAGS) $(PROFILE_FLAG) -p tmf-ffi --manifest-path $(ROOT)/Cargo.toml

$(BUILD)/golden: golden.c $(ROOT)/tmf-ffi/include/tmf.h $(LIB) | $(BUILD)
	$(CC) $(CPPFLAGS) $(CFLAGS) -o $@ golden.c $(LIB) $(LDFLAGS) $(LDLIBS)

# The inputs and frozen bits come from the fixtures through a host step, never by hand.
$(DATA) &: $(ROOT)/tmf-ffi/examples/export_golden.rs $(wildcard $(ROOT)/fixtures/tier1/*.safetensors) \
            $(wildcard $(ROOT)/fixtures/tier2/*.json) $(wildcard $(ROOT)/fixtures/tier3/*.safetensors) | $(BUILD)
	$(CARGO) run $(CARGOFLAGS) -q -p tmf-ffi --example export_golden --manifest-path $(ROOT)/Cargo.toml -- $(BUILD)

$(BUILD):
	mkdir -p $@

clean:
	rm -rf $(BUILD)
