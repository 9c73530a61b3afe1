"""The live training reward: the robot at the real control rate, one feedback event per interval.

A live ErrP cannot follow every 50 ms control step, so the motion is judged in intervals of
``steps_per_event`` control steps (``--feedback-interval`` seconds); an episode's end closes
the interval early. Each step still gets the observer's own label (the episode log's error
share), and the interval's label is error when at least half of its steps are errors. At the
end of the interval the trainer pushes the event's marker; the decoded ``p_error`` of the
EEG after it is spread over the interval's steps by giving every one of them the same
feedback, ``r = r_sparse + w_hf(t) * (1 - p_error)``, the per-step scale of the replay modes.
Until it arrives a step carries ``r_sparse`` and is marked pending (``live/buffer.py``).
"""

from __future__ import annotations

import time

import gymnasium as gym

from rlihf_cli.sim.observer import Observer, ObserverConfig


class RealTime(gym.Wrapper):
    """Steps no faster than ``hz``: the person watching sees the robot move at its real rate.

    A step that comes late (a slow gradient step, a paused stream) starts the schedule
    afresh instead of rushing the following steps."""

    def __init__(self, env: gym.Env, hz: float):
        super().__init__(env)
        self.period = 1.0 / hz
        self._next: float | None = None
        self.late_steps = 0

    def reset(self, **kwargs):
        self._next = None
        return self.env.reset(**kwargs)

    def step(self, action):
        now = time.monotonic()
        if self._next is not None:
            if now < self._next:
                time.sleep(self._next - now)
            elif now > self._next + self.period:
                self.late_steps += 1
        self._next = max(time.monotonic(), self._next or 0.0) + self.period
        return self.env.step(action)


class LiveReward(gym.Wrapper):
    """Replaces the step reward by ``r_sparse`` and marks the step pending under its feedback event."""

    def __init__(self, env: gym.Env, observer: ObserverConfig, feedback, schedule, steps_per_event: int):
        super().__init__(env)
        if steps_per_event < 1:
            raise ValueError("a feedback event needs at least one control step")
        self.observer = Observer(observer)
        self.live, self.schedule, self.steps_per_event = feedback, schedule, steps_per_event
        self.sampler = self.feedback = None  # no replay: the EEG (and, for a simulated subject, its epoch draws) is live
        self.steps = 0
        """Training steps taken through this wrapper (the w_hf schedule's clock)."""
        self.next_event = 0
        self._interval: list[bool] = []

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        task = self.env.unwrapped
        self.observer.reset(task.path, task.state)
        self._interval = []
        return observation, info

    def step(self, action):
        observation, _, terminated, truncated, info = self.env.step(action)
        judgement = self.observer.judge(self.env.unwrapped.state)
        self._interval.append(judgement.error)
        reward = float(info["rewards"]["sparse"])
        record = {"error": judgement.error, "reason": judgement.reason, "event": self.next_event, "w_hf": self.schedule(self.steps),
                  "pending": True, "env_reward": reward, "reward": reward}
        if len(self._interval) == self.steps_per_event or terminated or truncated:
            label = 2 * sum(self._interval) >= len(self._interval)
            self.live.push(self.next_event, self.steps, len(self._interval), label)
            record["event_label"] = int(label)
            self.next_event += 1
            self._interval = []
        self.steps += 1
        info["feedback"] = record
        return observation, reward, terminated, truncated, info
