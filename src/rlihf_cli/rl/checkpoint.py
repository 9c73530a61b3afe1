"""Resume checkpoints of a training run, written so that a kill at any moment leaves the last one whole.

A checkpoint is taken between two training steps at an episode boundary, where the next
episode's start is a pure function of the run's seed and the episode's index (see
``ExpertStarts``), so nothing of the environment needs saving but that index. It is a
directory ``resume/step_NNNNNNN/`` holding:

- ``model.zip``: SB3's SAC (weights, target critics, Adam states, entropy coefficient and its
  optimiser, step and update counters, the last observation);
- ``replay_buffer.pkl``: the replay buffer;
- ``rngs.pkl``: the global RNG states (torch, numpy, random) and the action space's;
- ``state.json``: the run's own state (episode index, w_hf clock, epoch sampler, feedback
  stream, tally, resumes) and ``episodes.csv``: the episode log so far.

Every file and the directory are fsynced before the pointer file ``resume/LATEST`` is
switched to it (atomically, and last); older checkpoints are removed after that.
"""

from __future__ import annotations

import hashlib
import json
import pickle
import random
import shutil
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from rlihf_cli.durable import fsync_path, fsync_tree, replace_atomically
from rlihf_cli.faults import crash_point
from rlihf_cli.rl.episode_log import EPISODE_LOG

POINTER = "LATEST"


def capture_rngs(model) -> dict:
    import torch

    return {
        "torch": torch.get_rng_state(),
        "numpy": np.random.get_state(),
        "random": random.getstate(),
        "action_space": model.action_space.np_random.bit_generator.state,
    }


def restore_rngs(model, rngs: dict) -> None:
    import torch

    torch.set_rng_state(rngs["torch"])
    np.random.set_state(rngs["numpy"])
    random.setstate(rngs["random"])
    model.action_space.np_random.bit_generator.state = rngs["action_space"]


def replay_buffer_sha256(buffer) -> str:
    """Digest of the transitions in an SB3 replay buffer (what two runs must agree on, byte for byte)."""
    filled = buffer.buffer_size if buffer.full else buffer.pos
    digest = hashlib.sha256(f"{buffer.pos}:{buffer.full}".encode())
    for name in ("observations", "next_observations", "actions", "rewards", "dones", "timeouts"):
        array = getattr(buffer, name, None)
        if array is not None:
            digest.update(np.ascontiguousarray(array[:filled]).tobytes())
    return digest.hexdigest()


def weights_sha256(model) -> str:
    """Digest of every tensor of the policy (actor, critics, target critics) in name order."""
    digest = hashlib.sha256()
    for name, tensor in sorted(model.policy.state_dict().items()):
        digest.update(name.encode())
        digest.update(tensor.detach().cpu().numpy().tobytes())
    return digest.hexdigest()


@dataclass
class Checkpoint:
    """One checkpoint directory, read back."""

    directory: Path

    @property
    def step(self) -> int:
        return int(self.state["step"])

    @property
    def state(self) -> dict:
        return json.loads((self.directory / "state.json").read_text())

    @property
    def model_path(self) -> Path:
        return self.directory / "model.zip"

    @property
    def buffer_path(self) -> Path:
        return self.directory / "replay_buffer.pkl"

    def rngs(self) -> dict:
        with open(self.directory / "rngs.pkl", "rb") as fh:
            return pickle.load(fh)

    def episodes(self) -> list[dict]:
        return EPISODE_LOG.records(EPISODE_LOG.read(self.directory / "episodes.csv"))


class ResumeCheckpoints:
    """The checkpoints of one run under ``root``; only the one ``LATEST`` names is ever read."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def latest(self) -> Checkpoint | None:
        pointer = self.root / POINTER
        if not pointer.is_file():
            return None
        directory = self.root / pointer.read_text().strip()
        if not (directory / "state.json").is_file():
            raise RuntimeError(f"{pointer} names {directory}, which is not a complete checkpoint")
        return Checkpoint(directory)

    def write(self, model, state: dict, episodes: list[dict], with_buffer: bool = True) -> Checkpoint:
        """Write a checkpoint of ``model`` and the run's ``state`` (JSON), then point ``LATEST`` at it."""
        name = f"step_{int(state['step']):07d}"
        directory = self.root / name
        staging = self.root / f".{name}.partial"
        shutil.rmtree(staging, ignore_errors=True)
        staging.mkdir(parents=True)
        model.save(staging / "model.zip")
        crash_point("checkpoint:model-written")
        if with_buffer:
            with open(staging / "replay_buffer.pkl", "wb") as fh:
                model.save_replay_buffer(fh)
        crash_point("checkpoint:buffer-written")
        with open(staging / "rngs.pkl", "wb") as fh:
            pickle.dump(capture_rngs(model), fh)
        EPISODE_LOG.write(staging / "episodes.csv", episodes)
        (staging / "state.json").write_text(json.dumps(state))
        fsync_tree(staging)
        shutil.rmtree(directory, ignore_errors=True)  # a leftover of the same step from a killed attempt
        staging.rename(directory)
        fsync_path(self.root)
        crash_point("checkpoint:before-pointer")
        with replace_atomically(self.root / POINTER) as tmp:
            tmp.write_text(name + "\n")
        crash_point("checkpoint:after-pointer")
        for old in self.root.iterdir():
            if old.is_dir() and old.name != name:
                shutil.rmtree(old, ignore_errors=True)
        return Checkpoint(directory)
