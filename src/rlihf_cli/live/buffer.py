"""A replay buffer whose transitions wait for their reward before SAC may sample them.

A live reward arrives seconds after its control steps (the ErrP window, then decoding),
while SAC stores each transition right after its step. So each transition goes into the
buffer at once with the environment's part of its reward, and is marked pending under the
feedback event that will judge it; :meth:`PendingReplayBuffer.settle` adds the decoded
feedback ``w_hf * (1 - p_error)`` to each of the event's transitions when it arrives.
``sample`` draws only from settled transitions: events settle in the order they happened,
so the pending ones are always the newest, at the end of the buffer.
"""

from __future__ import annotations

from collections import deque

import numpy as np
from stable_baselines3.common.buffers import ReplayBuffer


class PendingReplayBuffer(ReplayBuffer):
    def __init__(self, *args, **kwargs):
        super().__init__(*args, **kwargs)
        self.pending: deque[tuple[int, int, float, float]] = deque()
        """(position, event, environment reward, w_hf) of each unsettled transition, oldest first."""

    def add(self, obs, next_obs, action, reward, done, infos) -> None:
        feedback = infos[0].get("feedback", {})
        position = self.pos
        super().add(obs, next_obs, action, reward, done, infos)
        if feedback.get("pending"):
            self.pending.append((position, int(feedback["event"]), float(feedback["env_reward"]), float(feedback["w_hf"])))

    def stored(self, event: int) -> int:
        """How many transitions of ``event`` wait in the buffer."""
        return sum(1 for _, e, _, _ in self.pending if e == event)

    def settle(self, event: int, p_error: float) -> list[float]:
        """Give ``event``'s transitions their reward; returns those rewards."""
        if self.pending and self.pending[0][1] < event:
            raise RuntimeError(f"feedback event {event} settled before event {self.pending[0][1]}")
        rewards = []
        while self.pending and self.pending[0][1] == event:
            position, _, env_reward, w_hf = self.pending.popleft()
            reward = env_reward + w_hf * (1.0 - p_error)
            self.rewards[position] = reward
            rewards.append(reward)
        return rewards

    @property
    def settled(self) -> int:
        return (self.buffer_size if self.full else self.pos) - len(self.pending)

    def sample(self, batch_size: int, env=None):
        """Like SB3's ``ReplayBuffer.sample``, over the settled transitions only."""
        ready = self.settled
        if ready < 1:
            raise RuntimeError("no transition has its reward yet; wait for the first feedback event before training")
        oldest = self.pos if self.full else 0
        batch_inds = (oldest + np.random.randint(0, ready, size=batch_size)) % self.buffer_size
        return self._get_samples(batch_inds, env=env)
