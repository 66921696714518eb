# lsf: set-up from nothing, tests, the main job, benchmarks.
# Every target installs what is missing first and is a no-op the second time.
SHELL := /bin/bash
VENV := .venv
PY := $(VENV)/bin/python
LSF := $(VENV)/bin/lsf
STAMP := $(VENV)/.installed
APT_PKGS := libode-dev python3-pyode python3-venv gcc
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
SEED ?= 0
JOBS ?= $(shell nproc)
SEEDS ?= 0-9
STEP ?= step
PRESET ?= paper
OUT ?= runs
FIGURES ?= figures

.PHONY: setup system test lint run bench plot clean reproduce-10-runs

CLOOP := robot/build/libcloop.so

setup: $(STAMP) $(CLOOP)

# The compiled physics loop (robot/cloop.c, gcc against libode-dev; flags in robot/cloop.py).
# robot.cloop also builds it on first use if it is missing or older than its source.
$(CLOOP): robot/cloop.c robot/cloop.py $(STAMP)
	$(PY) -c "from robot.cloop import build; build(force=True)"

# Debian's ODE 0.16 (double precision) and PyODE, built for Debian's /usr/bin/python3.
system:
	@missing=""; for p in $(APT_PKGS); do \
	  dpkg-query -W -f='$${Status}' $$p 2>/dev/null | grep -q "install ok installed" || missing="$$missing $$p"; \
	done; \
	if [ -n "$$missing" ]; then \
	  echo "installing:$$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq $$missing; \
	fi

# A venv of Debian's Python that sees python3-pyode; the rest pinned from PyPI: the runtime, the
# tests and lint, and the Ray extra (so that the Ray tests run too).
REQUIREMENTS := requirements.txt requirements-dev.txt requirements-ray.txt
$(STAMP): $(REQUIREMENTS) pyproject.toml | system
	@[ -x $(PY) ] || /usr/bin/python3 -m venv --system-site-packages $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check $(addprefix -r ,$(REQUIREMENTS))
	$(PY) -m pip install -q --disable-pip-version-check --no-deps --no-build-isolation -e .
	@$(PY) -c "import ode, numpy, scipy, h5py, click, matplotlib" && touch $@

# The suite on TEST_JOBS processes (pytest-xdist; default one per core), a test file per process
# at a time so that each module's fixtures are made once; TEST_JOBS=0 runs it in this process.
TEST_JOBS ?= auto
test: $(STAMP)
	$(PY) -m pytest -q -n $(TEST_JOBS) --dist loadfile

# ruff on everything, then mypy on every package (its settings: pyproject.toml)
lint: $(STAMP)
	$(VENV)/bin/ruff check .
	$(PY) -m mypy

# The main job: the whole HumanoidMaze sequence (4000 episodes, at most ~9 CPU-hours with dWorldStep: docs/reproduce.md).
# Resumes where a previous `make run` stopped.
# The run file is the command's default, runs/maze-fusion-s$(SEED).h5, so that
# `lsf run maze --seed $(SEED) --resume` continues it too.
run: $(STAMP)
	$(LSF) run maze --seed $(SEED) --resume

# The paper's ten HumanoidMaze runs (SEEDS, default 0-9), JOBS at a time (default: every core),
# resumable (rerun after a stop), into OUT, then the figures (into FIGURES) and the maze success
# count. STEP=quick for QuickStep, PRESET=short for the study preset. A run is at most
# ~9 CPU-hours with dWorldStep, ~7 with QuickStep (docs/reproduce.md).
reproduce-10-runs: $(STAMP)
	$(LSF) reproduce --seeds $(SEEDS) --step-function $(STEP) --preset $(PRESET) \
	  --jobs $(JOBS) --out $(OUT) --figures $(FIGURES)

# The simulator (compiled loop, and the Python loop beside it) vs the pure-C anchor
# (bench/sim_c.c, built into bench/build/): ~8 min. Many short interleaved runs: the host is
# noisy, ratios are taken within each repeat, and from the fastest runs.
bench: $(STAMP)
	$(LSF) bench sim --seconds 2 --repeats 15 --json --out bench/results/sim.json

# Figs 4-7 of every run file under runs/ (PNG and PDF) into figures/
plot: $(STAMP)
	$(LSF) plot runs/*.h5 --out figures/

clean:
	rm -rf bench/build .pytest_cache .ruff_cache
