"""The simulated observer: the person watching, reduced to their implicit preference.

At every control step it judges the motion that led from the previous state to the new
one and labels it an error when any of these holds (checked in this order; the first
that holds is the reason):

- ``collision``: the arm or gripper touches an obstacle;
- ``clearance``: the gripper or the can it holds is closer than ``margin`` to an obstacle;
- ``off-path``: the end effector is farther than ``path_tolerance`` from the ideal path;
- ``away``: the end effector moved away from the ideal path's next waypoint by more than
  ``away_tolerance``.

Otherwise the step is correct. The label depends only on the two states, so the same
motion always gets the same judgement. It is the ground truth for the decoder's online
accuracy; the EEG epoch of the judged class is drawn by the training stage.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rlihf_cli.sim.env import TaskState

REASONS = ("collision", "clearance", "off-path", "away")


@dataclass(frozen=True)
class ObserverConfig:
    margin: float = 0.05
    """Clearance below which a step is an error (metres)."""
    path_tolerance: float = 0.05
    """Distance from the ideal path beyond which a step is an error (metres)."""
    away_tolerance: float = 0.002
    """Retreat from the next waypoint beyond which a step is an error (metres per step)."""


@dataclass(frozen=True)
class Judgement:
    error: bool
    reason: str | None
    """Which rule made it an error (one of REASONS), None for a correct step."""


def judge(previous: TaskState, state: TaskState, config: ObserverConfig = ObserverConfig()) -> Judgement:
    """Error or correct for the motion from ``previous`` to ``state``."""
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
