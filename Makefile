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
DEMO_TRAIN_STEPS ?= 2000
DEMO_EVAL_EVERY ?= 1000
export RLIHF_STORE := $(STORE)

.PHONY: install test demo bench clean

install: $(STAMP)

$(STAMP): pyproject.toml Makefile
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet "$(TORCH_SPEC)"
	$(BIN)/python -m pip install --quiet -e ".[test]"
	touch $@

test: $(STAMP)
	$(BIN)/python -m pytest -q

# The main job on the built-in synthetic cohort (grows with each pipeline stage).
demo: $(STAMP)
	$(BIN)/rlihf synth-eeg $(DATA)/synthetic
	$(BIN)/rlihf preprocess $(DATA)/synthetic
	$(BIN)/rlihf pretrain-decoder --max-epochs $(DEMO_DECODER_EPOCHS)
	$(BIN)/rlihf rollout --policy expert --episodes 2
	$(BIN)/rlihf train --reward sparse --steps $(DEMO_TRAIN_STEPS) --eval-every $(DEMO_EVAL_EVERY)
	$(BIN)/rlihf train --reward dense --steps $(DEMO_TRAIN_STEPS) --eval-every $(DEMO_EVAL_EVERY)
	$(BIN)/rlihf train --reward rlihf --subject 1 --steps $(DEMO_TRAIN_STEPS) --eval-every $(DEMO_EVAL_EVERY)
	$(BIN)/rlihf ls

bench: $(STAMP)
	$(BIN)/python benchmarks/bench_preprocess.py
	$(BIN)/python benchmarks/bench_decoder.py
	$(BIN)/python benchmarks/bench_env.py
	$(BIN)/python benchmarks/bench_train.py

clean:
	rm -rf $(VENV) .pytest_cache build src/*.egg-info
