"""SAC's settings as a run records them, and what older records leave out."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class SACSettings:
    """stable-baselines3 SAC hyperparameters; the defaults are SB3's own."""

    learning_rate: float = 3e-4
    """Adam learning rate of actor, critics and entropy coefficient."""
    buffer_size: int | None = None
    """Replay buffer capacity in transitions; None = the run's steps (SB3's 1e6 never fills in a shorter run)."""
    batch_size: int = 256
    """Transitions per gradient step."""
    tau: float = 0.005
    """Polyak coefficient of the target critics."""
    gamma: float = 0.99
    """Discount factor."""
    learning_starts: int = 100
    """Steps of random actions before learning starts."""
    train_freq: int = 1
    """Environment steps between gradient phases."""
    gradient_steps: int = 1
    """Gradient steps per phase."""
    ent_coef: str = "auto"
    """Entropy coefficient: 'auto' (learned, SB3's default), 'auto_0.1' (learned from 0.1) or a number."""
    net_arch: tuple[int, ...] = (256, 256)
    """Hidden layers of actor and critics."""
    demos: int = 0
    """Scripted-expert episodes put into the replay buffer before learning (rl/demos.py); 0: SAC alone."""
    expert_starts: float = 0.0
    """Share of training episodes that start part-way along the scripted expert's way (rl/expert_starts.py); 0: none."""

    def sb3_kwargs(self, transitions: int) -> dict:
        """SAC's keyword arguments; ``transitions``: what the whole run puts into the buffer."""
        ent = self.ent_coef if self.ent_coef.startswith("auto") else float(self.ent_coef)
        return {
            "learning_rate": self.learning_rate,
            "buffer_size": self.buffer_size or transitions,
            "batch_size": self.batch_size,
            "tau": self.tau,
            "gamma": self.gamma,
            "learning_starts": self.learning_starts,
            "train_freq": self.train_freq,
            "gradient_steps": self.gradient_steps,
            "ent_coef": ent,
            "policy_kwargs": {"net_arch": list(self.net_arch)},
        }

