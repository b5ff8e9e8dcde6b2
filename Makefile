# pwt-mitsuba -- the two quick-start commands and a few more.
#   make demo       build the built-in default BTF and run the main job on it
#   make test       the default test suite (fast; two pytest-xdist workers)
#   make test-slow  the slow tests
# Each target creates or refreshes .venv first (scripts/bootstrap.sh).
VENV ?= .venv
PY := $(VENV)/bin/python
OUT ?= demo-out

.PHONY: demo test test-slow venv clean

venv:
	@bash scripts/bootstrap.sh $(VENV)

demo: venv
	$(PY) -m encoder.cli.demo -o $(OUT)

test: venv
	$(PY) -m pytest -q -n 2 -m "not slow" --doctest-modules pwt_mitsuba encoder tests

test-slow: venv
	$(PY) -m pytest -q -m slow tests

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache
