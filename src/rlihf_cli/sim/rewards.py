"""The three task rewards, as functions of the measured task state.

Notation (per control step t): ``success`` = the can rests in the goal (the episode then
ends), ``contact`` = the arm or gripper touches an obstacle, ``e`` = end-effector
position, ``c`` = can position, ``d`` = distance from ``e`` to the active part of the
ideal path, ``a = exp(-(d / sigma)^2)`` its alignment, ``L``, ``L_reach``, ``L_carry`` the
lengths of the whole ideal path and of its reach and carry parts, ``s`` the progress
along it (the carry part counts only while the can is grasped), ``phi = s / L``.

- **sparse**: ``r = B * success - C * contact``.
- **dense** (training): ``r = sparse + h`` with the staged shaping
  ``h = W_r * R(|e - c|) * K(|e_xy - c_xy|) * (0.5 + 0.5 a)`` before the can is held, with
  the reach term ``R(d) = mean over k in (2, 10) of (1 - tanh(k d))``, the centring term
  ``K(x) = 0.5 + 0.5 * (1 - tanh(50 x))``, and
  ``h = W_g + (1 - W_g) * F(s) * (0.5 + 0.5 a)`` while it is held, so
  ``0 <= h <= 1``: reach the can, grasp it, lift it, carry it along the path, lower it onto
  the goal. The reach term's slow half (k = 2, still 0.17 at 60 cm) pays for moving toward
  the can from anywhere in the workspace; its steep half (k = 10, robosuite's Lift) pays for
  the last centimetres, where the grasp is. The centring term pays for coming down over the
  can's axis: 1-2 cm off it, Jaco's half-open fingers land on the can's rim. ``F`` is the
  carry progress in [0, 1]: the lift (the carry part's first, vertical segment) earns the
  share ``lift_share`` of it, the rest of the carry part the remainder, each in proportion
  to arc length. The can counts as held
  when the grasp check finds both finger groups on it and the gripper's centre is within
  ``grasp_distance`` of the can's centre, so touching its rim does not pay as a grasp.
  ``B`` exceeds what hovering just short of the goal could earn (``1 / (1 - gamma)`` = 100
  for SB3's gamma 0.99), so finishing pays more than lingering.
- **unified** (evaluation only, the same for agents trained under any reward):
  ``u = U_s * success - U_c * contact + U_p * (phi_t - phi_{t-1}) * a_t``: success,
  collisions, and progress made while on the ideal path. Moving along the path from start
  to place earns about ``U_p``; progress far from the path earns nothing.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from rlihf_cli.sim.path import IdealPath
from rlihf_cli.sim.state import TaskState

REWARD_MODES = ("sparse", "dense", "unified")
_SHAPING_VALUES = {
    # name: (is the number valid, may it be None, what the error message says is allowed)
    "reach_scales": (lambda k: k > 0, False, "positive numbers separated by commas"),
    "reach_weight": (lambda v: 0 <= v <= 1, False, "a number in [0, 1]"),
    "centring_scale": (lambda v: v > 0, True, "a positive number or none"),
    "grasp_weight": (lambda v: 0 <= v <= 1, False, "a number in [0, 1]"),
    "lift_share": (lambda v: 0 <= v <= 1, True, "a number in [0, 1] or none"),
    "grasp_distance": (lambda v: v > 0, True, "a positive distance in metres or none"),
}
"""The RewardConfig fields that only the dense shaping reads, and how ``--shaping`` reads each."""
DENSE_ONLY_FIELDS = tuple(_SHAPING_VALUES)
"""They do not name sparse or RLIHF runs."""


def without_shaping(rewards: dict) -> dict:
    """A recorded reward config less the dense-only fields: what sparse and RLIHF runs read."""
    return {k: v for k, v in rewards.items() if k not in DENSE_ONLY_FIELDS}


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
    the steep k = 10 (robosuite Lift's) pays for closing in. No dense setting has yet produced a
    success by 150k steps (see lift_share, grasp_distance and centring_scale)."""
    reach_weight: float = 0.3
    """W_r: what the reach stage pays at most per step."""
    centring_scale: float | None = 50.0
    """k in the centring term ``K(x) = 0.5 + 0.5 (1 - tanh(k x))`` of the horizontal offset x from
    the can's axis (1/metres); None: no centring term. Without it, dense SAC's policy came down
    5 cm above the can, 0.6-2 cm off its axis, from 40k to 80k steps: the fingers stood on the
    rim, and centring would have raised the reach pay by under 0.005 per step. With it, the
    policy centred itself (0.6-1.6 cm off at 100k-110k) and still hovered 6 cm above the can."""
    grasp_weight: float = 0.4
    """W_g: what holding the can pays per step before any carry progress."""
    lift_share: float | None = 0.4
    """Share of the carry stage's pay earned by lifting the can to the transit height; None: in
    proportion to arc length along the whole carry part (0.19 of it in the default scene). At
    that, lifting 1 cm earned under 0.01 per step and no run lifted the can by 150k steps; at 0.4
    (0.017 per cm) none did either: the runs since stop above the can, before the grasp."""
    grasp_distance: float | None = 0.03
    """Largest distance from the gripper's centre to the can's centre at which a grasp is paid
    as holding (metres; the scripted expert holds it at 0.013); None: any two-finger contact.
    With None, touching the can's rim paid the whole grasp stage."""
    path_sigma: float = 0.05
    """sigma: distance from the ideal path at which alignment has fallen to 1/e (metres)."""
    unified_success: float = 10.0
    """U_s."""
    unified_collision: float = 0.1
    """U_c."""
    unified_progress: float = 10.0
    """U_p."""


def with_shaping(config: RewardConfig, settings: list[str]) -> RewardConfig:
    """``config`` with dense shaping settings given as ``NAME=VALUE`` (the CLI's ``--shaping``).

    Raises ValueError with one sentence naming the setting when a name or value is not valid.
    """
    changes: dict = {}
    for item in settings:
        name, _, text = item.partition("=")
        name, text = name.strip(), text.strip()
        if name not in _SHAPING_VALUES or not text:
            raise ValueError(f"--shaping takes NAME=VALUE with NAME one of {', '.join(DENSE_ONLY_FIELDS)}, not {item!r}.")
        valid_number, may_be_none, allowed = _SHAPING_VALUES[name]
        try:
            if may_be_none and text.lower() == "none":
                value, valid = None, True
            elif name == "reach_scales":
                value = tuple(float(k) for k in text.split(","))
                valid = all(map(valid_number, value))
            else:
                value = float(text)
                valid = valid_number(value)
        except ValueError:
            valid = False
        if not valid:
            raise ValueError(f"--shaping {name} must be {allowed}, not {text!r}.")
        changes[name] = value
    return replace(config, **changes)


def alignment(state: TaskState, config: RewardConfig) -> float:
    return float(np.exp(-((state.deviation / config.path_sigma) ** 2)))


def sparse_reward(state: TaskState, config: RewardConfig) -> float:
    return config.success_bonus * state.success - config.collision_penalty * state.in_contact


def carry_fraction(progress: float, path: IdealPath, lift_share: float | None) -> float:
    """F: how far along the carry part ``progress`` is, in [0, 1], the lift weighted by ``lift_share``."""
    carried = path.length - path.reach_length
    if carried <= 0:
        return 1.0
    along = float(np.clip(progress - path.reach_length, 0.0, carried))
    lift = path.lift_length
    if lift_share is None or lift <= 0 or lift >= carried:
        return along / carried
    if along <= lift:
        return lift_share * along / lift
    return lift_share + (1.0 - lift_share) * (along - lift) / (carried - lift)


def held(state: TaskState, config: RewardConfig) -> bool:
    """The grasp check, and the gripper centred on the can (``grasp_distance``)."""
    if not state.grasped:
        return False
    return config.grasp_distance is None or float(np.linalg.norm(state.eef - state.can)) <= config.grasp_distance


def shaping(state: TaskState, path: IdealPath, config: RewardConfig) -> float:
    """The dense reward's staged term h in [0, 1]."""
    on_path = 0.5 + 0.5 * alignment(state, config)
    if not held(state, config):
        distance = float(np.linalg.norm(state.eef - state.can))
        reach = float(np.mean([1.0 - np.tanh(k * distance) for k in config.reach_scales]))
        if config.centring_scale is not None:
            offset = float(np.linalg.norm(state.eef[:2] - state.can[:2]))
            reach *= 0.5 + 0.5 * (1.0 - np.tanh(config.centring_scale * offset))
        return float(config.reach_weight * reach * on_path)
    fraction = carry_fraction(state.progress, path, config.lift_share)
    return float(config.grasp_weight + (1.0 - config.grasp_weight) * fraction * on_path)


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
