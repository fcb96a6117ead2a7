# Developer entry points. Everything runs from the project venv in .venv, which `make venv`
# builds on first use and refreshes when a requirements file, setup.py or setup.cfg changes.

PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
# Inside the venv, so `rm -rf .venv` also forgets that it was installed.
STAMP := $(VENV)/.rw_allocator.stamp
PIP := $(BIN)/python -m pip --quiet --disable-pip-version-check

# DDS must never leave this machine, and each caller gets its own domain. `:=` keeps a
# stray environment value from widening the range; ROS_DOMAIN_ID honours the environment
# (.ci/run sets it) and tests that start DDS pick their own.
export ROS_AUTOMATIC_DISCOVERY_RANGE := LOCALHOST
export ROS_DOMAIN_ID ?= 42

# bench/soak.py runs for 10 minutes: `make soak`, not part of `make bench`.
BENCHES := $(filter-out bench/soak.py,$(sort $(wildcard bench/*.py)))

# The test tiers, fastest first: each runs as its own pytest, and `make test` prints the wall
# time and outcome of each (then fails if any tier failed). `make check` is the quick tier.
TIERS := unit property integration ros lint
CHECK_TIERS := unit lint
PYTEST := $(BIN)/python -m pytest
# extra pytest arguments for every tier, e.g. `make check PYTEST_ARGS='-x -q'`
PYTEST_ARGS ?=
# the tiers that run on every core (pytest-xdist); the ros tier stays serial (each of its
# tests starts DDS processes and waits for discovery), lint is one process anyway
PARALLEL_TIERS := unit property integration
XDIST ?= -n 2

# Run the tiers named in $(1) one after another: each pytest's own summary line, then a table
# of tier, exit status, tests passed and failed and wall time [s], and one closing line of the
# counts over every tier; the exit status is the first failing tier's.
define run_tiers
	@status=0; table=''; passed=0; failed=0; log=$$(mktemp); total_start=$$(date +%s.%N); \
	for t in $(1); do \
	    echo "== tier $$t: pytest test/$$t"; \
	    start=$$(date +%s.%N); \
	    par=''; case ' $(PARALLEL_TIERS) ' in *" $$t "*) par='$(XDIST)';; esac; \
	    { $(PYTEST) test/$$t $$par $(PYTEST_ARGS); echo $$? > $$log.rc; } | tee $$log; rc=$$(cat $$log.rc); \
	    secs=$$(echo "$$(date +%s.%N) $$start" | awk '{printf "%.1f", $$1 - $$2}'); \
	    p=$$(tail -n 1 $$log | grep -oE '[0-9]+ passed' | grep -oE '[0-9]+' || echo 0); \
	    f=$$(tail -n 1 $$log | grep -oE '[0-9]+ (failed|error|errors)' | grep -oE '[0-9]+' \
	         | awk '{s += $$1} END {print s + 0}'); \
	    passed=$$((passed + p)); failed=$$((failed + f)); \
	    table="$$table$$(printf '%-12s %-9s %6s %6s %8s s' $$t $$([ $$rc -eq 0 ] && echo passed || echo "failed:$$rc") $$p $$f $$secs)\n"; \
	    [ $$rc -eq 0 ] || [ $$status -ne 0 ] || status=$$rc; \
	done; \
	rm -f $$log $$log.rc; \
	secs=$$(echo "$$(date +%s.%N) $$total_start" | awk '{printf "%.1f", $$1 - $$2}'); \
	printf '\n== tiers (wall time)\n%-12s %-9s %6s %6s %8s\n%b%-12s %-9s %6s %6s %8s s\n' \
	    tier outcome passed failed time "$$table" total \
	    $$([ $$status -eq 0 ] && echo passed || echo failed) $$passed $$failed $$secs; \
	echo "tests: $$passed passed, $$failed failed"; \
	exit $$status
endef

.DEFAULT_GOAL := help
.PHONY: help venv run check test fuzz soak lint bench clean

help:
	@echo 'make venv   create/refresh .venv (runtime + dev requirements, editable install)'
	@echo 'make run    closed-loop ROS 2 demo (sim_node + allocator_node), then the envelope report'
	@echo 'make check  the quick tier: unit tests and linters (about a minute)'
	@echo 'make test   every tier (unit, property, integration, ros, lint), timed per tier'
	@echo 'make fuzz   property and stateful suites at fuzz size (>= 1e6 commands, >= 1000 runs)'
	@echo 'make soak   10-minute real-DDS soak of the node at 200 Hz (bench/soak.py)'
	@echo 'make lint   linter tests only (pytest -m linter)'
	@echo 'make bench  run every bench/*.py'
	@echo 'make clean  remove .venv, build/install/log and caches'

venv: $(STAMP)

# `--use-pep517 -e .` makes pip build a PEP 660 editable wheel and install its console
# scripts (rw-allocator, allocator_node) into .venv/bin. Without it, pip 23.2 falls back to
# `setup.py develop` whenever `wheel` is in the venv; that honours setup.cfg's [develop]
# script_dir (kept for colcon and `ros2 run`) and puts them into .venv/lib/rw_allocator.
$(STAMP): requirements.txt requirements-dev.txt requirements-campaign.txt setup.py setup.cfg \
		package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(PIP) install -r requirements-dev.txt
	$(PIP) install --use-pep517 -e .
	touch $@

# The main job: the closed-loop ROS 2 demo (sim_node + allocator_node on loopback, recorded
# to out/demo/bag), then the envelope report of the same array.
run: $(STAMP)
	$(BIN)/rw-allocator demo --out out/demo
	$(BIN)/rw-allocator envelope config/six_wheel.yaml

check: $(STAMP)
	$(call run_tiers,$(CHECK_TIERS))

test: $(STAMP)
	$(call run_tiers,$(TIERS))

# The property (test/property) and stateful suites with the `fuzz` hypothesis profile.
fuzz: $(STAMP)
	HYPOTHESIS_PROFILE=fuzz $(BIN)/python -m pytest -m fuzzable -p no:cacheprovider -q -s

soak: $(STAMP)
	$(BIN)/python bench/soak.py

lint: $(STAMP)
	$(BIN)/python -m pytest -m linter

bench: $(STAMP)
	@test -n '$(BENCHES)' || echo 'no bench/*.py to run'
	@set -e; for b in $(BENCHES); do echo "== $$b"; $(BIN)/python "$$b"; done

clean:
	rm -rf $(VENV) build install log .pytest_cache *.egg-info
	find . -name __pycache__ -type d -prune -exec rm -rf {} +
