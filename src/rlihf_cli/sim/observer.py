"""The simulated observer: the person watching, reduced to their implicit preference.

At every control step it judges the motion that led to the new state and labels it an
error when any of these holds (checked in this order; the first that holds is the reason):

- ``collision``: the arm or gripper touches an obstacle;
- ``clearance``: the gripper or the can it holds is closer than ``margin`` to an obstacle;
- ``off-path``: the end effector is farther than ``path_tolerance`` from the ideal path;
- ``away``: the end effector moved away from the ideal path's next waypoint by more than
  ``away_tolerance``;
- ``stall``: over the last ``stall_window`` judged steps the progress along the ideal path
  grew by less than ``min_advance``. A robot that stands still, creeps, hovers or rocks
  back and forth is not doing the task, and a person watching would not find it correct.

The task needs two pauses: closing the fingers at the grasp point and opening them at the
place point. Steps with the end effector within ``pause_radius`` of either point are never
``stall`` and do not count toward the window, up to ``pause_steps`` such steps per point
and episode; after that, standing there is a stall like anywhere else. The window starts
at the observer's reset, so no step before the ``stall_window``-th counted one is
``stall`` (the robot has not yet had the time to show progress), and neither is the step
that places the can.

The first four rules need only the step's two states (:func:`judge`); the stall rule needs
the episode so far, which :class:`Observer` keeps: reset it at each episode's start. Its
labels are a function of the episode's states alone (no randomness), so the same episode
always gets the same labels. They are the ground truth for the decoder's online accuracy;
the EEG epoch of the judged class is drawn by the training stage.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from rlihf_cli.sim.path import IdealPath
from rlihf_cli.sim.state import TaskState

REASONS = ("collision", "clearance", "off-path", "away", "stall")


@dataclass(frozen=True)
class ObserverConfig:
    margin: float = 0.05
    """Clearance below which a step is an error (metres)."""
    path_tolerance: float = 0.05
    """Distance from the ideal path beyond which a step is an error (metres)."""
    away_tolerance: float = 0.002
    """Retreat from the next waypoint beyond which a step is an error (metres per step)."""
    stall_window: int = 20
    """Judged steps over which progress along the ideal path is measured (steps; 1 s at 20 Hz)."""
    min_advance: float | None = 0.02
    """Progress along the ideal path below which the window is a stall (metres per window; None: no stall rule)."""
    pause_radius: float = 0.02
    """Distance from the grasp or place point within which the robot may pause (metres)."""
    pause_steps: int = 100
    """Steps the robot may spend within pause_radius of each of the two points per episode (steps)."""


@dataclass(frozen=True)
class Judgement:
    error: bool
    reason: str | None
    """Which rule made it an error (one of REASONS), None for a correct step."""


def judge(previous: TaskState, state: TaskState, config: ObserverConfig = ObserverConfig()) -> Judgement:
    """The rules that read only the step's two states (all but ``stall``): error or correct
    for the motion from ``previous`` to ``state``."""
    if state.in_contact:
        return Judgement(True, "collision")
    if float(np.min(state.clearances)) < config.margin:
        return Judgement(True, "clearance")
    if state.deviation > config.path_tolerance:
        return Judgement(True, "off-path")
    target = previous.next_waypoint
    retreat = float(np.linalg.norm(state.eef - target) - np.linalg.norm(previous.eef - target))
    if retreat > config.away_tolerance:
        return Judgement(True, "away")
    return Judgement(False, None)


class Observer:
    """All five rules over one episode at a time: ``reset`` at its start, then ``judge`` each step."""

    def __init__(self, config: ObserverConfig = ObserverConfig()):
        if config.stall_window < 1 or config.pause_steps < 0 or config.pause_radius < 0:
            raise ValueError("the observer's stall_window must be at least 1, pause_steps and pause_radius at least 0")
        if config.min_advance is not None and config.min_advance < 0:
            raise ValueError(f"the observer's min_advance must be at least 0 metres or None, not {config.min_advance}")
        self.config = config
        self._previous: TaskState | None = None

    def reset(self, path: IdealPath, state: TaskState) -> None:
        """Start watching an episode along ``path`` from ``state`` (its first state, or the one
        at which the policy takes over)."""
        self._previous = state
        self._pause_points = np.array([path.waypoints[path.grasp_index], path.waypoints[-1]], dtype=float)
        self._paused = np.zeros(len(self._pause_points), dtype=int)
        self._progress = deque([state.progress], maxlen=self.config.stall_window + 1)
        """Progress at the counted steps (those not in an allowed pause), the latest last."""

    def judge(self, state: TaskState) -> Judgement:
        """Error or correct for the motion from the previous state to ``state``."""
        if self._previous is None:
            raise RuntimeError("Observer.reset must be called at the episode's start before judge")
        judgement = judge(self._previous, state, self.config)
        self._previous = state
        stalled = self._stalled(state)
        if judgement.error or not stalled:
            return judgement
        return Judgement(True, "stall")

    def _stalled(self, state: TaskState) -> bool:
        """Move the stall window on by ``state`` and say whether it shows too little progress."""
        config = self.config
        near = np.linalg.norm(self._pause_points - state.eef, axis=1) <= config.pause_radius
        allowed = near & (self._paused < config.pause_steps)
        self._paused += near
        if allowed.any():
            return False
        self._progress.append(state.progress)
        if config.min_advance is None or state.success or len(self._progress) <= config.stall_window:
            return False
        return self._progress[-1] - self._progress[0] < config.min_advance
