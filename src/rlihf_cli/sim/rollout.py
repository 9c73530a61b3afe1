"""Roll a policy out in the task and score the episode with the thesis's metrics.

A policy here is anything that maps (observation, env) to an action: the scripted expert,
uniform random actions, or (in the evaluation stage) a trained SAC policy.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import gymnasium as gym
import numpy as np

from rlihf_cli.progress import Progress, Silent
from rlihf_cli.sim import metrics
from rlihf_cli.sim.env import ClutteredPickPlaceEnv, TaskConfig, make_env
from rlihf_cli.sim.expert import ScriptedExpert
from rlihf_cli.sim.observer import Observer, ObserverConfig

Policy = Callable[[np.ndarray], np.ndarray]
PolicyFactory = Callable[[ClutteredPickPlaceEnv, int], Policy]
"""Makes the policy for one episode, given the (reset) environment and the episode's seed."""


@dataclass
class Episode:
    seed: int
    eef: np.ndarray
    """End-effector positions ``[steps + 1, 3]``, the start included."""
    ideal: np.ndarray
    """The ideal path's waypoints ``[k, 3]``."""
    contacts: np.ndarray
    clearances: np.ndarray
    rewards: dict[str, np.ndarray]
    errors: np.ndarray
    """The observer's label per step (True = error)."""
    success: bool

    @property
    def steps(self) -> int:
        return len(self.errors)

    def summary(self) -> dict:
        return {
            "seed": self.seed,
            "steps": self.steps,
            "success": self.success,
            "path_efficiency": metrics.path_efficiency(self.eef, self.ideal),
            "path_deviation": metrics.path_deviation(self.eef, self.ideal),
            "collisions": metrics.collision_steps(self.contacts),
            "min_clearance": metrics.minimum_clearance(self.clearances),
            "error_fraction": float(self.errors.mean()) if self.steps else 0.0,
            **{f"return_{mode}": float(values.sum()) for mode, values in self.rewards.items()},
        }


def expert_policy(env: ClutteredPickPlaceEnv, seed: int) -> Policy:
    expert = ScriptedExpert(env.path, env.action_space.shape[0])
    return lambda observation: expert.act(env.state.eef)


def random_policy(env: ClutteredPickPlaceEnv, seed: int) -> Policy:
    space = gym.spaces.Box(env.action_space.low, env.action_space.high, dtype=np.float32, seed=seed)
    return lambda observation: space.sample()


POLICIES: dict[str, PolicyFactory] = {"expert": expert_policy, "random": random_policy}


def rollout(
    env: gym.Env,
    make_policy: PolicyFactory,
    seed: int,
    observer: ObserverConfig = ObserverConfig(),
    progress: Progress = Silent(),
) -> Episode:
    """One episode from ``env.reset(seed=seed)`` until success or the time limit (progress in steps)."""
    observation, _ = env.reset(seed=seed)
    task: ClutteredPickPlaceEnv = env.unwrapped
    policy = make_policy(task, seed)
    watcher = Observer(observer)
    watcher.reset(task.path, task.state)
    eef, contacts, clearances, errors = [task.state.eef], [], [], []
    rewards: dict[str, list[float]] = {}
    done = False
    while not done:
        observation, _, terminated, truncated, info = env.step(policy(observation))
        done = terminated or truncated
        state = task.state
        eef.append(state.eef)
        contacts.append(state.in_contact)
        clearances.append(state.clearances)
        errors.append(watcher.judge(state).error)
        for mode, value in info["rewards"].items():
            rewards.setdefault(mode, []).append(value)
        progress.advance()
    return Episode(
        seed=seed,
        eef=np.array(eef),
        ideal=task.path.waypoints.copy(),
        contacts=np.array(contacts, dtype=bool),
        clearances=np.array(clearances),
        rewards={mode: np.array(values) for mode, values in rewards.items()},
        errors=np.array(errors, dtype=bool),
        success=bool(task.state.success),
    )


def roll_out_policy(
    policy: str,
    seeds: list[int],
    config: TaskConfig | None = None,
    observer: ObserverConfig = ObserverConfig(),
    progress: Progress = Silent(),
) -> list[Episode]:
    """Episodes of a named reference policy (``expert`` or ``random``), one per seed."""
    if policy not in POLICIES:
        raise ValueError(f"policy must be one of {', '.join(POLICIES)}, not {policy!r}")
    config = config or TaskConfig()
    horizon = config.scene.horizon
    env = make_env(config)
    try:
        progress.start(f"{policy} rollouts", total=len(seeds) * horizon, unit="steps")
        episodes = []
        for seed in seeds:
            episode = rollout(env, POLICIES[policy], seed, observer, progress)
            progress.advance(horizon - episode.steps)  # an episode that succeeds early frees its remaining steps
            episodes.append(episode)
        return episodes
    finally:
        env.close()
