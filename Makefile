# hullcap: the two commands people need (README.md), wrapping CMake the way
# PX4's top-level Makefile does.
#   make run    set up, build (Release), run the box on its embedded default
#   make test   set up, build, run every test (CTest summary at the end)
BUILD_DIR ?= build
BUILD_TYPE ?= Release
JOBS ?= $(shell nproc)
RUN_ARGS ?=

.PHONY: all setup configure build run test test-board test-arm clean

all: build

setup:
	@bash tools/setup/install-deps.sh

configure: setup
	@cmake -S . -B $(BUILD_DIR) -G Ninja -DCMAKE_BUILD_TYPE=$(BUILD_TYPE) >/dev/null
	@echo "configure: $(BUILD_DIR)/ ($(BUILD_TYPE))"

build: configure
	@cmake --build $(BUILD_DIR) -j $(JOBS)

# The main job on the embedded default: hullcapd on the simulated board (the
# studio's cameras performing the paper's linear walk in a loop), joint angles
# to a candump log, a summary line per second; ends by itself after 20 s
# (RUN_ARGS="--seconds 0" runs until Ctrl-C; docs/firmware.md).
run: build
	@mkdir -p $(BUILD_DIR)/run && $(BUILD_DIR)/bin/hullcapd --sim --seconds 20 --can-log $(BUILD_DIR)/run/joint-angles.log $(RUN_ARGS) && echo "make run: joint angles in $(BUILD_DIR)/run/joint-angles.log (decode: $(BUILD_DIR)/bin/hullcap decode $(BUILD_DIR)/run/joint-angles.log)"

test: build
	@cd $(BUILD_DIR) && ctest --output-on-failure -j $(JOBS) --timeout 1200

# The emulated board alone: Debian's kernel with vcan + vivid under qemu
# running hullcapd's real V4L2/SocketCAN code (board/qemu/, docs/emulated-board.md).
test-board: build
	@cd $(BUILD_DIR) && ctest -R 'system/test_emulated_board' --output-on-failure --timeout 900

# core/ and its unit tests cross-built for aarch64 (Debian's
# g++-aarch64-linux-gnu) and run under qemu-aarch64-static, plus hullcapd
# cross-built without OpenCV (HULLCAP_FIRMWARE_ONLY) (board/aarch64/).
test-arm: setup
	@bash board/aarch64/build-and-test.sh $(BUILD_DIR)-aarch64 --firmware

clean:
	@rm -rf $(BUILD_DIR)
