# Set-up and the two main commands. Everything installs from pyproject.toml into .venv.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin

.PHONY: test test-slow test-all lint format typecheck check reproduce bench clean \
	install-rl install-gym install-export install-control install-distributed install-html install-video

$(BIN)/python:
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.installed-test: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[test]'
	touch $@

$(VENV)/.installed-dev: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e '.[dev]'
	touch $@ $(VENV)/.installed-test

$(VENV)/.installed: pyproject.toml | $(BIN)/python
	$(BIN)/python -m pip install -q -e .
	touch $@

# the fast suite (pytest's default: -m 'not slow', pyproject.toml), with the slowest tests listed.
# Two pytest-xdist workers, one per core, a file each at a time; one numba thread each (the
# workers already fill both cores; the parallel kernels are checked against the serial ones by
# the slow tests). tests/conftest.py has the workers compile the closed loop together, once.
test: $(VENV)/.installed-test
	@echo "make test: the fast suite, about 2.5 minutes on 2 cores from a fresh clone, 1-2 once numba's cache is filled (the slowest tests are listed at the end; everything: make test-all)"
	NUMBA_NUM_THREADS=1 $(BIN)/python -m pytest -q -n 2 --dist loadfile --durations=15

# only the tests marked slow (cold compiles, fork safety, end-to-end studies, Ray, the DRL baseline):
# about 20 minutes of CPU, 36 on a loaded 2-core machine (a third of it: the held-out plants and the
# tuned preset end to end)
test-slow: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q -m slow --durations=15

# everything, fast and slow, in one process: about 25 minutes of CPU
test-all: $(VENV)/.installed-test
	$(BIN)/python -m pytest -q -m '' --durations=25

# ruff (rules and formatter settings in pyproject.toml); `make format` rewrites, `make lint` only checks
lint: $(VENV)/.installed-dev
	$(BIN)/ruff check src tests benchmarks
	$(BIN)/ruff format --check src tests benchmarks

format: $(VENV)/.installed-dev
	$(BIN)/ruff check --fix src tests benchmarks
	$(BIN)/ruff format src tests benchmarks

typecheck: $(VENV)/.installed-dev
	$(BIN)/mypy

# lint, types, then the fast test suite; CI (.ci/run) runs this, then make test-slow
check: lint typecheck
	$(MAKE) test

# runs/paper the first time; later runs get a time-stamped directory (nothing is overwritten)
reproduce: $(VENV)/.installed
	@out=runs/paper; [ ! -e $$out ] || out=runs/paper-$$(date +%Y%m%d-%H%M%S); \
	$(BIN)/uuvpid reproduce --out $$out

bench: $(VENV)/.installed
	$(BIN)/python benchmarks/throughput.py --json runs/bench/throughput.json
	$(BIN)/python benchmarks/train_speed.py --json runs/bench/train_speed.json
	$(BIN)/python benchmarks/tuned_study.py --json runs/bench/tuned_study.json
	$(BIN)/python benchmarks/cold_start.py --json runs/bench/cold_start.json

# the optional extras, into .venv (`make install-rl` etc.). torch comes from PyTorch's CPU index
# first: from PyPI alone, pip picks the CUDA build (several GB) on Linux x86_64.
TORCH_CPU_INDEX := https://download.pytorch.org/whl/cpu
install-rl: $(VENV)/.installed
	$(BIN)/python -m pip install torch --index-url $(TORCH_CPU_INDEX)
	$(BIN)/python -m pip install -e '.[rl]'

install-gym install-export install-control install-distributed install-html install-video: $(VENV)/.installed
	$(BIN)/python -m pip install -e '.[$(patsubst install-%,%,$@)]'

clean:
	rm -rf $(VENV) runs .pytest_cache
