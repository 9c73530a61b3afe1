# rlihf: `make demo` and `make test` work on a fresh machine; everything installs into .venv.
PYTHON ?= python3
VENV ?= .venv
# The CPU build of torch lies on this machine's disk; GPU users: make TORCH_SPEC='torch==2.13.0' with their index.
TORCH_SPEC ?= torch==2.13.0
BIN := $(VENV)/bin
STAMP := $(VENV)/.rlihf-installed
DATA ?= data
STORE ?= artifacts
# The demo's small budget (the thesis protocol uses the defaults: up to 30 epochs per fold).
DEMO_DECODER_EPOCHS ?= 3
# ... and a few thousand SAC steps per reward (the thesis protocol: 150000, checkpoints every 10000).
DEMO_TRAIN_STEPS ?= 1500
DEMO_EVAL_EVERY ?= 500
DEMO_SUBJECTS ?= 1 2 3
DEMO_ROLLOUTS ?= 2
# The demo keeps its own store, so that its small-budget runs never mix with the protocol's in one report.
DEMO_STORE ?= artifacts-demo
# Extra `rlihf sweep` options for make reproduce / reproduce-lite, e.g. SWEEP='--address auto' on a Ray cluster.
SWEEP ?=
export RLIHF_STORE := $(STORE)

.PHONY: install test demo reproduce reproduce-lite bench clean

install: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The main job: the whole pipeline on the built-in synthetic cohort at a small budget (the report says so).
demo: export RLIHF_STORE := $(DEMO_STORE)
demo: $(STAMP)
	$(BIN)/rlihf synth-eeg $(DATA)/synthetic
	$(BIN)/rlihf preprocess $(DATA)/synthetic
	$(BIN)/rlihf pretrain-decoder --max-epochs $(DEMO_DECODER_EPOCHS)
	$(BIN)/rlihf rollout --policy expert --episodes 2
	$(BIN)/rlihf train --reward sparse --steps $(DEMO_TRAIN_STEPS) --eval-every $(DEMO_EVAL_EVERY)
	$(BIN)/rlihf train --reward dense --steps $(DEMO_TRAIN_STEPS) --eval-every $(DEMO_EVAL_EVERY)
	for s in $(DEMO_SUBJECTS); do $(BIN)/rlihf train --reward rlihf --subject $$s --steps $(DEMO_TRAIN_STEPS) --eval-every $(DEMO_EVAL_EVERY) || exit 1; done
	$(BIN)/rlihf evaluate --rollouts $(DEMO_ROLLOUTS)
	$(BIN)/rlihf evaluate --rollouts $(DEMO_ROLLOUTS) --policy expert --policy random
	$(BIN)/rlihf report --out report/demo
	@echo "report: $(CURDIR)/report/demo/report.html"

# The thesis protocol (rlihf sweep --preset thesis): 12 subjects x 5 seeds, sparse, dense and RLIHF at three
# weights, 150k steps each, every checkpoint evaluated, the references and the report, as Ray tasks.
# Restartable: finished nodes are cache hits in the store, an interrupted run resumes from its checkpoint.
reproduce: $(STAMP)
	$(BIN)/rlihf synth-eeg $(DATA)/synthetic
	EPOCHS=$$($(BIN)/rlihf preprocess $(DATA)/synthetic) && $(BIN)/rlihf sweep --preset thesis --epochs $$EPOCHS --out report/thesis $(SWEEP)

# The lite protocol: 3 subjects (best, median, worst decoder accuracy) x 3 seeds x sparse, dense, RLIHF 0.1 and 0.7
# at the full budget; about a day on 2 cores.
reproduce-lite: $(STAMP)
	$(BIN)/rlihf synth-eeg $(DATA)/synthetic
	EPOCHS=$$($(BIN)/rlihf preprocess $(DATA)/synthetic) && $(BIN)/rlihf sweep --preset lite --epochs $$EPOCHS --out report/lite $(SWEEP)

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_preprocess.py
	$(BIN)/python benchmarks/bench_decoder.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_train.py
	$(BIN)/python benchmarks/bench_evaluate.py
	$(BIN)/python benchmarks/reliability.py
	$(BIN)/python benchmarks/bench_sweep.py

clean:
	rm -rf $(VENV) .pytest_cache build src/*.egg-info
