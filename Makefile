# Two entry points that work on a fresh machine with Python 3.11+ and make:
#   make demo   set up .venv and run the main job on built-in (simulated) data
#   make test   set up .venv with dev dependencies and run the test suite (the slow tests left out)
#   make test-all   the same with the slow statistical and end-to-end tests (what CI runs)
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test test-all bench docs clean clean-cache profile

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "arenaloc needs Python 3.11+, found " + sys.version.split()[0])'
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $@

demo: $(STAMP)
	$(BIN)/arenaloc demo --out demo_out

# One worker per core (pytest-xdist); a file's tests stay on one worker, so each module-scoped
# fixture (a simulated drive, a filter run shared by several tests) is still computed once. The
# controller fills numba's compile cache before the workers start (tests/conftest.py), so that
# they load the compiled filter rather than each compile it.
test: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile -m "not slow"

test-all: $(STAMP)
	$(BIN)/python -m pytest -q -n auto --dist loadfile

# Regenerate the shipped robot profile from the real logs (filter settings are kept).
profile: $(STAMP)
	$(BIN)/arenaloc calibrate ../shared/data/*.mat -o src/arenaloc/profiles/default.toml --report calibration_report

bench: $(STAMP)
	$(BIN)/python -m pip install --quiet -e '.[dev,bench]'
	$(BIN)/arenaloc bench

# The documentation site from docs/ (mkdocs.yml); warnings are errors, so a broken link or a
# reference page that no longer generates fails the build.
$(VENV)/.docs-installed: $(STAMP) pyproject.toml
	$(BIN)/python -m pip install --quiet -e '.[dev,docs]'
	@touch $@

docs: $(VENV)/.docs-installed
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict

clean: clean-cache
	rm -rf $(VENV) demo_out .pytest_cache site

# numba checks only a function's own file: after editing models.py or rules.py, drop the cache.
clean-cache:
	find src -name '*.nbi' -delete -o -name '*.nbc' -delete
