# radarmoseve: set-up, build, test, demo and benchmarks. Every target sets itself up.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
TORCH_VERSION := 2.11.0
STAMP := $(VENV)/.torch-$(TORCH_VERSION)
BIN := target/release/radarmoseve

# tch builds against the PyTorch wheel in .venv (there is no separate libtorch download).
export LIBTORCH_USE_PYTORCH := 1
export VIRTUAL_ENV := $(CURDIR)/$(VENV)
export PATH := $(CURDIR)/$(VENV)/bin:$(PATH)

.PHONY: setup build test demo bench fmt lint clean

setup: $(STAMP)

$(STAMP):
	python3 -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check torch==$(TORCH_VERSION) safetensors numpy
	touch $@

build: setup
	cargo build --release

test: build
	@[ -d ../shared ] || echo "note: ../shared is absent, so the golden-parity and real-data tests skip (run with -- --nocapture to see each SKIPPED line)"
	cargo test --release

demo: build
	./scripts/demo.sh

# This project and the PyTorch reference computation alternating run by run, each row in
# its own process (ratios as min / median / max over the pairs), then the neighbour
# backends and the loader.
bench: build
	$(PY) scripts/bench_pairs.py --pairs 3 --threads 2 --json bench-f32.json
	$(PY) scripts/bench_pairs.py --pairs 3 --threads 2 --json bench-allocator-cache.json allocator_cache=true
	$(BIN) bench --only neighbours --config configs/paper.yaml num_threads=2
	$(BIN) bench --only loader --config configs/paper.yaml num_threads=2

fmt:
	cargo fmt --all

lint:
	cargo fmt --all -- --check
	cargo clippy --release --all-targets -- -D warnings

clean:
	cargo clean
