# Two entry points for a newcomer: `make demo` and `make test`. Both create .venv with the
# project and its pinned dependencies on first use (only Python 3.11+ is needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint typecheck pytest bench fuzz clean

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "skylane needs Python 3.11 or newer, found " + sys.version.split()[0])'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/skylane demo --out demo-out

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy protocols

pytest: $(STAMP)
	$(BIN)/python -m pytest -q

test: lint typecheck pytest

# The long fuzz runs: 10^4 examples per protocol-document property, 10^5 MAVLink frames.
fuzz: $(STAMP)
	SKYLANE_FUZZ=long $(BIN)/python -m pytest -q -p no:cacheprovider \
		tests/onboard/test_fuzz_mavlink.py tests/sitl/test_fuzz_server.py \
		tests/sitl/test_fuzz.py tests/protocols/test_fuzz_protocols.py

bench: $(STAMP)
	$(BIN)/python benchmarks/apf.py

clean:
	rm -rf $(VENV) build *.egg-info .pytest_cache .mypy_cache .ruff_cache

# the real ArduPilot / PX4 SITL flights only (skipped without the firmware folder; make test
# runs them too)
test-real: $(STAMP)
	$(BIN)/python -m pytest -q -m real_autopilot tests/real --durations=0
