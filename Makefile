# The quick start is two commands on a fresh machine: `make run` and `make test`.
# Both create .venv with the pinned dependencies (requirements.lock) if it is missing or stale.

PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.fswemu-installed
OUT    ?= runs/latest

.PHONY: run test lint bench accel clean help

help:
	@echo "make run    - set up .venv if needed, run the default SIL scenario (output in $(OUT)/)"
	@echo "make test   - set up .venv if needed, run the whole test suite"
	@echo "make lint   - ruff and mypy"
	@echo "make bench  - the benchmarks (fswemu bench)"
	@echo "make accel  - (re)build the compiled hot-path modules (mypyc; make run/test do it when stale)"

$(STAMP): requirements.lock pyproject.toml
	@test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --disable-pip-version-check -r requirements.lock
	$(BIN)/python -m pip install --quiet --disable-pip-version-check --no-deps -e .
	@touch $@

# The compiled hot path (bus/_accel.py): rebuilt when a source changed; without a C compiler
# everything runs as pure Python (the same results, slower).
ACCEL  = $(BIN)/fswemu accel build --if-stale || echo "make: running pure Python (see fswemu accel --help)"

run: $(STAMP)
	@$(ACCEL)
	$(BIN)/fswemu run scenarios/all.toml --out $(OUT)
	$(BIN)/fswemu info $(OUT)/run.mcap
	@# the timing verdict is printed; a failed limit does not fail the run (make test is the gate)
	-$(BIN)/fswemu budget $(OUT)/run.mcap --png $(OUT)/budget

test: $(STAMP)
	@$(ACCEL)
	$(BIN)/python -m pytest -q

lint: $(STAMP)
	$(BIN)/ruff check bus flight_sw sim_plant tools tests
	$(BIN)/mypy

bench: $(STAMP)
	@$(ACCEL)
	$(BIN)/fswemu bench

accel: $(STAMP)
	$(BIN)/fswemu accel build

clean:
	rm -rf $(VENV) runs .pytest_cache .mypy_cache .ruff_cache .hypothesis
