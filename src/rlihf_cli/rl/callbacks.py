"""The hooks of a training run into SB3's loop, one callback per concern (combined in a ``CallbackList``).

SB3 calls ``_on_step`` after each environment step, before it stores that step's transition
and before the gradient update; ``_on_rollout_start`` comes before the next step, once both
are done. So the episode log and the feedback tally read each step in ``_on_step``, and the
checkpoints are written in ``_on_rollout_start``, where the replay buffer, the weights and
every RNG are exactly what the next step will start from.
"""

from __future__ import annotations

from typing import Callable, Protocol

from stable_baselines3.common.callbacks import BaseCallback

from rlihf_cli.faults import crash_point
from rlihf_cli.progress import Progress
from rlihf_cli.rl.episode_log import episode_row
from rlihf_cli.rl.feedback import FeedbackTally


class CheckpointedRun(Protocol):
    """What :class:`Checkpoints` needs of a training run (``rl.train.Run``)."""

    next_checkpoint: int

    @property
    def eval_every(self) -> int: ...

    def snapshot(self, model, step: int) -> None: ...

    def checkpoint(self, model) -> None: ...


class EpisodeLog(BaseCallback):
    """Appends one row to ``rows`` per finished episode and describes it on the progress line."""

    def __init__(self, rows: list[dict], progress: Progress, label: str):
        super().__init__()
        self.rows, self.progress, self.label = rows, progress, label
        self.steps: list[dict] = []

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        self.steps.append({"reward": info["feedback"]["reward"], "info": info, "feedback": info["feedback"]})
        if self.locals["dones"][0]:
            row = episode_row(len(self.rows) + 1, self.num_timesteps, self.steps)
            self.rows.append(row)
            self.steps = []
            outcome = "success" if row["success"] else "no success"
            held = f", grasped {row['grasp_steps']} steps, lifted {100 * row['max_can_lift']:.0f} cm" if row["grasp_steps"] else ""
            start = f" (after {row['expert_steps']} expert steps)" if row["expert_steps"] else ""
            self.progress.describe(f"{self.label} ep {row['episode']}{start}: {row['return']:.1f}, {outcome}{held}")
        return True


class TallyFeedback(BaseCallback):
    """Counts the decoder's online judgements against the observer's labels (RLIHF)."""

    def __init__(self, tally: FeedbackTally):
        super().__init__()
        self.tally = tally

    def _on_step(self) -> bool:
        feedback = self.locals["infos"][0]["feedback"]
        if "p_error" in feedback:
            self.tally.add(feedback["error"], feedback["p_error"])
        return True


class ShowProgress(BaseCallback):
    """Advances the progress bar; ``on_step(step)`` is a hook for callers (tests interrupt through it)."""

    def __init__(self, progress: Progress, on_step: Callable[[int], None] | None = None):
        super().__init__()
        self.progress, self.hook = progress, on_step

    def _on_step(self) -> bool:
        self.progress.advance()
        crash_point("train:step")
        if self.hook is not None:
            self.hook(self.num_timesteps)
        return True


class Checkpoints(BaseCallback):
    """A policy snapshot at every ``eval_every`` mark (what ``rlihf evaluate`` rolls out), and a resume
    checkpoint at the first episode boundary at or after each mark."""

    def __init__(self, run: CheckpointedRun):
        super().__init__()
        self.run = run
        self.at_episode_boundary = True  # training starts (or resumes) with an episode

    def _on_rollout_start(self) -> None:
        step, every = self.num_timesteps, self.run.eval_every
        if step and step % every == 0:
            self.run.snapshot(self.model, step)
        if step >= self.run.next_checkpoint and self.at_episode_boundary:
            self.run.checkpoint(self.model)

    def _on_step(self) -> bool:
        self.at_episode_boundary = bool(self.locals["dones"][0])
        return True
