# Two commands do all set-up: `make demo` (the main job, end to end) and `make test`.
# Both create .venv if missing and install the project into it from constraints.txt.
PYTHON ?= python3.11
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export ROS_AUTOMATIC_DISCOVERY_RANGE ?= LOCALHOST

.PHONY: demo test test-e2e test-bench test-install bench repro lint format clean venv

# The project's own ROS interfaces (the Finetune action) are generated and compiled into the
# venv by scripts/build_interfaces.py (the rosidl generators come with the ROS wheels).
# Each stage prints one line; pip's own output (hundreds of lines, index warnings included)
# goes to .venv/install.log, whose tail is shown if a stage fails.
LOG := $(VENV)/install.log
EXTRAS := .[dev,ray,export]
stage = @echo "$(1)"; $(2) >> $(LOG) 2>&1 || { echo "failed: $(1) (last lines of $(LOG)):"; tail -n 30 $(LOG); exit 1; }

$(STAMP): pyproject.toml constraints.txt scripts/build_interfaces.py $(wildcard interfaces/*/*/*.idl)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	@: > $(LOG)
	$(call stage,[1/3] pip,$(PY) -m pip install --upgrade pip)
	$(call stage,[2/3] the project and its pinned dependencies (constraints.txt),$(PY) -m pip install -c constraints.txt -e '$(EXTRAS)')
	$(call stage,[3/3] the project's ROS interfaces (scripts/build_interfaces.py),$(PY) scripts/build_interfaces.py)
	@touch $(STAMP)
	@echo "installed into $(VENV) (log: $(LOG))"

venv: $(STAMP)

# The package's bytecode, compiled before the commands that start many processes: an editable
# install is not compiled by pip, and where PYTHONDONTWRITEBYTECODE is set (this machine sets
# it) every process would compile each module again (~0.1 s a node). Only stale files are
# rewritten.
BYTECODE = $(PY) -m compileall -q cmaml_ros > /dev/null

demo: $(STAMP)
	@$(BYTECODE)
	$(VENV)/bin/cmaml-ros demo --out runs/demo --force

# The suite on TEST_WORKERS processes (pytest-xdist; 2 = this machine's cores). The tests wait
# on events, and each worker takes its own ROS domains (tests/rosproc.py); the Ray tests share
# one worker (xdist_group). TEST_WORKERS=0 runs it in this one process.
TEST_WORKERS ?= 2

test: $(STAMP)
	$(VENV)/bin/ruff check .
	$(VENV)/bin/ruff format --check .
	@$(BYTECODE)
	$(PY) -m pytest -q $(if $(filter-out 0,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadgroup)

# The end-to-end tests (marker `e2e`: whole stacks and pipelines, 10-40 s each), out of the
# 5-minute suite; CI runs them after `make test`.
test-e2e: $(STAMP)
	@$(BYTECODE)
	$(PY) -m pytest -q -m e2e $(if $(filter-out 0,$(TEST_WORKERS)),-n $(TEST_WORKERS) --dist loadgroup)

# Every benchmark at its shortest (tests/test_benchmarks.py, marker `bench`) and docs/howto.md's
# ROS blocks (tests/test_howto.py): minutes of ROS stacks, one at a time (each takes a ROS domain from its pid). CI runs it after `make test`.
test-bench: $(STAMP)
	@$(BYTECODE)
	$(PY) -m pytest -q -m bench tests/test_benchmarks.py tests/test_howto.py

# A fresh venv with no extras, installed from pyproject.toml and constraints.txt as colcon or
# a plain `pip install .` would (tests/test_dependencies.py, marker `install`: minutes).
test-install: $(STAMP)
	$(PY) -m pytest -q -m install tests/test_dependencies.py

bench: $(STAMP)
	$(VENV)/bin/cmaml-ros bench env --out benchmarks/results/env.json
	$(VENV)/bin/cmaml-ros bench train --out benchmarks/results/train.json
	$(VENV)/bin/cmaml-ros bench scale --out benchmarks/results/scale.json
	$(VENV)/bin/cmaml-ros bench finetune --out benchmarks/results/finetune.json

repro: $(STAMP)  # the paper's experiment at the repro profile (a few hours on 2 cores)
	$(VENV)/bin/cmaml-ros experiment run results/repro/study.yaml --out runs/repro

format: $(STAMP)
	$(VENV)/bin/ruff format .
	$(VENV)/bin/ruff check --fix .

clean:
	rm -rf $(VENV) runs .pytest_cache .ruff_cache
