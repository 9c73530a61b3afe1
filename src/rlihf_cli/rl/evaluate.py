"""`rlihf evaluate`: roll out every checkpoint of a policy under the unified reward.

Each checkpoint gets ``rollouts`` episodes with the deterministic policy, in an evaluation
environment whose seeds lie apart from any training seed; the scripted expert and random
actions are evaluated the same way as reference rows, in the task the policies they stand
beside were trained in (:func:`reference_task`). Per rollout the stage records the thesis's
metrics and the end-effector trajectory, so that the report (and anyone else) can recompute
them.
"""

from __future__ import annotations

import csv
from dataclasses import asdict
from pathlib import Path

import numpy as np

from rlihf_cli.artefacts import Evaluation, Policy
from rlihf_cli.errors import BadInput
from rlihf_cli.migrate import migrate_training
from rlihf_cli.rl.evaluate_config import EvaluationConfig
from rlihf_cli.progress import Progress, Silent
from rlihf_cli.sim.env import TaskConfig, evaluation_task, make_env
from rlihf_cli.sim.observer import ObserverConfig
from rlihf_cli.sim.rollout import POLICIES, Episode, rollout
from rlihf_cli.store import Store, canonical_json

REFERENCE_POLICIES = tuple(POLICIES)  # expert, random

ROLLOUT_COLUMNS = (
    "step", "rollout", "seed", "steps", "success", "return_unified", "path_efficiency", "path_deviation",
    "collisions", "min_clearance", "error_fraction",
)


def reference_task(policies: list[Policy]) -> TaskConfig:
    """The one task the references are evaluated in beside these policies: theirs (the default
    task when there are none); refused when they were trained in different tasks."""
    keys_of: dict[str, list[str]] = {}
    tasks: dict[str, TaskConfig] = {}
    for policy in policies:
        task = evaluation_task(policy.config["task"])
        name = canonical_json(task.to_dict())
        tasks[name] = task
        keys_of.setdefault(name, []).append(policy.key[:8])
    if len(tasks) > 1:
        groups = "; ".join(", ".join(keys) for keys in keys_of.values())
        raise BadInput(
            f"the policies were trained in {len(tasks)} different tasks ({groups}); "
            "pass --task-of KEY to name the policy whose task the expert and random references are evaluated in."
        )
    return next(iter(tasks.values())) if tasks else TaskConfig()


def sb3_policy(model):
    """A rollout policy factory for a trained SB3 model (deterministic actions)."""
    return lambda env, seed: (lambda observation: model.predict(observation, deterministic=True)[0])


def _policy_factory(target: str):
    """``target``: a reference policy's name or the path of an SB3 checkpoint."""
    if target in POLICIES:
        return POLICIES[target]
    from stable_baselines3 import SAC

    return sb3_policy(SAC.load(target, device="cpu"))


def _row(step: int, index: int, episode: Episode) -> dict:
    summary = episode.summary()
    return {"step": step, "rollout": index, **{c: summary[c] for c in ROLLOUT_COLUMNS if c in summary}}


def _roll_out_checkpoint(env, step: int, target: str, config: EvaluationConfig, observer: ObserverConfig,
                         progress: Progress) -> tuple[list[dict], dict[str, np.ndarray]]:
    """The ``rollouts`` episodes of one checkpoint: their rows and end-effector trajectories."""
    factory = _policy_factory(target)
    horizon = env.unwrapped.config.scene.horizon
    rows, trajectories = [], {}
    for i in range(config.rollouts):
        episode = rollout(env, factory, config.seed_base + i, observer, progress)
        progress.advance(horizon - episode.steps)
        rows.append(_row(step, i, episode))
        trajectories[f"step_{step}_rollout_{i}_eef"] = episode.eef.astype(np.float32)
        trajectories[f"step_{step}_rollout_{i}_ideal"] = episode.ideal.astype(np.float32)
    return rows, trajectories


_worker_env = None


def _start_worker(task: dict) -> None:
    global _worker_env
    import torch

    torch.set_num_threads(1)  # the workers share the cores between them
    _worker_env = make_env(TaskConfig.from_dict(task))


def _worker_checkpoint(step: int, target: str, config: EvaluationConfig, observer: ObserverConfig):
    return _roll_out_checkpoint(_worker_env, step, target, config, observer, Silent())


def _evaluate(targets: list[tuple[int, str]], task: TaskConfig, config: EvaluationConfig, observer: ObserverConfig,
              progress: Progress, label: str, staging: Path, jobs: int = 1) -> dict:
    """Roll out each (step, policy) ``rollouts`` times; write rollouts.csv and trajectories.npz.

    With ``jobs`` > 1 the checkpoints are rolled out in that many worker processes. Every
    rollout starts from its own seed in a reset environment, so the results do not depend on
    ``jobs`` (tested); the progress bar then moves once per finished checkpoint.
    """
    horizon = task.scene.horizon
    progress.start(f"evaluate {label}", len(targets) * config.rollouts * horizon, unit="steps")
    results = []
    if jobs <= 1 or len(targets) <= 1:
        env = make_env(task)
        try:
            results = [_roll_out_checkpoint(env, step, target, config, observer, progress) for step, target in targets]
        finally:
            env.close()
    else:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        context = multiprocessing.get_context("spawn")  # no forked copies of torch's or MuJoCo's threads
        with ProcessPoolExecutor(min(jobs, len(targets)), mp_context=context, initializer=_start_worker,
                                 initargs=(task.to_dict(),)) as pool:
            futures = [pool.submit(_worker_checkpoint, step, target, config, observer) for step, target in targets]
            try:
                for future in futures:
                    results.append(future.result())
                    progress.advance(config.rollouts * horizon)
            except BaseException:
                pool.shutdown(cancel_futures=True)
                raise
    rows = [row for checkpoint_rows, _ in results for row in checkpoint_rows]
    trajectories = {name: array for _, arrays in results for name, array in arrays.items()}
    with open(staging / Evaluation.ROLLOUTS, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=ROLLOUT_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    np.savez_compressed(staging / Evaluation.TRAJECTORIES, **trajectories)
    return Evaluation.summarise(rows)


def policy_identity(config: EvaluationConfig, policy_key: str) -> tuple[dict, dict[str, str]]:
    """The config and inputs that name a policy's Evaluation artefact (``rlihf sweep`` plans with them too)."""
    return asdict(config), {"policy": policy_key}


def reference_identity(config: EvaluationConfig, name: str, task: TaskConfig) -> tuple[dict, dict[str, str]]:
    """The config and inputs that name a reference policy's Evaluation artefact."""
    return asdict(config) | {"reference": name, "task": task.to_dict()}, {}


def evaluate_policy(policy: Policy, store: Store, config: EvaluationConfig, progress: Progress | None = None,
                    jobs: int = 1) -> Evaluation:
    """Every checkpoint of a trained policy -> an Evaluation artefact (a cache hit if done before)."""
    progress = progress or Silent()
    config.check()
    task = TaskConfig.from_dict(policy.config["task"])
    observer = ObserverConfig(**migrate_training(policy.config)["observer"])

    def build(staging: Path, work: Path) -> dict:
        targets = [(step, str(path)) for step, path in policy.checkpoints()]
        return _evaluate(targets, task, config, observer, progress, f"policy {policy.key[:12]}", staging, jobs) | {
            "policy": policy.key, "reward": policy.config["reward"], "subject": policy.config.get("subject"),
            "seed": policy.config["seed"], "w_hf": policy.config.get("w_hf"),
        }

    directory, reused = store.produce(Evaluation.kind, Evaluation.schema_version, *policy_identity(config, policy.key), build)
    return Evaluation.load(directory, reused)


def evaluate_reference(name: str, store: Store, config: EvaluationConfig, task: TaskConfig | None = None,
                       progress: Progress | None = None) -> Evaluation:
    """The scripted expert or random actions, evaluated like a policy with one checkpoint at step 0,
    in ``task`` (default: the default task; see :func:`reference_task` for the policies' one)."""
    progress = progress or Silent()
    config.check()
    if name not in REFERENCE_POLICIES:
        raise BadInput(f"--policy {name!r} is neither an artefact key nor one of {', '.join(REFERENCE_POLICIES)}.")
    task = evaluation_task((task or TaskConfig()).to_dict())

    def build(staging: Path, work: Path) -> dict:
        return _evaluate([(0, name)], task, config, ObserverConfig(), progress, name, staging) | {"policy": name, "reward": name}

    directory, reused = store.produce(Evaluation.kind, Evaluation.schema_version, *reference_identity(config, name, task), build)
    return Evaluation.load(directory, reused)
