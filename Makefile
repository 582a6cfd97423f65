# wbvla: the two set-up commands are `make demo` and `make test` (see README.md).
PY ?= python3
VENV ?= .venv
BIN := $(VENV)/bin
# Exact torch build: on Linux x86-64 PyPI serves CUDA wheels for this pin; a CPU build is taken where present.
TORCH_PIN ?= torch==2.13.0
RUNS ?= runs
# pytest-xdist workers for `make test` (at most this many, one per CPU core); the realtime tests run alone after
TEST_WORKERS ?= 4
export MUJOCO_GL ?= egl

.PHONY: help venv install install-dev demo test test-quick lint typecheck bench clean

help:
	@echo "make demo   - create $(VENV), install wbvla, run the pipeline on embedded defaults into $(RUNS)/"
	@echo "make test   - create $(VENV), install wbvla[g1,dev], run the test suite (what CI runs)"
	@echo "make test-quick - the same without the end-to-end runs marked slow (an inner loop, not a check)"
	@echo "make lint   - ruff format check and lint;  make typecheck - mypy on the library"
	@echo "make bench  - run the benchmarks (JSON on stdout)"

$(BIN)/python:
	$(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip

$(VENV)/.installed: $(BIN)/python pyproject.toml
	$(BIN)/pip install -q "$(TORCH_PIN)"
	$(BIN)/pip install -q -e .
	touch $@

$(VENV)/.installed-dev: $(VENV)/.installed
	$(BIN)/pip install -q "$(TORCH_PIN)" -e ".[g1,dev]"
	touch $@

install: $(VENV)/.installed
install-dev: $(VENV)/.installed-dev

demo: install
	$(BIN)/wbvla robots
	$(BIN)/wbvla collect-ego --synthetic loco --clips 16 --runs-root $(RUNS) --name demo-loco
	$(BIN)/wbvla collect-ego --synthetic mani --clips 8 --runs-root $(RUNS) --name demo-mani
	$(BIN)/wbvla collect-ego --inspect "$$(ls -d $(RUNS)/collect-ego/*-demo-loco* | tail -n 1)" --out $(RUNS)/demo-loco-contact_sheet.png
	$(BIN)/wbvla train-lam --kind loco --data "$$(ls -d $(RUNS)/collect-ego/*-demo-loco* | tail -n 1)" --steps 20 --width 64 --depth 1 --decoder-depth 1 --val-every 10 --runs-root $(RUNS) --name demo-loco
	$(BIN)/wbvla rrg --lam "$$(ls -d $(RUNS)/train-lam/*-demo-loco* | tail -n 1)" --data "$$(ls -d $(RUNS)/collect-ego/*-demo-loco* | tail -n 1)" --data "$$(ls -d $(RUNS)/collect-ego/*-demo-mani* | tail -n 1)" --split all --runs-root $(RUNS) --name demo
	$(BIN)/wbvla train-lam --kind mani --data "$$(ls -d $(RUNS)/collect-ego/*-demo-mani* | tail -n 1)" --steps 20 --width 64 --depth 1 --decoder-depth 1 --val-every 10 --runs-root $(RUNS) --name demo-mani
	$(BIN)/wbvla pretrain-vla --lam-loco "$$(ls -d $(RUNS)/train-lam/*-demo-loco* | tail -n 1)" --lam-mani "$$(ls -d $(RUNS)/train-lam/*-demo-mani* | tail -n 1)" --data "$$(ls -d $(RUNS)/collect-ego/*-demo-loco* | tail -n 1)" "$$(ls -d $(RUNS)/collect-ego/*-demo-mani* | tail -n 1)" --steps 20 --width 64 --depth 1 --val-every 10 --runs-root $(RUNS) --name demo
	$(BIN)/wbvla sim --robot x2 --motion stand-squat --runs-root $(RUNS) --name demo
	mkdir -p $(RUNS)
	$(BIN)/wbvla arm-motion --robot x2 --out $(RUNS)/arm_motion_x2.h5
	$(BIN)/wbvla train-lmo --robot x2 --stages 1,2 --iterations 3 --num-envs 128 --arm-motion $(RUNS)/arm_motion_x2.h5 --runs-root $(RUNS) --name demo
	$(BIN)/wbvla eval-sim --metric accuracy --policy stand --policy "$$(ls -d $(RUNS)/train-lmo/*-demo* | tail -n 1)" --trials 2 --runs-root $(RUNS) --name demo
	$(BIN)/wbvla eval-sim --metric coms --policy stand --policy "$$(ls -d $(RUNS)/train-lmo/*-demo* | tail -n 1)" --trials 2 --arm-motion $(RUNS)/arm_motion_x2.h5 --runs-root $(RUNS) --name demo
	$(BIN)/wbvla collect-ego --synthetic teleop --task cart-pushing --episodes 2 --runs-root $(RUNS) --name demo
	$(BIN)/wbvla finetune --vla "$$(ls -d $(RUNS)/pretrain-vla/*-demo* | tail -n 1)" --data "$$(ls -d $(RUNS)/collect-ego/*-demo | tail -n 1)" --steps 20 --batch-size 8 --val-every 10 --runs-root $(RUNS) --name demo
	$(BIN)/wbvla eval-sim --metric tasks --task cart-pushing --episodes 1 --policy "$$(ls -d $(RUNS)/finetune/*-demo* | tail -n 1)" --runs-root $(RUNS) --name demo-vla
	$(BIN)/wbvla eval-sim --metric tasks --task all --episodes 1 --runs-root $(RUNS) --name demo-tasks
	@echo "demo runs written under $(RUNS)/"

test: install-dev
	$(BIN)/python -m pytest -q -n auto --maxprocesses $(TEST_WORKERS) --dist loadfile -m "not realtime"
	$(BIN)/python -m pytest -q -m realtime

test-quick: install-dev
	$(BIN)/python -m pytest -q -n auto --maxprocesses $(TEST_WORKERS) --dist loadfile -m "not slow and not realtime"

lint: install-dev
	$(BIN)/ruff format --check src tests benchmarks examples
	$(BIN)/ruff check src tests benchmarks examples

typecheck: install-dev
	$(BIN)/mypy

bench: install-dev
	$(BIN)/python benchmarks/sim_throughput.py --robot x2 --json
	$(BIN)/python benchmarks/teleop_demos.py --json
	$(BIN)/python benchmarks/lmo_env.py --json
	$(BIN)/python benchmarks/policy_latency.py --json
	$(BIN)/python benchmarks/ingest.py --json
	$(BIN)/python benchmarks/egomotion_labels.py --json
	$(BIN)/python benchmarks/lam_train.py --json

clean:
	rm -rf $(VENV) .pytest_cache .ruff_cache .mypy_cache
