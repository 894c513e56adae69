# tandem: `make demo` sets up and runs the main job; `make test` sets up and runs the tests.
PY ?= python3.11
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench lint mutate clean

$(STAMP): pyproject.toml requirements.lock
	@command -v $(PY) >/dev/null 2>&1 || { echo "need $(PY) on PATH"; exit 1; }
	test -x $(BIN)/python || $(PY) -m venv $(VENV)
	$(BIN)/pip install -q --upgrade pip
	# torch first, pinned: the CPU build; an unpinned torch would pull a multi-GB CUDA build.
	$(BIN)/pip install -q torch==2.13.0
	# every other package at a fixed version (requirements.lock: the numeric ones decide the floats)
	$(BIN)/pip install -q -e ".[dev]" -c requirements.lock
	touch $(STAMP)

demo: $(STAMP)
	MUJOCO_GL=egl $(BIN)/tandem demo --out runs/demo/rollout.mp4
	@echo "demo video: $(CURDIR)/runs/demo/rollout.mp4"

test: $(STAMP)
	MUJOCO_GL=egl $(BIN)/python -m pytest -q

# The README's speed and latency figures: results/bench/*.json (CPU model, cores and load inside).
bench: $(STAMP)
	$(BIN)/tandem bench --json results/bench/env.json
	$(BIN)/tandem bench --scheduler checkpoints/scheduler/ours --env.num-envs 128 --json results/bench/scheduler_ours.json

# Mutation testing of task/metrics.py, task/executor.py, eval/run.py, results/slots.py,
# scheduler/policy.py and expert/planner.py ([tool.mutmut] in pyproject.toml): lists the
# mutants the tests let survive. Long: over an hour on 2 cores (results/slots.py alone: 16 min
# and scheduler/policy.py 19 min with one child; expert/planner.py 8 min with two).
mutate: $(STAMP)
	MUJOCO_GL=egl $(BIN)/mutmut run --max-children 2
	$(BIN)/mutmut results

lint: $(STAMP)
	$(BIN)/ruff check src tests

clean:
	rm -rf $(VENV) runs mutants
