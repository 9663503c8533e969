# rus_gym — set-up and everyday targets. Every target works from a bare clone on a fresh machine:
# it creates .venv when absent, installs the Debian package libusb-1.0-0 (open3d needs it), torch==2.13.0
# (the CPU wheel) before anything that depends on torch, then the project in editable mode.
SHELL := /bin/bash
PYTHON ?= python3
VENV ?= .venv
PY := $(VENV)/bin/python
PIP := $(PY) -m pip
export MUJOCO_GL ?= egl
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: help demo test test-slow test-ray bench lint clean-venv sysdeps

help:
	@echo "make demo       the main job: the trained agent vs the paper's laws on built-in test subjects"
	@echo "make test       the test suite (fast; slow and bench markers excluded)"
	@echo "make test-slow  the slow tests (training, long rollouts)"
	@echo "make test-ray   installs the optional Ray extra ([distributed]) and runs the Ray and sweep tests"
	@echo "make bench      the benchmark harness -> bench.json"
	@echo "make lint       ruff + mypy"

sysdeps:
	@if ! /sbin/ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then \
	  if [ "$$(id -u)" = 0 ]; then \
	    echo "[setup] installing Debian package libusb-1.0-0 (needed by open3d)"; \
	    (apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libusb-1.0-0) >/dev/null; \
	  else \
	    echo "[setup] missing the Debian package libusb-1.0-0 (open3d needs it)."; \
	    echo "        run: sudo apt-get install libusb-1.0-0   then run make again"; exit 1; \
	  fi; \
	fi

$(PY):
	@$(PYTHON) -c 'import sys; assert sys.version_info >= (3, 11), "Python >= 3.11 needed, got " + sys.version' 
	$(PYTHON) -m venv $(VENV)

# torch first: a plain dependency resolution would pull a multi-GB CUDA build.
$(VENV)/.torch: | $(PY)
	$(PIP) install -q --disable-pip-version-check torch==2.13.0 2>&1 | grep -v '^WARNING: Location' || true
	$(PY) -c 'import torch' && touch $@

$(VENV)/.installed-dev: pyproject.toml $(VENV)/.torch | sysdeps
	$(PIP) install -q --disable-pip-version-check -e '.[dev]' 2>&1 | grep -v '^WARNING: Location' || true
	$(PY) -c 'import rus_gym, open3d, mujoco, pinocchio, stable_baselines3' && touch $@

$(VENV)/.installed-distributed: pyproject.toml $(VENV)/.installed-dev
	$(PIP) install -q --disable-pip-version-check -e '.[dev,distributed]' 2>&1 | grep -v '^WARNING: Location' || true
	$(PY) -c 'import ray, optuna' && touch $@

$(VENV)/.installed-bench: pyproject.toml $(VENV)/.installed-dev
	$(PIP) install -q --disable-pip-version-check -e '.[dev,bench]' 2>&1 | grep -v '^WARNING: Location' || true
	$(PY) -c 'import pymust' && touch $@

# The main job: the shipped PPO agent (policies/zoo/RusCardiac-v0/ppo) against the paper's system and its
# ablations on three held-out test subjects; the report's path is printed at the end.
DEMO_POLICIES ?= zoo:ppo,isc_admittance,admittance,none
demo: $(VENV)/.installed-dev
	$(PY) -m eval.compare --env RusCardiac-v0 --policies $(DEMO_POLICIES) --baseline isc_admittance \
	  --subjects test --n-subjects 3 --episodes 1 --seed 0 --out out/demo

test: $(VENV)/.installed-dev
	$(PY) -m pytest -q

test-slow: $(VENV)/.installed-dev
	$(PY) -m pytest -q -m slow

# The Ray backend's tests (ray.init(num_cpus=2)) and the Optuna sweeps; `make test` skips them without the extra.
test-ray: $(VENV)/.installed-distributed
	$(PY) -m pytest -q -m ray
	$(PY) -m pytest -q tests/training/test_training_sweep.py

bench: $(VENV)/.installed-bench
	$(PY) -m rus_gym.bench --json bench.json

lint: $(VENV)/.installed-dev
	$(PY) -m ruff check rus_gym policies training eval tests
	$(PY) -m mypy

clean-venv:
	rm -rf $(VENV)
