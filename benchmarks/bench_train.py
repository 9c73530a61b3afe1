"""Benchmark: training steps per second of `rlihf train` against a bare stable-baselines3 loop.

In one process, in alternating rounds, over the same steps after learning starts:
(a) `rlihf train --reward sparse` (through the store, with the training-reward wrapper,
episode logging, progress hook and a checkpoint with replay buffer) against a bare
``SAC.learn`` on the same environment with the same settings; target >= 0.95;
(b) `--reward rlihf` with the streaming feedback path (observer, epoch draw, ring buffer,
EEGNet on a 32-channel x 2 s epoch every step) against `--reward sparse`; target >= 0.9.
The decoder is an untrained-to-convergence EEGNet of the real shape (32 x 512 at 256 Hz):
inference costs the same whatever its weights. Also reports the projected time of a
150k-step run.

    .venv/bin/python benchmarks/bench_train.py [--steps 1100] [--rounds 2]
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent / "src"))

import result_files  # noqa: E402  (benchmarks/result_files.py, beside this script)

from rlihf_cli.artefacts import EpochSet, SubjectEpochs  # noqa: E402
from rlihf_cli.eeg import decoder as decoder_stage  # noqa: E402
from rlihf_cli.eeg.montage import ACTICHAMP_32  # noqa: E402
from rlihf_cli.rl.train import run  # noqa: E402
from rlihf_cli.rl.train_config import TrainConfig  # noqa: E402
from rlihf_cli.sim.env import make_env  # noqa: E402
from rlihf_cli.store import Store  # noqa: E402

LEARNING_STARTS = 100


def eeg_inputs(store: Store):
    """A small 32-channel, 2 s, 256 Hz epoch set and a one-fold decoder trained for one epoch."""
    rng = np.random.default_rng(0)
    parts = []
    for k in range(3):
        y = (rng.random(80) < 0.3).astype(np.int8)
        X = (rng.normal(0, 10e-6, (80, len(ACTICHAMP_32), 512))).astype(np.float32)
        parts.append(SubjectEpochs(f"{k + 1:02d}", X, y, np.arange(80), np.zeros(80, np.int16)))
    attrs = {"sfreq": 256.0, "ch_names": list(ACTICHAMP_32), "n_times": 512, "tmin": 0.0, "tmax": 2.0, "unit": "V"}
    directory, _ = store.produce(EpochSet.kind, EpochSet.schema_version, {"benchmark": True}, {}, lambda s, w: EpochSet.save(s, attrs, parts))
    epochs = EpochSet.load(directory)
    config = decoder_stage.DecoderConfig(max_epochs=1, patience=1, subjects=("1",))
    return epochs, decoder_stage.run(config, epochs, store, threads=1)


def timed_after_learning_starts():
    """An on_step hook that records when learning starts and when the run ends."""
    marks = {}

    def on_step(step: int) -> None:
        if step == LEARNING_STARTS:
            marks["start"] = time.perf_counter()
        marks["end"] = time.perf_counter()
        marks["steps"] = step

    return marks, on_step


CHECKPOINT_COSTS: list[float] = []


def rlihf_train(reward: str, steps: int, root: Path, epochs=None, decoder=None) -> float:
    """Steps/s from learning start to the last step; the one checkpoint (written after the last
    step's mark) is timed apart and reported amortised over the real interval of 10k steps."""
    marks, on_step = timed_after_learning_starts()
    config = TrainConfig(reward=reward, subject="1" if reward == "rlihf" else None, steps=steps, eval_every=steps)
    policy = run(config, Store(root), epochs, decoder, threads=1, on_step=on_step)
    CHECKPOINT_COSTS.append(policy.summary["checkpoint_time_s"])
    return (marks["steps"] - LEARNING_STARTS) / (marks["end"] - marks["start"])


def bare_sb3(steps: int) -> float:
    import torch
    from stable_baselines3 import SAC
    from stable_baselines3.common.callbacks import BaseCallback

    torch.set_num_threads(1)
    marks, on_step = timed_after_learning_starts()

    class Timer(BaseCallback):
        def _on_step(self) -> bool:
            on_step(self.num_timesteps)
            return True

    env = make_env(reward="sparse")
    model = SAC("MlpPolicy", env, seed=0, verbose=0, buffer_size=steps)
    model.learn(steps, callback=Timer())
    env.close()
    return (marks["steps"] - LEARNING_STARTS) / (marks["end"] - marks["start"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=1100)
    parser.add_argument("--rounds", type=int, default=2)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        epochs, decoder = eeg_inputs(Store(tmp / "eeg"))
        rounds = []
        for i in range(args.rounds):
            bare = bare_sb3(args.steps)
            sparse = rlihf_train("sparse", args.steps, tmp / f"sparse{i}")
            rlihf = rlihf_train("rlihf", args.steps, tmp / f"rlihf{i}", epochs, decoder)
            rounds.append({"bare_sb3": bare, "sparse": sparse, "rlihf": rlihf, "sparse_vs_bare": sparse / bare, "rlihf_vs_sparse": rlihf / sparse})
            print(f"round {i + 1}: bare {bare:.1f}, sparse {sparse:.1f}, rlihf {rlihf:.1f} steps/s", file=sys.stderr)
    result = {
        "rounds": rounds,
        "steps_measured_per_run": args.steps - LEARNING_STARTS,
        "sparse_vs_bare": statistics.median(r["sparse_vs_bare"] for r in rounds),
        "rlihf_vs_sparse": statistics.median(r["rlihf_vs_sparse"] for r in rounds),
        "checkpoint_s_median": statistics.median(CHECKPOINT_COSTS),
        "projected_150k_run_min": {k: round(150_000 / statistics.median(r[k] for r in rounds) / 60, 1) for k in ("bare_sb3", "sparse", "rlihf")},
    }
    out = result_files.save("train", result)
    print(
        f"sparse / bare SB3: {result['sparse_vs_bare']:.3f}; rlihf (streaming) / sparse: {result['rlihf_vs_sparse']:.3f}; "
        f"checkpoint (policy + replay buffer) {result['checkpoint_s_median']:.2f} s each, once per 10k steps; "
        f"projected 150k-step run: {result['projected_150k_run_min']} min -> {out}",
        file=sys.stderr,
    )


if __name__ == "__main__":
    main()
