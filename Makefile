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

test: install
	$(PY) -m pytest -q

test-slow: install
	$(PY) -m pytest -q -m 'slow or not slow'

demo: install
	.venv/bin/hsastudy demo

paper-figures: install
	.venv/bin/hsastudy figures

bench: install
	@echo "make bench: the benchmarks are not there yet (issue 11)." >&2
	@exit 2

lint: install
	$(PY) -m ruff check hsastudy tests
	$(PY) -m ruff format --check hsastudy tests

clean:
	rm -rf .venv .pytest_cache .ruff_cache .hypothesis hsastudy.egg-info
