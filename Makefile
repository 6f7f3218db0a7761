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
# signals, study clusters) at normal priority, and beside them, at the lowest priority
# (nice 19), the rest on both cores: the scheduler then gives the real-time tests the CPU
# whenever they wake (a fake controller starved of its cycles looks like a robot at
# 6 ms), and the rest takes what they leave (measured: the real-time part took 437 s
# beside it against 419 s alone, the whole 734 s against 890 s one part after the
# other). The real-time part's report prints as it goes; the other's, kept in a
# temporary file, after it. Both parts always run, and the target fails if either does.
test: $(STAMP)
	@status=0; cores_log=$$(mktemp); \
	echo "tests on both cores (nice 19) beside the real-time ones; their report follows"; \
	nice -n 19 $(BIN)/python -m pytest -q -n 2 --dist loadscope -m "not realtime" \
	  --durations=15 > $$cores_log 2>&1 & cores=$$!; \
	$(BIN)/python -m pytest -q -m realtime --durations=15 || status=1; \
	wait $$cores || status=1; \
	echo; echo "tests on both cores:"; cat $$cores_log; rm -f $$cores_log; \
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
