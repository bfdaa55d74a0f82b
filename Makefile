# Two commands do everything on a fresh machine:
#   make demo   set up, then run the main job on built-in data (no download, no hand-made input)
#   make test   set up, then run the test suite
PYTHON ?= python3
VENV   ?= .venv
PY      = $(VENV)/bin/python
STAMP   = $(VENV)/.installed
DEMO_OUT ?= demo-output

.PHONY: demo test setup syslibs lint bench clean

setup: $(STAMP)

# Reinstall when the package metadata or the compiled kernels' source change.
$(STAMP): pyproject.toml setup.py $(wildcard occlusion_cli/_kernels/*.c occlusion_cli/_kernels/*.h) | syslibs
	@test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

# open3d's native libraries need these Debian packages.
syslibs:
	@bash scripts/ensure-syslibs.sh

test: setup
	$(PY) -m pytest -q

demo: setup
	$(VENV)/bin/occlude -v demo --out $(DEMO_OUT) --overwrite

lint: setup
	$(VENV)/bin/ruff check occlusion_cli tests benchmarks
	$(VENV)/bin/mypy occlusion_cli

bench: setup
	$(PY) benchmarks/run_all.py

clean:
	rm -rf $(VENV) $(DEMO_OUT) .pytest_cache
