# catpose: one-command setup, tests and demo.
PYTHON ?= python3
VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.catpose-installed
LOCK   := requirements.lock
TORCH  := 2.13.0
# make test-latest: its own venv with the newest versions pyproject.toml allows; TRY adds
# requirements beyond those bounds, e.g. make test-latest TRY=manifold3d==4.0.0
LATEST := .venv-latest
TRY    ?=
# make lock freezes this venv into requirements.lock (LOCK_VENV=.venv-latest adopts an upgrade)
LOCK_VENV ?= $(VENV)

.PHONY: setup test test-latest lock templates doctor demo lint bench clean llvm

setup: llvm $(STAMP)

llvm:
	@scripts/ensure-libllvm.sh

# Every distribution at its locked version (pip -c): pip and the build backend first, then
# torch (the CPU wheel on disk, so that pip never pulls a multi-GB CUDA build), then the
# project without build isolation, so its build uses the locked setuptools too.
$(STAMP): pyproject.toml $(LOCK)
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet -c $(LOCK) pip setuptools wheel
	$(PY) -m pip install --quiet -c $(LOCK) torch==$(TORCH)
	$(PY) -m pip install --quiet -c $(LOCK) --no-build-isolation -e '.[dev]'
	@$(PY) -m catpose.lockfile check $(LOCK) >/dev/null || { \
	  $(PY) -m catpose.lockfile check $(LOCK); echo "make setup: .venv differs from $(LOCK)" >&2; exit 1; }
	@touch $(STAMP)

test: setup
	$(PY) -m pytest -q

# The newest versions pyproject.toml allows (torch stays at the CPU wheel $(TORCH): a newer
# one is a multi-GB CUDA build here), in a venv of its own, then the suite. The lines before
# the tests list where it differs from the lock.
test-latest: llvm
	rm -rf $(LATEST)
	$(PYTHON) -m venv $(LATEST)
	$(LATEST)/bin/python -m pip install --quiet --upgrade pip setuptools wheel
	echo "torch==$(TORCH)" > $(LATEST)/torch-constraint.txt
	$(LATEST)/bin/python -m pip install --quiet -c $(LATEST)/torch-constraint.txt torch==$(TORCH)
	$(LATEST)/bin/python -m pip install --quiet -c $(LATEST)/torch-constraint.txt \
	  --upgrade --upgrade-strategy eager --no-build-isolation -e '.[dev]'
	$(if $(TRY),$(LATEST)/bin/python -m pip install --quiet -c $(LATEST)/torch-constraint.txt $(TRY))
	@$(LATEST)/bin/python -m catpose.lockfile check $(LOCK) || echo "test-latest: trying the versions above instead of $(LOCK)"
	$(LATEST)/bin/python -m pytest -q -p no:cacheprovider

lock:
	$(LOCK_VENV)/bin/python -m catpose.lockfile write $(LOCK)

# Regenerate the shipped category templates from the shape families (see catpose.shapes.shipped).
templates: setup
	$(PY) -m catpose.shapes.shipped write

doctor: setup
	$(VENV)/bin/catpose doctor

demo: setup
	$(VENV)/bin/catpose demo

lint: setup
	$(VENV)/bin/ruff check src tests benchmarks scripts
	$(VENV)/bin/ruff format --check src tests benchmarks scripts

clean:
	rm -rf $(VENV) $(LATEST) build *.egg-info src/*.egg-info .pytest_cache
