# pendulum-hil: the two commands of the README, and the pieces they are made of.
#   make demo   - the main job (installs on first use)
#   make test   - lint, architecture contracts, the test suite, and the vcan lane when available

VENV    ?= .venv
PYTHON  ?= python3
BIN     := $(VENV)/bin
STAMP   := $(VENV)/.installed-stamp
OUT     ?= out

.PHONY: demo test install lint pytest vcan-test reproduce soak clean

# the tested versions (requirements.lock) as constraints: a fresh clone installs the same ones
$(STAMP): pyproject.toml requirements.lock
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -c requirements.lock -e '.[dev]'
	touch $(STAMP)

install: $(STAMP)

# rewrite requirements.lock from the venv's versions (after `make test` passed on them); the
# comment lines at its top are kept
.PHONY: lock
lock: $(STAMP)
	{ sed -n '/^#/p' requirements.lock; \
	  $(BIN)/pip freeze --exclude-editable | grep -v '^pendulum-hil'; } > requirements.lock.new
	mv requirements.lock.new requirements.lock
	touch $(STAMP)

demo: $(STAMP)
	$(BIN)/hil demo --out $(OUT)/demo

# the same demo on emulated CANopen CiA 402 drives, the daemon their master (docs/can-protocol.md)
.PHONY: demo-cia402
demo-cia402: $(STAMP)
	$(BIN)/hil demo --profile cia402 --out $(OUT)/demo-cia402

reproduce: $(STAMP)
	$(BIN)/hil reproduce --out $(OUT)/reproduce

# the campaign: 200 perturbed plants and IMUs, 60 s of the paper's scenario each
# (several minutes; not part of `make test`); docs/campaign.md
.PHONY: campaign
campaign: $(STAMP)
	$(BIN)/hil campaign --runs 200 --duration 60 --out $(OUT)/campaign

# the default law's settling targets, measured (about 10 minutes): docs/control.md
.PHONY: robust-targets
robust-targets: $(STAMP)
	$(BIN)/python benchmarks/robust_targets.py --out $(OUT)/robust-targets.md

# large swings under the default law (about 6 minutes): nominal and 10 plants of the box
.PHONY: large-swings
large-swings: $(STAMP)
	$(BIN)/python benchmarks/large_swings.py --png $(OUT)/large-swings.png --out $(OUT)/large-swings.md

# target changes in flight, in real time (about 2.5 minutes): docs/control.md, settling targets
.PHONY: target-moves
target-moves: $(STAMP)
	$(BIN)/python benchmarks/target_moves.py --out $(OUT)/target-moves

# the swing yardstick (about 2 minutes): the bang-bang oracle and the default law's share of it
.PHONY: swing-oracle
swing-oracle: $(STAMP)
	$(BIN)/python benchmarks/swing_oracle.py --png $(OUT)/swing-oracle.png --json $(OUT)/swing-oracle.json

lint: $(STAMP)
	$(BIN)/ruff check description controller drivers sim_bridge hil tests benchmarks
	$(BIN)/lint-imports
	$(BIN)/mypy

pytest: $(STAMP)
	$(BIN)/python -m pytest -m "not long"

# the chains past the default run's budget (the CiA 402 demo and lockstep equality, its faults,
# the daemon's identification, the 300 s worst case); CI runs them after `make test`
.PHONY: test-long
test-long: $(STAMP)
	$(BIN)/python -m pytest -m long

# minutes of lockstep with seeded random faults and gusts (HIL_SOAK_S, HIL_SOAK_SEED)
soak: $(STAMP)
	HIL_SOAK=1 $(BIN)/python -m pytest -m slow -s tests/e2e/test_faults_soak.py -k soak_random

# a loaded machine is not a fault storm: the real-time chain beside two CPU hogs, 5 runs in a
# row (one is in make test)
.PHONY: rt-load
rt-load: $(STAMP)
	HIL_RT_LOAD_RUNS=5 $(BIN)/python -m pytest -s tests/e2e/test_realtime_load.py

# the CiA 402 profile's real-time chain (40 s of wall clock; the lockstep one is in make test)
.PHONY: cia402-realtime
cia402-realtime: $(STAMP)
	HIL_CIA402_REALTIME=1 $(BIN)/python -m pytest -m slow tests/e2e/test_chain_cia402.py

vcan-test: $(STAMP)
	bash tools/run-vcan-lane

# the speed figures: every benchmark in turn (a few minutes), the table on stdout and in
# $(OUT)/bench/results.md (README, "Measured here"); targets not met are printed as not met
.PHONY: bench
bench: $(STAMP)
	$(BIN)/python benchmarks/bench.py --out $(OUT)/bench

# the systemd unit's exposure <= 3.5 (skipped, saying so, without systemd-analyze)
.PHONY: unit-check
unit-check:
	bash tools/check-unit

test: lint unit-check pytest vcan-test

clean:
	rm -rf $(OUT) .pytest_cache .mypy_cache .ruff_cache
