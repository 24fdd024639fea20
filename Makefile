# The README's two commands: `make run` (set up + the default quick `dvc repro`) and `make test`.
PYTHON ?= python3.11
VENV ?= .venv
BIN := $(VENV)/bin
export PATH := $(abspath $(BIN)):$(PATH)
# CPU torch on this machine; GPU users: make TORCH_SPEC="torch" on a fresh clone (read only while .venv
# has no torch), or install their CUDA build into .venv first
TORCH_SPEC ?= torch==2.13.0

.PHONY: setup osmesa run test bench clean-venv

$(BIN)/pearl: pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	$(BIN)/python -c "import torch" 2>/dev/null || $(BIN)/pip install -q "$(TORCH_SPEC)"
	$(BIN)/pip install -q -e ".[test]"
	touch $(BIN)/pearl

setup: $(BIN)/pearl

# off-screen rendering of the rollout videos on CPU needs OSMesa (Debian: libosmesa6); installed
# when root with apt, else a warning: `make run` then needs video.enabled: false, `make test` skips
# the render tests (tests/conftest.py prints why)
osmesa:
	@ldconfig -p | grep -q libOSMesa || { [ "$$(id -u)" = 0 ] && (apt-get update -qq && apt-get install -y -qq libosmesa6) \
	  || echo "warning: libosmesa6 missing (install: apt-get install libosmesa6); set video.enabled: false in params.yaml for make run, make test skips the render tests"; }

run: setup osmesa
	dvc repro

# the suite on TEST_WORKERS processes (pytest-xdist), each test file on one worker (its fixtures, the
# Ray cluster of test_study_ray.py); every test pins torch to 1 thread (tests/conftest.py).
# TEST_WORKERS=0 runs it in this process. pyproject's -ra prints the reason of every skipped test
TEST_WORKERS ?= 2
test: setup osmesa
	pytest -q -n $(TEST_WORKERS) --dist loadfile --durations=10

bench: setup  # issue 14's IQL throughput benchmark, then collection throughput; the others: python benchmarks/<name>.py
	python benchmarks/iql_throughput.py
	python benchmarks/collection_throughput.py

clean-venv:
	rm -rf $(VENV)
