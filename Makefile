# hdtf3d — fresh machine:  make setup && make demo   |   make test
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
VIDEOS ?= demo
OUT ?= out/shards
WORKERS ?= 2

.PHONY: setup test demo dataset bench lint clean

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/pip install --upgrade pip

setup: $(BIN)/python
	# torch first, CPU build (the pinned wheel; a bare `torch` would pull a multi-GB CUDA build)
	$(BIN)/pip install torch==2.13.0
	$(BIN)/pip install -e '.[test]'
	$(BIN)/hdtf3d assets build-demo --encoders-only
	# int8 encoders (calibrated on the demo clip's crops) and the fast precisions' parity (cached)
	$(BIN)/hdtf3d assets build-int8
	$(BIN)/hdtf3d assets parity

test:
	bash scripts/run_tests.sh $(BIN)/python

demo:
	$(BIN)/hdtf3d track demo/hdtf_RD_Radio34_000.mp4 -o out/demo
	$(BIN)/hdtf3d validate out/demo

dataset:
	$(BIN)/hdtf3d dataset $(VIDEOS) -o $(OUT) --workers $(WORKERS)

bench:
	$(BIN)/python -m benchmarks.run

lint:
	$(BIN)/ruff check hdtf3d pipelines schemas tests benchmarks
	$(BIN)/mypy hdtf3d pipelines

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
