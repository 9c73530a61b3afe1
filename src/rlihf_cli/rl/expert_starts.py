"""Where each training episode starts: its own seed, and part-way along the scripted expert's way (``--expert-starts``).

Training episode k of a run with seed s resets the scene from a seed derived from (s, k)
alone, so an episode's start never depends on what happened before it: a run resumed at an
episode boundary meets exactly the episode the uninterrupted run met.

A share of training episodes begins with the scripted expert in control for a random
number of steps, so that the policy takes over above the can, at the grasp, or carrying
it (a reset distribution drawn from demonstrations, as in Nair et al. 2018 and the
"reverse curriculum" line of work). SAC then meets the states after the first subgoal
that its own exploration rarely reaches in 150k steps, with no change to the reward.
The expert's steps are not training steps: SAC never sees them, they do not count toward
``--steps``, the w_hf schedule or the feedback, but they do count toward the episode's
horizon, so the policy has what is left of it. Evaluation always starts from the start pose.
"""

from __future__ import annotations

from contextlib import contextmanager

import gymnasium as gym
import numpy as np

from rlihf_cli.sim.expert import expert_actions

EXPERT_START_SEED = 3_000_000
"""Seeds the draws (whether and where an episode starts) apart from SAC's and the env's."""
TRAINING_EPISODE_SEED = 4_000_000
"""Training episodes' reset seeds derive from it, apart from evaluation (1e6) and demo (2e6) seeds."""
MOST_EXPERT_STEPS = 250
"""The expert places the can in 285-290 steps; handing over by step 250 leaves the policy the
last part of the carry and the placing, and every earlier stage equally often."""


def episode_seed(run_seed: int, episode: int) -> int:
    """The reset seed of training episode ``episode`` (0-based) of a run seeded ``run_seed``."""
    return int(np.random.SeedSequence([TRAINING_EPISODE_SEED, run_seed, episode]).generate_state(1)[0])


class ExpertStarts(gym.Wrapper):
    """Resets training episode k from ``episode_seed(seed, k)``; then, with probability ``share``
    (a draw seeded by that episode's seed), runs the scripted expert for 1..MOST_EXPERT_STEPS
    steps (fewer in a shorter horizon: the policy always gets at least one step).

    The seed a caller passes to ``reset`` is ignored, except while ``paused()`` (the expert
    demos, which bring their own seeds). Every step's ``info["expert_steps"]`` says how many
    steps the expert ran at the start of the current episode (0: the policy had it from the
    start pose). ``episode`` is the index of the next training episode.
    """

    def __init__(self, env: gym.Env, share: float, seed: int):
        super().__init__(env)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"the share of expert starts must lie in [0, 1], not {share}")
        self.share = share
        self.run_seed = seed
        self.episode = 0
        self.expert_steps = 0
        self._paused = False

    @contextmanager
    def paused(self):
        """Episodes reset inside this block start from the start pose (for the expert demos)."""
        self._paused = True
        try:
            yield
        finally:
            self._paused = False

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self.expert_steps = 0
        if self._paused:
            observation, info = self.env.reset(seed=seed, options=options)
            return observation, info | {"expert_steps": 0}
        seed = episode_seed(self.run_seed, self.episode)
        self.episode += 1
        observation, info = self.env.reset(seed=seed, options=options)
        rng = np.random.default_rng([EXPERT_START_SEED, seed])
        if self.share == 0.0 or rng.random() >= self.share:
            return observation, info | {"expert_steps": 0}
        expert = expert_actions(self.env)
        most = min(MOST_EXPERT_STEPS, self.env.unwrapped.config.scene.horizon - 1)  # the policy gets at least one step
        for _ in range(int(rng.integers(1, most + 1)) if most >= 1 else 0):
            observation, _, terminated, truncated, info = self.env.step(expert())
            self.expert_steps += 1
            if terminated or truncated:  # the expert finished early: this episode starts from the start pose
                observation, info = self.env.reset(seed=seed, options=options)
                self.expert_steps = 0
                break
        info = {k: v for k, v in info.items() if k != "rewards"}
        return observation, info | {"expert_steps": self.expert_steps}

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        info["expert_steps"] = self.expert_steps
        return observation, reward, terminated, truncated, info
