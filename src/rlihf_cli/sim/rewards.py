"""The three task rewards, as functions of the measured task state.

Notation (per control step t): ``success`` = the can rests in the goal (the episode then
ends), ``contact`` = the arm or gripper touches an obstacle, ``e`` = end-effector
position, ``c`` = can position, ``d`` = distance from ``e`` to the active part of the
ideal path, ``a = exp(-(d / sigma)^2)`` its alignment, ``L``, ``L_reach``, ``L_carry`` the
lengths of the whole ideal path and of its reach and carry parts, ``s`` the progress
along it (the carry part counts only while the can is grasped), ``phi = s / L``.

- **sparse**: ``r = B * success - C * contact``.
- **dense** (training): ``r = sparse + h`` with the staged shaping
  ``h = 0.3 * R(|e - c|) * (0.5 + 0.5 a)`` before the grasp, with the reach term
  ``R(d) = mean over k in (2, 10) of (1 - tanh(k d))``, and
  ``h = 0.4 + 0.6 * ((s - L_reach) / L_carry) * (0.5 + 0.5 a)`` while grasping, so
  ``0 <= h <= 1``: reach the can, grasp it, carry it along the path, lower it onto the goal.
  Its slow half (k = 2, still 0.17 at 60 cm) pays for moving toward the can from anywhere in
  the workspace; its steep half (k = 10, robosuite's Lift) pays for the last centimetres,
  where the grasp is.
  ``B`` exceeds what hovering just short of the goal could earn (``1 / (1 - gamma)`` = 100
  for SB3's gamma 0.99), so finishing pays more than lingering.
- **unified** (evaluation only, the same for agents trained under any reward):
  ``u = U_s * success - U_c * contact + U_p * (phi_t - phi_{t-1}) * a_t``: success,
  collisions, and progress made while on the ideal path. Moving along the path from start
  to place earns about ``U_p``; progress far from the path earns nothing.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rlihf_cli.sim.env import TaskState
    from rlihf_cli.sim.path import IdealPath

REWARD_MODES = ("sparse", "dense", "unified")
DENSE_ONLY_FIELDS = ("reach_scales",)
"""RewardConfig fields that only the dense shaping reads: they do not name sparse or RLIHF runs."""


@dataclass(frozen=True)
class RewardConfig:
    success_bonus: float = 200.0
    """B: paid once, on the step the can comes to rest in the goal."""
    collision_penalty: float = 0.25
    """C: per step in which the arm or gripper touches an obstacle (at 1, SAC learned to flee to
    where nothing pays or costs anything and stayed there: dense earned ~0.001 per step at 20k)."""
    reach_scales: tuple[float, ...] = (2.0, 10.0)
    """k: the reach term is the mean of ``1 - tanh(k d)`` over these. With (2,) alone, dense SAC's
    deterministic policy hovered 7-9 cm from the can at 80k steps (earning 0.25 of the 0.3 per
    step the reach stage pays) and made its first grasps in training only after 100k steps;
    the steep k = 10 (robosuite Lift's) pays for closing in. Neither setting has yet produced a
    success by 150k steps: the grasps do not hold through the lift."""
    path_sigma: float = 0.05
    """sigma: distance from the ideal path at which alignment has fallen to 1/e (metres)."""
    unified_success: float = 10.0
    """U_s."""
    unified_collision: float = 0.1
    """U_c."""
    unified_progress: float = 10.0
    """U_p."""


def alignment(state: TaskState, config: RewardConfig) -> float:
    return float(np.exp(-((state.deviation / config.path_sigma) ** 2)))


def sparse_reward(state: TaskState, config: RewardConfig) -> float:
    return config.success_bonus * state.success - config.collision_penalty * state.in_contact


def shaping(state: TaskState, path: IdealPath, config: RewardConfig) -> float:
    """The dense reward's staged term h in [0, 1]."""
    on_path = 0.5 + 0.5 * alignment(state, config)
    if not state.grasped:
        distance = float(np.linalg.norm(state.eef - state.can))
        reach = float(np.mean([1.0 - np.tanh(k * distance) for k in config.reach_scales]))
        return float(0.3 * reach * on_path)
    carried = path.length - path.reach_length
    fraction = np.clip((state.progress - path.reach_length) / carried, 0.0, 1.0) if carried > 0 else 1.0
    return float(0.4 + 0.6 * fraction * on_path)


def dense_reward(state: TaskState, path: IdealPath, config: RewardConfig) -> float:
    return sparse_reward(state, config) + shaping(state, path, config)


def unified_reward(previous: TaskState, state: TaskState, path: IdealPath, config: RewardConfig) -> float:
    advance = (state.progress - previous.progress) / path.length if path.length > 0 else 0.0
    return (
        config.unified_success * state.success
        - config.unified_collision * state.in_contact
        + config.unified_progress * advance * alignment(state, config)
    )


def task_rewards(previous: TaskState, state: TaskState, path: IdealPath, config: RewardConfig) -> dict[str, float]:
    """All three rewards of one step, so that training and evaluation can read the one they need."""
    return {
        "sparse": float(sparse_reward(state, config)),
        "dense": float(dense_reward(state, path, config)),
        "unified": float(unified_reward(previous, state, path, config)),
    }
