"""The training reward as a gymnasium wrapper: sparse, dense, or RLIHF.

``rlihf``: ``r = r_env + w_hf(t) * (1 - p_error)`` with ``r_env`` the sparse reward and
``p_error`` the decoder's output for the EEG epoch the observer's label selected. Every
mode also records the observer's label, so that the share of steps a person would have
found wrong can be compared across conditions. The wrapper sits outside SB3: SAC sees an
ordinary environment.
"""

from __future__ import annotations

import gymnasium as gym

from rlihf_cli.rl.feedback import EpochSampler, WeightSchedule
from rlihf_cli.sim.observer import Observer, ObserverConfig

TRAINING_REWARDS = ("sparse", "dense", "rlihf")


class TrainingReward(gym.Wrapper):
    """Replaces the step reward by the training reward of ``mode`` and adds ``info["feedback"]``."""

    def __init__(
        self,
        env: gym.Env,
        mode: str,
        observer: ObserverConfig = ObserverConfig(),
        sampler: EpochSampler | None = None,
        feedback=None,
        schedule: WeightSchedule | None = None,
    ):
        super().__init__(env)
        if mode not in TRAINING_REWARDS:
            raise ValueError(f"reward must be one of {', '.join(TRAINING_REWARDS)}, not {mode!r}")
        if mode == "rlihf" and (sampler is None or feedback is None or schedule is None):
            raise ValueError("the rlihf reward needs an epoch sampler, a feedback channel and a w_hf schedule")
        self.mode = mode
        self.observer = Observer(observer)
        self.sampler = sampler
        self.feedback = feedback
        self.schedule = schedule
        self.steps = 0
        """Training steps taken through this wrapper (the w_hf schedule's clock)."""

    def reset(self, **kwargs):
        """The observer starts watching where the policy starts (after any expert start)."""
        observation, info = self.env.reset(**kwargs)
        task = self.env.unwrapped
        self.observer.reset(task.path, task.state)
        return observation, info

    def step(self, action):
        observation, _, terminated, truncated, info = self.env.step(action)
        judgement = self.observer.judge(self.env.unwrapped.state)
        record = {"error": judgement.error, "reason": judgement.reason}
        if self.mode == "rlihf":
            epoch = self.sampler.draw(judgement.error)
            p_error = self.feedback.p_error(epoch)
            w_hf = self.schedule(self.steps)
            reward = info["rewards"]["sparse"] + w_hf * (1.0 - p_error)
            record |= {"epoch": epoch, "p_error": p_error, "w_hf": w_hf}
        else:
            reward = info["rewards"][self.mode]
        self.steps += 1
        info["feedback"] = record | {"reward": float(reward)}
        return observation, float(reward), terminated, truncated, info
