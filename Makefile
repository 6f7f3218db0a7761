# Every target creates .venv when it is missing, so a fresh clone needs only `make demo`
# or `make test`.
PYTHON ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench results compare soak clean

$(STAMP): pyproject.toml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e '.[dev]'
	touch $(STAMP)

# The blade-sanding path at 8 mm/s on the simulated IRB 120, from 10 mm beside the path.
demo: $(STAMP)
	$(BIN)/drake-pathfollow simulate models/scenarios/blade_sanding.yaml --out out/demo

# The tests that do not run against the wall clock on both cores, then those that do
# two at a time, then the real-time ones that load the machine on purpose one at a time
# (tests/conftest.py: REALTIME_MODULES, ALONE_TESTS); every part always runs, and the
# target fails if any does.
test: $(STAMP)
	status=0; \
	$(BIN)/python -m pytest -q -n 2 --dist loadscope -m "not realtime" --durations=15 || status=1; \
	$(BIN)/python -m pytest -q -n 2 --dist loadscope -m "realtime and not alone" --durations=15 || status=1; \
	$(BIN)/python -m pytest -q -m alone || status=1; \
	exit $$status

# Every benchmark; results (Markdown + JSON) in benchmarks/results/.
bench: $(STAMP)
	$(BIN)/python -m benchmarks.run_all --out benchmarks/results

# The closed-loop results table alone (benchmarks/results/closed_loop.md).
results: $(STAMP)
	$(BIN)/python -m benchmarks.closed_loop --out benchmarks/results

# Every controller (the converging path and three baselines) on four paths through four
# disturbances: benchmarks/results/compare.md, compare.json, compare_*.png (~10 min).
compare: $(STAMP)
	$(BIN)/python -m benchmarks.compare --out benchmarks/results

# The loop against fake-controller over loopback UDP for 10 minutes.
soak: $(STAMP)
	$(BIN)/python -m benchmarks.soak_egm --duration 600 --out benchmarks/results

clean:
	rm -rf $(VENV) out
