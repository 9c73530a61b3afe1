"""Training episodes that start part-way along the scripted expert's way (``--expert-starts``).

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
MOST_EXPERT_STEPS = 250
"""The expert places the can in 285-290 steps; handing over by step 250 leaves the policy the
last part of the carry and the placing, and every earlier stage equally often."""


class ExpertStarts(gym.Wrapper):
    """On reset, with probability ``share``, runs the scripted expert for 1..MOST_EXPERT_STEPS steps
    (fewer in a shorter horizon: the policy always gets at least one step).

    Every step's ``info["expert_steps"]`` says how many steps the expert ran at the start
    of the current episode (0: the policy had it from the start pose).
    """

    def __init__(self, env: gym.Env, share: float, seed: int):
        super().__init__(env)
        if not 0.0 <= share <= 1.0:
            raise ValueError(f"the share of expert starts must lie in [0, 1], not {share}")
        self.share = share
        self.expert_steps = 0
        self._paused = False
        self.reseed(seed, 0)

    def reseed(self, seed: int, step: int) -> None:
        """A fresh, seeded stream of draws; a resumed run reseeds at its checkpoint's step."""
        self._rng = np.random.default_rng([EXPERT_START_SEED, seed, step])

    @contextmanager
    def paused(self):
        """Episodes reset inside this block start from the start pose (for the expert demos)."""
        self._paused = True
        try:
            yield
        finally:
            self._paused = False

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self.expert_steps = 0
        if self._paused or self.share == 0.0 or self._rng.random() >= self.share:
            return observation, info | {"expert_steps": 0}
        expert = expert_actions(self.env)
        most = min(MOST_EXPERT_STEPS, self.env.unwrapped.config.scene.horizon - 1)  # the policy gets at least one step
        for _ in range(int(self._rng.integers(1, most + 1)) if most >= 1 else 0):
            observation, _, terminated, truncated, info = self.env.step(expert())
            self.expert_steps += 1
            if terminated or truncated:  # the expert finished early: this episode starts from the start pose
                observation, info = self.env.reset()
                self.expert_steps = 0
                break
        info = {k: v for k, v in info.items() if k != "rewards"}
        return observation, info | {"expert_steps": self.expert_steps}

    def step(self, action):
        observation, reward, terminated, truncated, info = self.env.step(action)
        info["expert_steps"] = self.expert_steps
        return observation, reward, terminated, truncated, info
