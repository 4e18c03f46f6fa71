# The two commands a new user needs: `make train` and `make test`. Each sets up .venv first.
PYTHON ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
TRAIN_TIMESTEPS ?= 1000000
TRAIN_WORKERS ?= 2
TRAIN_ARGS ?=

.PHONY: install train lint test learning bench reproduce report clean

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	touch $(STAMP)

install: $(STAMP)

## MEPS on HalfCheetah-v5 with the paper preset, 1M environment steps on a local 2-worker Ray cluster.
train: install
	$(BIN)/meps-dist train --algo meps --env HalfCheetah-v5 --preset paper --timesteps $(TRAIN_TIMESTEPS) --executor ray --workers $(TRAIN_WORKERS) $(TRAIN_ARGS)

## ruff's checks and its formatting, on the whole repository (line length: pyproject.toml).
lint: install
	$(BIN)/ruff check .
	$(BIN)/ruff format --check .

## The lint, then the test suite (6-7 minutes on 2 cores, real Ray clusters included), and its 15 slowest tests.
test: install lint
	$(BIN)/python -m pytest -q --durations=15

## The learning benchmark of experiments/reproduction/learning.py (about an hour on 2 cores).
learning: install
	$(BIN)/python experiments/reproduction/learning.py --jobs 2

## Trainer env-steps/s against the raw MuJoCo ceiling (docs/performance.md), about 15 minutes, and 2-3 more (estimated) for the probes around each stretch.
bench: install
	$(BIN)/meps-dist bench --task HalfCheetah-v5 --task Swimmer-v5 --task Hopper-v5 --workers 1,2 --iterations 20 --json experiments/results/bench/meps.json
	$(BIN)/meps-dist bench --task Hopper-v5 --workers 1,2 --iterations 20 --set alpha=0 --json experiments/results/bench/meps_hopper_alpha0.json
	$(BIN)/meps-dist bench --task Ant-v5 --workers 1,2 --iterations 4 --json experiments/results/bench/meps_ant.json

## The paper reproduction (experiments/REPRODUCTION.md): many hours on 2 cores, resumable (rerun
## to continue). Swimmer and HalfCheetah first, then Fig. 3, then Hopper, then Ant, then the entropy readings.
reproduce: install
	$(BIN)/meps-dist sweep experiments/specs/fig2.toml --only 'Swimmer-v5__*' --only 'HalfCheetah-v5__*'
	$(BIN)/meps-dist sweep experiments/specs/fig3-alpha.toml
	$(BIN)/meps-dist sweep experiments/specs/fig3-v.toml
	$(BIN)/meps-dist sweep experiments/specs/fig2.toml --only 'Hopper-v5__*'
	$(BIN)/meps-dist sweep experiments/specs/fig2.toml
	$(BIN)/meps-dist sweep experiments/specs/entropy.toml
	$(BIN)/meps-dist sweep experiments/specs/entropy-screen.toml
	$(BIN)/meps-dist sweep experiments/specs/entropy-ant10m.toml
	$(BIN)/meps-dist sweep experiments/specs/entropy-ant10m-noshift.toml
	$(MAKE) report

## Figures and tables of whatever runs exist (experiments/results/fig2, fig3, entropy, entropy-screen).
report: install
	$(BIN)/meps-dist report experiments/specs/fig2.toml -o experiments/results/fig2
	-$(BIN)/meps-dist report experiments/specs/fig3-alpha.toml -o experiments/results/fig3/alpha
	-$(BIN)/meps-dist report experiments/specs/fig3-v.toml -o experiments/results/fig3/v
	-$(BIN)/meps-dist report experiments/specs/entropy.toml -o experiments/results/entropy
	-$(BIN)/meps-dist report experiments/specs/entropy-screen.toml -o experiments/results/entropy-screen
	-$(BIN)/meps-dist report experiments/specs/entropy-ant10m.toml -o experiments/results/entropy-ant10m
	-$(BIN)/meps-dist report experiments/specs/entropy-ant10m-noshift.toml -o experiments/results/entropy-ant10m-noshift
	-$(BIN)/python experiments/reproduction/fig2_default.py

clean:
	rm -rf $(VENV) *.egg-info .pytest_cache
