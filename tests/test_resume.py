"""Exact resume: a training run killed by SIGKILL anywhere and run again ends byte for byte as the
uninterrupted run (episode log, replay buffer, weights of every snapshot and of the final model)."""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.rl.checkpoint import weights_sha256
from rlihf_cli.store import Store

# 240 steps in 50-step episodes shortened by expert starts, one demo, a snapshot every 70 steps.
TRAIN = ["train", "--steps", "240", "--eval-every", "70", "--horizon", "50", "--learning-starts", "20", "--batch-size", "16",
         "--net-arch", "16,16", "--expert-starts", "0.5", "--demos", "1", "--quiet"]
SPARSE = [*TRAIN, "--reward", "sparse"]
RLIHF = [*TRAIN, "--reward", "rlihf", "--subject", "2", "--w-hf", "0.5"]


@pytest.fixture(scope="module")
def eeg_master(tmp_path_factory) -> Path:
    from rlihf_cli.eeg import decoder as decoder_stage

    root = tmp_path_factory.mktemp("eeg-store")
    store = Store(root)
    epochs = store_epochset(store, strong_errp_cohort(n_epochs=60), 64.0, FRONTAL_8, "resume-tests")
    decoder_stage.run(decoder_stage.DecoderConfig(max_epochs=1, patience=1, batch_size=32), epochs, store, threads=1)
    return root


def _store(tmp_path: Path, name: str, eeg_master: Path | None) -> Path:
    root = tmp_path / name
    if eeg_master is not None:
        shutil.copytree(eeg_master, root)
    return root


def _killed(args: list[str], store: Path, crash_at: str) -> None:
    """Run ``rlihf ARGS`` in a fresh interpreter that SIGKILLs itself at ``crash_at``."""
    env = {**os.environ, "RLIHF_CRASH_AT": crash_at}
    done = subprocess.run([sys.executable, "-c", "from rlihf_cli.cli import main; main()", *args, "--store", str(store)],
                          env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == -signal.SIGKILL, done.stderr[-2000:]
    assert not list(store.glob("policy/*/manifest.json"))  # nothing stored by a killed run


def _result(store: Path) -> dict:
    from stable_baselines3 import SAC

    from rlihf_cli.artefacts import Policy

    (manifest,) = [json.loads(p.read_text()) for p in store.glob("policy/*/manifest.json")]
    policy = Policy.load(store / "policy" / manifest["key"])
    return {
        "key": policy.key,
        "episodes": (policy.directory / Policy.EPISODES).read_bytes(),
        "buffer": policy.summary["replay_buffer_sha256"],
        "final": policy.summary["weights_sha256"],
        "final_file": weights_sha256(SAC.load(policy.directory / Policy.FINAL)),
        "snapshots": [(step, weights_sha256(SAC.load(path))) for step, path in policy.checkpoints()],
        "feedback": policy.feedback,
        "resumed_from": policy.summary["resumed_from"],
    }


@pytest.fixture(scope="module")
def references(tmp_path_factory, eeg_master):
    """The uninterrupted runs, one per reward, made in this process."""
    from rlihf_cli.cli import main

    results = {}
    for name, args, eeg in (("sparse", SPARSE, None), ("rlihf", RLIHF, eeg_master)):
        store = _store(tmp_path_factory.mktemp("reference"), name, eeg)
        saved = sys.argv
        sys.argv = ["rlihf", *args, "--store", str(store)]
        try:
            with pytest.raises(SystemExit) as exit_info:
                main()
            assert exit_info.value.code in (0, None)
        finally:
            sys.argv = saved
        results[name] = _result(store)
    return results


CASES = [
    ("sparse", "train:step#100"),  # in the middle of an episode, after the first checkpoint
    ("sparse", "train:step#30"),  # before any checkpoint
    ("sparse", "checkpoint:buffer-written#2"),  # while writing the second checkpoint
    ("sparse", "checkpoint:before-pointer#2"),  # the second checkpoint complete, the pointer not yet switched
    ("sparse", "train:finished"),  # training over, the artefact not yet stored
    ("rlihf", "train:step#130"),
    ("rlihf", "checkpoint:after-pointer"),  # the pointer switched, the older checkpoint not yet removed
]


@pytest.mark.parametrize("reward,crash_at", CASES)
def test_a_killed_run_rerun_equals_the_uninterrupted_run(reward, crash_at, references, eeg_master, tmp_path, cli):
    args = SPARSE if reward == "sparse" else RLIHF
    store = _store(tmp_path, "store", eeg_master if reward == "rlihf" else None)
    _killed(args, store, crash_at)
    code, out, err = cli(*args, "--store", store)
    assert code == 0, err
    resumed, reference = _result(store), references[reward]
    assert reference["resumed_from"] == []
    for field in ("key", "episodes", "buffer", "final", "snapshots", "feedback"):
        assert resumed[field] == reference[field], field
    assert resumed["final_file"] == resumed["final"]
    assert [step for step, _ in resumed["snapshots"]] == [70, 140, 210, 240]
    if crash_at == "train:step#30":
        assert resumed["resumed_from"] == []  # nothing to resume from: it started again
    else:
        assert resumed["resumed_from"] and all(step >= 70 for step in resumed["resumed_from"])
    assert not store.joinpath(".work").exists() or not any(store.joinpath(".work").iterdir())
