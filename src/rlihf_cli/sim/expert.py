"""A scripted expert that follows the ideal path with the operational-space controller.

It proves the task solvable and is the yardstick for the metrics. It chases a point a
few centimetres ahead of its own projection onto the active part of the path (pure
pursuit), closes the gripper at the grasp point, carries the can along the carry part and
opens the gripper at the place point. On the way to the can it leaves the gripper at its
half-open rest position: Jaco's fingers are force-limited and slow, and from the rest
position they close on the can within a few steps (from fully open it takes about 80).
"""

from __future__ import annotations

from typing import Callable

import numpy as np

from rlihf_cli.sim.metrics import project_onto_polyline
from rlihf_cli.sim.path import IdealPath

OPEN, HOLD, CLOSE = -1.0, 0.0, 1.0
"""Gripper commands: robosuite's -1 opens, +1 closes, 0 keeps the fingers where they are."""


def _segment_index(polyline: np.ndarray, arclength: float) -> int:
    cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(polyline, axis=0), axis=1))])
    return int(np.clip(np.searchsorted(cumulative, arclength, side="right") - 1, 0, len(polyline) - 2))


def point_at(polyline: np.ndarray, arclength: float) -> np.ndarray:
    """The point at a given arc length along a polyline (clamped to its ends)."""
    steps = np.linalg.norm(np.diff(polyline, axis=0), axis=1)
    arclength = float(np.clip(arclength, 0.0, steps.sum()))
    i = _segment_index(polyline, arclength)
    t = (arclength - steps[:i].sum()) / steps[i] if steps[i] > 0 else 0.0
    return polyline[i] + t * (polyline[i + 1] - polyline[i])


class ScriptedExpert:
    """Pure pursuit along the ideal path; ``act`` maps the end-effector position to an action."""

    def __init__(
        self,
        path: IdealPath,
        action_dim: int,
        max_delta: float = 0.05,
        lookahead: float = 0.04,
        speed: float = 0.5,
        vertical_speed: float = 0.2,
        reach_tolerance: float = 0.008,
        close_steps: int = 40,
    ):
        self.path = path
        self.action_dim = action_dim
        self.max_delta = max_delta  # controller metres per unit action (robosuite OSC output_max)
        self.lookahead = lookahead
        self.speed = speed  # largest action magnitude used for motion
        self.vertical_speed = vertical_speed  # ... on vertical segments: the descents and the lift
        self.reach_tolerance = reach_tolerance
        self.close_steps = close_steps
        self.phase = "reach"
        self._closing = 0

    def _pursue(self, eef: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, bool]:
        _, along = project_onto_polyline(eef[None], polyline)
        target = point_at(polyline, float(along[0]) + self.lookahead)
        arrived = float(np.linalg.norm(polyline[-1] - eef)) < self.reach_tolerance
        segment = np.diff(polyline, axis=0)[_segment_index(polyline, float(along[0]))]
        vertical = abs(segment[2]) > np.linalg.norm(segment[:2])
        limit = self.vertical_speed if vertical else self.speed
        return np.clip((target - eef) / self.max_delta, -limit, limit), arrived

    def act(self, eef: np.ndarray) -> np.ndarray:
        eef = np.asarray(eef, dtype=float)
        move, grip = np.zeros(3), HOLD
        if self.phase == "reach":
            move, arrived = self._pursue(eef, self.path.reach)
            if arrived:
                self.phase = "close"
        elif self.phase == "close":
            move, _ = self._pursue(eef, self.path.reach[-2:])
            grip = CLOSE
            self._closing += 1
            if self._closing >= self.close_steps:
                self.phase = "carry"
        elif self.phase == "carry":
            move, arrived = self._pursue(eef, self.path.carry)
            grip = CLOSE
            if arrived:
                self.phase = "release"
        else:
            grip = OPEN
        action = np.zeros(self.action_dim)
        action[:3] = move
        action[-1] = grip
        return action


def expert_actions(env) -> Callable[[], np.ndarray]:
    """The scripted expert for the episode ``env`` has just begun: each call gives its action for
    the current state, inside the action space and float32, as SAC's own actions are."""
    task = env.unwrapped
    expert = ScriptedExpert(task.path, env.action_space.shape[0])
    low, high = env.action_space.low, env.action_space.high
    return lambda: np.clip(expert.act(task.state.eef), low, high).astype(np.float32)
