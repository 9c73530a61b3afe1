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
# The thesis protocol (make reproduce): every subject, 5 seeds, three feedback weights.
SUBJECTS ?= 1 2 3 4 5 6 7 8 9 10 11 12
SEEDS ?= 0 1 2 3 4
WEIGHTS ?= 0.1 0.4 0.7
# The scripted expert's help, the same for every condition: without it no dense run placed the can
# from the start pose in 150k steps (issue 5). EXPERT_HELP= runs the thesis's SAC alone.
EXPERT_HELP ?= --expert-starts 0.5 --demos 20
# Worker processes for the protocol's evaluation (one per core; the results do not depend on it).
JOBS ?= $(shell nproc 2>/dev/null || echo 1)
export RLIHF_STORE := $(STORE)

.PHONY: install test demo reproduce bench clean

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

# The thesis protocol: 12 subjects x 5 seeds, sparse, dense and RLIHF at three weights, 150k steps each.
# Restartable: finished runs are cache hits in the store, an interrupted run resumes from its checkpoint.
reproduce: $(STAMP)
	$(BIN)/rlihf synth-eeg $(DATA)/synthetic
	$(BIN)/rlihf preprocess $(DATA)/synthetic
	$(BIN)/rlihf pretrain-decoder
	for seed in $(SEEDS); do \
	  $(BIN)/rlihf train --reward sparse --seed $$seed $(EXPERT_HELP) || exit 1; \
	  $(BIN)/rlihf train --reward dense --seed $$seed $(EXPERT_HELP) || exit 1; \
	  for s in $(SUBJECTS); do for w in $(WEIGHTS); do \
	    $(BIN)/rlihf train --reward rlihf --subject $$s --seed $$seed --w-hf $$w $(EXPERT_HELP) || exit 1; \
	  done; done; \
	done
	$(BIN)/rlihf evaluate --jobs $(JOBS)
	$(BIN)/rlihf evaluate --policy expert --policy random
	$(BIN)/rlihf report --out report/thesis
	@echo "report: $(CURDIR)/report/thesis/report.html"

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_preprocess.py
	$(BIN)/python benchmarks/bench_decoder.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_train.py
	$(BIN)/python benchmarks/bench_evaluate.py
	$(BIN)/python benchmarks/reliability.py

clean:
	rm -rf $(VENV) .pytest_cache build src/*.egg-info
