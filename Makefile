# hsastudy — every command a lab needs, each creating what it depends on.
PY      := .venv/bin/python
VENV_OK := .venv/.installed

.PHONY: install test test-slow demo paper-figures bench lint clean

install: $(VENV_OK)

# Re-install only when the project's own dependency list changes (a second run is instant).
$(VENV_OK): pyproject.toml
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev]'
	touch $@

# The README's test command, and what CI runs (.ci/run sets CI=1: hypothesis derandomised):
# lint, format, types of the core, then the tests (strict markers, a time-out per test).
test: install lint
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m 'slow or not slow'

demo: install
	.venv/bin/hsastudy demo

paper-figures: install
	.venv/bin/hsastudy figures

# The benchmark's own environment: the package plus cvxpy, the per-tick baseline it compares
# against (cvxpy is not a dependency of hsastudy).
.venv-bench/.installed: pyproject.toml
	test -x .venv-bench/bin/python || python3 -m venv .venv-bench
	.venv-bench/bin/python -m pip install --quiet --upgrade pip
	.venv-bench/bin/python -m pip install --quiet -e . cvxpy
	touch $@

bench: .venv-bench/.installed
	.venv-bench/bin/python benchmarks/run.py --out results/bench.json

lint: install
	$(PY) -m ruff check hsastudy tests benchmarks
	$(PY) -m ruff format --check hsastudy tests benchmarks
	$(PY) -m mypy

clean:
	rm -rf .venv .venv-bench .pytest_cache .ruff_cache .hypothesis hsastudy.egg-info
