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

# The tests also compare against the open AHRS peers (the evaluate extra) and
# drive MAVProxy, installed lean: its GUI and map dependencies (wxPython,
# OpenCV, VTK) are not needed headless.
$(TEST_STAMP): $(STAMP)
	$(BIN)/pip install --quiet -e '.[test,evaluate]'
	$(BIN)/pip install --quiet --no-deps MAVProxy
	$(BIN)/pip install --quiet pillow defusedxml pynmeagps
	touch $(TEST_STAMP)

test: $(TEST_STAMP)
	$(BIN)/python -m pytest $(PYTEST_ARGS)

# The speed and accuracy figures the issues name (several minutes).
bench: $(TEST_STAMP)
	$(BIN)/python bench/pipeline.py
	$(BIN)/python bench/replay.py
	$(BIN)/python bench/estimators.py
	$(BIN)/python bench/inbound.py
	$(BIN)/python bench/vibration.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .hypothesis
