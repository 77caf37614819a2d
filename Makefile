# hsastudy — every command a lab needs, each creating what it depends on.
PY      := .venv/bin/python
VENV_OK := .venv/.installed

LOCK    := requirements/dev.lock

.PHONY: install lock test test-loaded test-slow demo paper-figures bench calibration lint clean

install: $(VENV_OK)

# Re-install only when the dependency list or the lock changes (a second run is instant). Every
# package at the version of the lock file (pip constraints), so CI and every machine test the same.
$(VENV_OK): pyproject.toml $(LOCK)
	test -x $(PY) || python3 -m venv .venv
	$(PY) -m pip install --quiet --upgrade pip
	$(PY) -m pip install --quiet -e '.[dev,export]' -c $(LOCK)
	touch $@

# A new lock: the newest versions pyproject.toml allows, resolved in a fresh venv (then commit it).
lock:
	rm -rf .venv-lock && python3 -m venv .venv-lock
	.venv-lock/bin/python -m pip install --quiet -e '.[dev,export]'
	{ sed -n '/^#/p' $(LOCK); .venv-lock/bin/python -m pip freeze --exclude-editable; } > $(LOCK).new
	mv $(LOCK).new $(LOCK) && rm -rf .venv-lock

# The README's test command, and what CI runs (.ci/run sets CI=1: hypothesis derandomised):
# lint, format, types of the whole package, then the tests (strict markers, a time-out per test).
test: install lint
	$(PY) -m pytest -q

# The suite with the other core kept busy by a spinner (started here, killed however pytest
# ends): what a shared machine or a loaded CI runner does to the timing of the tests.
test-loaded: install lint
	$(PY) -c 'while True: pass' & spinner=$$!; \
	trap 'kill $$spinner 2>/dev/null' EXIT INT TERM; \
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m 'slow or not slow'

demo: install
	.venv/bin/hsastudy demo

paper-figures: install
	.venv/bin/hsastudy figures

# The benchmark's own environment: the package plus cvxpy, the per-tick baseline it compares
# against (cvxpy is not a dependency of hsastudy).
.venv-bench/.installed: pyproject.toml $(LOCK)
	test -x .venv-bench/bin/python || python3 -m venv .venv-bench
	.venv-bench/bin/python -m pip install --quiet --upgrade pip
	.venv-bench/bin/python -m pip install --quiet -e . cvxpy -c $(LOCK)
	touch $@

# The package's bytecode written first: an editable install writes none until a first import,
# and none at all where PYTHONDONTWRITEBYTECODE is set (as on our shared machine), which made
# every fresh `hsastudy` process compile ~240 modules (0.3 s of `status`'s 1.1 s, cProfile).
bench: .venv-bench/.installed
	.venv-bench/bin/python -m compileall -q hsastudy
	.venv-bench/bin/python benchmarks/run.py --out results/bench.json

# The evidence behind the shipped free parameters (docs/calibration.md): the simulation-based
# calibration of the synthetic population, the crash speed, Kf and the CBF gains (`hsastudy
# calibrate`, ~11 min on 2 shared cores), the sweeps at the shipped values, then the gains sweeps
# of the filter section.
CAL := .venv/bin/hsastudy sweep --seed 7
calibration: install
	.venv/bin/hsastudy calibrate --budget 400 --seed 1 --workers 2 --out results/calibration/sbi
	.venv/bin/hsastudy sweep --seed 11 --workers 1 --out results/calibration/shipped --seeds 40 \
	  --set control.cbf_k1=123
	.venv/bin/hsastudy sweep --seed 11 --workers 1 --out results/calibration/crash --seeds 20 \
	  --set trial.crash_speed_mps=0.96,1.6
	.venv/bin/hsastudy sweep --seed 11 --workers 1 --out results/calibration/learning --seeds 20 \
	  --set 'pilot.learning=[0.0,0.0]'
	$(CAL) --out results/calibration/gains --seeds 10 \
	  --set control.cbf_k1=36,64,100,144 --set control.cbf_k2=12,16,20,24
	$(CAL) --out results/calibration/gains_low --seeds 10 \
	  --set control.cbf_k1=4,16 --set control.cbf_k2=4,8
	$(CAL) --out results/calibration/lag --seeds 4 \
	  --set 'plant.model="lag"' --set plant.lag_tau_s=0.005,0.01,0.02,0.05,0.1

lint: install
	$(PY) -m ruff check hsastudy tests benchmarks
	$(PY) -m ruff format --check hsastudy tests benchmarks
	$(PY) -m mypy

clean:
	rm -rf .venv .venv-bench .venv-lock .pytest_cache .ruff_cache .hypothesis hsastudy.egg-info
