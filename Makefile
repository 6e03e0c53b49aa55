# radarmoseve: set-up, build, test, demo and benchmarks. Every target sets itself up.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
TORCH_VERSION := 2.11.0
STAMP := $(VENV)/.torch-$(TORCH_VERSION)
# Independent peers for the tests, never used by the product itself: writers and readers
# of ROS 2 bags (Foxglove's Python packages, with the chunk codecs), and a WebSocket
# client with a protobuf decoder for the live view's Foxglove protocol.
TEST_PY := $(VENV)/.test-py-mcap-1.6.0-websockets-17.4
# The CUDA headers that the wheel's own CUDA headers include but it does not ship, for
# building the NCCL backend (header-only, the wheel's CUDA 13.0).
CUDA_HEADERS := 13.0.*
CUDA_STAMP := $(VENV)/.cuda-headers-13.0
# Gloo's headers, which c10d's ProcessGroupGloo.hpp includes and the wheel does not ship.
GLOO_HEADERS := /usr/include/gloo/context.h
# A real browser for the report's test (headless); the product never runs it.
CHROMIUM := /usr/bin/chromium
BIN := target/release/radarmoseve

# tch builds against the PyTorch wheel in .venv (there is no separate libtorch download).
export LIBTORCH_USE_PYTORCH := 1
export VIRTUAL_ENV := $(CURDIR)/$(VENV)
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)

.PHONY: setup build test demo bench fmt lint clean

setup: $(STAMP) $(CUDA_STAMP) $(GLOO_HEADERS) $(TEST_PY) $(CHROMIUM)

$(STAMP):
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check torch==$(TORCH_VERSION) safetensors numpy
	touch $@

$(TEST_PY): $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check mcap==1.6.0 mcap-ros2-support==0.6.0 zstandard==0.26.0 lz4==4.4.5 \
	  websockets==17.4 protobuf==7.37.1
	touch $@

$(CUDA_STAMP): $(STAMP)
	$(PY) -m pip install --quiet --disable-pip-version-check "nvidia-cuda-crt==$(CUDA_HEADERS)" "nvidia-cuda-cccl==$(CUDA_HEADERS)"
	touch $@

# Distributed training needs these; without them (no root, no apt) the build says so and
# everything else works.
$(GLOO_HEADERS):
	@if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	  export DEBIAN_FRONTEND=noninteractive; \
	  apt-get install -y -qq --no-install-recommends libgloo-dev >/dev/null 2>&1 || \
	  { apt-get update -qq && apt-get install -y -qq --no-install-recommends libgloo-dev >/dev/null; } || \
	  echo "note: could not install libgloo-dev; distributed training will not be built"; \
	else echo "note: libgloo-dev is not installed (needs root and apt-get); distributed training will not be built"; fi

$(CHROMIUM):
	@if command -v apt-get >/dev/null && [ "$$(id -u)" = 0 ]; then \
	  export DEBIAN_FRONTEND=noninteractive; \
	  apt-get install -y -qq --no-install-recommends chromium >/dev/null 2>&1 || \
	  { apt-get update -qq && apt-get install -y -qq --no-install-recommends chromium >/dev/null; } || \
	  echo "note: could not install chromium; the report's browser test will skip"; \
	else echo "note: chromium is not installed (needs root and apt-get); the report's browser test will skip"; fi

build: setup
	cargo build --release

# Every test binary runs (--no-fail-fast); the last lines count what passed, failed and
# skipped, with each skip's reason (tests/common writes them to the ledger). First the
# user's binary is checked to carry no test hook; then the tests run on a build with the
# write-failure hook (`fault-injection`), and the user's binary is put back (cargo keeps
# both builds, so switching relinks only).
SKIP_LEDGER := target/skipped-tests.tsv
test: build
	@mkdir -p target && rm -f $(SKIP_LEDGER)
	@set -o pipefail; rc=0; \
	  cargo test --release --no-fail-fast --test release_binary 2>&1 | tee target/test.log || rc=1; \
	  cargo test --release --no-fail-fast --features fault-injection 2>&1 | tee -a target/test.log || rc=1; \
	  cargo build --release --quiet || rc=1; \
	  scripts/test_summary.sh target/test.log $(SKIP_LEDGER); exit $$rc

demo: build
	./scripts/demo.sh

# This project and the PyTorch reference computation alternating run by run, each row in
# its own process (ratios as min / median / max over the pairs; the rows: the EVE and MOS
# training steps, batch-1 inference, and the next frame of a sequence, ours through the
# stream against the reference's pair inference): as configured (the
# bounded block cache), with libtorch's own allocator, and in bf16; then the streaming
# predictor in f32 and bf16, the neighbour backends and the loader.
bench: build
	$(PY) scripts/bench_pairs.py --pairs 3 --threads 2 --json bench-f32.json
	$(PY) scripts/bench_pairs.py --pairs 3 --threads 2 --json bench-no-cache.json allocator_cache=false
	$(PY) scripts/bench_pairs.py --pairs 3 --threads 2 --json bench-bf16.json precision=bf16
	$(BIN) bench --only stream --runs 5 --config configs/paper.yaml num_threads=2 model.neighbours=rust
	$(BIN) bench --only stream --runs 5 --config configs/paper.yaml num_threads=2 model.neighbours=rust precision=bf16
	$(BIN) bench --only neighbours --config configs/paper.yaml num_threads=2
	$(BIN) bench --only loader --config configs/paper.yaml num_threads=2

fmt:
	cargo fmt --all

lint:
	cargo fmt --all -- --check
	cargo clippy --release --all-targets -- -D warnings
	cargo clippy --release --all-targets --features fault-injection -- -D warnings

clean:
	cargo clean
