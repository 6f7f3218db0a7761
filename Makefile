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

# The real-time tests (tests/conftest.py, REALTIME_MODULES: EGM sessions over UDP,
# signals, study clusters) at normal priority, and beside them the rest on both cores
# under SCHED_IDLE (chrt --idle): a task of that class runs only on CPU nobody else
# wants, and a real-time test's process that wakes takes the core from it at once (nice
# 19 did not: its workers kept the CPU for part of a 4 ms wake-up and a fake controller
# missed its cycles, one fresh clone in four). The real-time part's report prints as it
# goes; the other's, kept in a temporary file, after it. Both parts always run, and the
# target fails if either does. Without chrt the parts run one after the other.
test: $(STAMP)
	@status=0; \
	if command -v chrt > /dev/null && chrt --idle 0 true 2> /dev/null; then \
	  cores_log=$$(mktemp); \
	  echo "tests on both cores (SCHED_IDLE) beside the real-time ones; their report follows"; \
	  chrt --idle 0 $(BIN)/python -m pytest -q -n 2 --dist loadscope -m "not realtime" \
	    --durations=15 > $$cores_log 2>&1 & cores=$$!; \
	  $(BIN)/python -m pytest -q -m realtime --durations=15 || status=1; \
	  wait $$cores || status=1; \
	  echo; echo "tests on both cores:"; cat $$cores_log; rm -f $$cores_log; \
	else \
	  $(BIN)/python -m pytest -q -n 2 --dist loadscope -m "not realtime" --durations=15 || status=1; \
	  $(BIN)/python -m pytest -q -m realtime --durations=15 || status=1; \
	fi; \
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
