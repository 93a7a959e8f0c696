# Two entry points for a newcomer: `make demo` and `make test`. Both create .venv with the
# project and its pinned dependencies on first use (only Python 3.11+ is needed).
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: demo test lint typecheck pytest bench bench-city fuzz clean conformance dist wheel-flight

$(STAMP): pyproject.toml
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "skylane needs Python 3.11 or newer, found " + sys.version.split()[0])'
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	@echo "skylane: installing the project and its dependencies into $(VENV) (a few minutes the first time; log: $(VENV)/install.log)"
	@{ $(BIN)/python -m pip install --upgrade pip && $(BIN)/python -m pip install -e '.[dev]'; } \
		> $(VENV)/install.log 2>&1 || { tail -n 25 $(VENV)/install.log; \
		echo "skylane: the install failed; the whole log is $(VENV)/install.log" >&2; exit 1; }
	@touch $(STAMP)

demo: $(STAMP)
	@echo "skylane: make demo runs: $(BIN)/skylane demo --out demo-out"
	@$(BIN)/skylane demo --out demo-out

lint: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

typecheck: $(STAMP)
	$(BIN)/mypy protocols

# Two xdist workers for everything but the real firmware (the transport demos share one
# worker's queue: their xdist_group, tests/conftest.py); then the real ArduPilot and PX4
# flights one after another with the machine to themselves (three PX4 SIHs beside a loaded
# worker ran below their speed factor, and starved the tests beside them 60-fold)
pytest: $(STAMP)
	@test -x /usr/bin/chromium || [ "$$(id -u)" != 0 ] || { echo "skylane: installing Debian's chromium for the browser tests (tests/web)"; \
		apt-get update -qq >/dev/null && apt-get install -y -qq --no-install-recommends chromium >/dev/null; }
	$(BIN)/python -m pytest -q -n 2 --dist loadgroup -m "not real_autopilot" --durations=15
	$(BIN)/python -m pytest -q -m real_autopilot --durations=10

test: lint typecheck pytest

# The long fuzz runs: 10^4 examples per protocol-document property, 10^5 MAVLink frames.
fuzz: $(STAMP)
	SKYLANE_FUZZ=long $(BIN)/python -m pytest -q -p no:cacheprovider \
		tests/onboard/test_fuzz_mavlink.py tests/sitl/test_fuzz_server.py \
		tests/sitl/test_fuzz.py tests/protocols/test_fuzz_protocols.py

bench: $(STAMP)
	$(BIN)/python benchmarks/apf.py

# the city over two routers and two ground shards (docs/scaling.md section 6): the sweep at
# the default 10 Hz tick, 5 000 x 1 Hz with 4 Hz ticks, and 10 000 x 1 Hz on the 256-link grid
bench-city: $(STAMP)
	$(BIN)/python benchmarks/city.py --sweep
	$(BIN)/python benchmarks/city.py --fleet 5000 --shard-arg=--tick-s=0.25
	$(BIN)/python benchmarks/city.py --grid 8x18

clean:
	rm -rf $(VENV) build dist *.egg-info .pytest_cache .mypy_cache .ruff_cache

# the real ArduPilot / PX4 SITL flights only (skipped without the firmware folder; make test
# runs them too), with the heavy ones make test leaves out (three PX4s at once)
test-real: $(STAMP)
	SKYLANE_REAL_HEAVY=1 $(BIN)/python -m pytest -q -m real_autopilot tests/real --durations=0

# the wheel and the sdist (dist/), as a user or a companion computer installs them
dist: $(STAMP)
	$(BIN)/python -m build --outdir dist .

# the wheel-only onboard install flying one emulated aircraft (tests/deploy; CI runs it
# inside `make test` since CI=true): prints the install's packages and size
wheel-flight: $(STAMP)
	SKYLANE_WHEEL_FLIGHT=1 $(BIN)/python -m pytest -q -p no:cacheprovider tests/deploy/test_wheel_flight.py

# kill -9 and restart the ground and an executor host during a demo through the transports
# (issue 18; several wall minutes, so not in `make test`)
chaos: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider -m chaos tests/chaos -s --durations=0

# the differential conformance suite (tests/conformance): client scenarios run against the
# real firmware and the emulation, transcripts compared (~2 min here; needs ../shared/firmware)
conformance: $(STAMP)
	$(BIN)/python -m pytest -q -p no:cacheprovider -m conformance tests/conformance --durations=0
