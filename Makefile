# The two commands: `make run` and `make test`. Both create the virtual
# environment on first use (and again when pyproject.toml changes).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
TEST_STAMP := $(VENV)/.test-installed

.PHONY: run test bench clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e .
	touch $(STAMP)

run: $(STAMP)
	$(BIN)/imu-gateway run $(ARGS)

# The tests also compare against the open AHRS peers (the evaluate extra), draw
# figures (plot) and drive MAVProxy, installed lean and last: its GUI and map
# dependencies (wxPython, OpenCV, VTK) are not needed headless, so it goes in
# with --no-deps after the few it does need (pip then has no half-installed
# MAVProxy to report conflicts about).
$(TEST_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,evaluate,plot]'
	$(BIN)/pip install --quiet pillow defusedxml pynmeagps
	$(BIN)/pip install --quiet --no-deps MAVProxy
	touch $(TEST_STAMP)

# lint and types first (configured in pyproject.toml), then the tests. The suite starts about a
# hundred Python processes (workers, gateways, tools): their bytecode is cached even where the
# machine sets PYTHONDONTWRITEBYTECODE, and on a fresh clone it is compiled once, by a collection
# in one process, before the ten workers start (each would compile all of it at once otherwise).
test: $(TEST_STAMP)
	$(BIN)/ruff check --quiet .
	$(BIN)/mypy
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest --collect-only -qq -n 0 -p no:cacheprovider > /dev/null
	PYTHONDONTWRITEBYTECODE= $(BIN)/python -m pytest $(PYTEST_ARGS)

# The speed and accuracy figures the issues name (about 25 minutes; bench/web.py needs chromium).
# The estimators' benchmark runs last: it exits 1 when the default misses one of its targets.
bench: $(TEST_STAMP)
	$(BIN)/python bench/pipeline.py
	$(BIN)/python bench/replay.py
	$(BIN)/python -m bench.live
	$(BIN)/python -m bench.faults
	$(BIN)/python bench/web.py
	$(BIN)/python bench/inbound.py
	$(BIN)/python bench/vibration.py
	$(BIN)/python bench/estimators.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis .mypy_cache .ruff_cache
