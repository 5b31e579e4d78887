# hdtf3d — fresh machine:  make setup && make demo   |   make test
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
VIDEOS ?= demo
OUT ?= out/shards
WORKERS ?= 2

.PHONY: setup test demo dataset bench lint clean proof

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

# the determinism tests again with numpy / torch on their baseline kernels (docs/determinism.md)
OLDER_ISA := NPY_DISABLE_CPU_FEATURES="X86_V3 X86_V4 AVX512_ICL AVX512_SPR" ATEN_CPU_CAPABILITY=default
DETERMINISM_TESTS := tests/test_threads.py tests/face_model/test_demo_model.py \
	tests/pipelines/test_determinism.py::test_older_isa_settings_in_force_when_asked \
	tests/pipelines/test_determinism.py::test_real_clip_bytes_identical_on_1_2_8_threads

test:
	bash scripts/run_tests.sh $(BIN)/python
	$(OLDER_ISA) HDTF3D_TEST_ISA=older bash scripts/run_tests.sh $(BIN)/python $(DETERMINISM_TESTS)

demo:
	$(BIN)/hdtf3d track demo/hdtf_RD_Radio34_000.mp4 -o out/demo
	$(BIN)/hdtf3d validate out/demo

dataset:
	$(BIN)/hdtf3d dataset $(VIDEOS) -o $(OUT) --workers $(WORKERS)

bench:
	$(BIN)/python -m benchmarks.run
	$(BIN)/python -m benchmarks.render_docs  # docs/benchmarks.md from results/latest.json

# track VIDEOS, split by speaker, train stage 1 + 2, evaluate: OUT/results.{json,md}, OUT/final.pt (docs/training.md)
SPEAKERS ?= scripts/corpus_speakers.csv
proof:
	BIN=$(BIN) SPEAKERS=$(SPEAKERS) OTHER="$(OTHER)" bash scripts/train_proof.sh $(VIDEOS) $(OUT)

lint:
	$(BIN)/ruff check hdtf3d pipelines schemas tests benchmarks
	$(BIN)/mypy hdtf3d pipelines

clean:
	rm -rf out .pytest_cache .mypy_cache .ruff_cache
