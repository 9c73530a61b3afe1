"""Geometry, ideal path, rewards and observer on hand-made layouts and hand-set states (no physics)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from rlihf_cli.sim.state import TaskState
from rlihf_cli.sim.geometry import Box, distance_to_box, shortest_path_around
from rlihf_cli.sim.metrics import path_length
from rlihf_cli.sim.observer import ObserverConfig, judge
from rlihf_cli.sim.path import IdealPath, PathConfig, clearances, ideal_path
from rlihf_cli.sim.rewards import RewardConfig, dense_reward, shaping, sparse_reward, task_rewards, unified_reward
from rlihf_cli.sim.scene import TABLE_TOP

UNIT = Box("unit", (0.0, 0.0, 0.0), (1.0, 1.0, 1.0))


def test_distance_to_box_inside_face_edge_and_corner():
    points = np.array([[0.5, 0.5, 0.5], [0.5, 0.5, 1.3], [1.3, 1.4, 0.5], [2.0, 3.0, -2.0]])
    assert distance_to_box(points, UNIT) == pytest.approx([0.0, 0.3, 0.5, math.sqrt(1 + 4 + 4)])


def test_shortest_path_around_a_square_bends_at_two_corners():
    path = shortest_path_around((-1.0, 0.0), (2.0, 0.0), [(np.array([0.0, -0.5]), np.array([1.0, 0.5]))])
    # around either side: (-1,0) -> (0,±0.5) -> (1,±0.5) -> (2,0)
    assert path_length(path) == pytest.approx(2 * math.hypot(1, 0.5) + 1.0)
    assert len(path) == 4 and abs(path[1, 1]) == pytest.approx(0.5)


def test_shortest_path_is_straight_when_nothing_is_in_the_way():
    path = shortest_path_around((0.0, 0.0), (1.0, 1.0), [(np.array([2.0, 2.0]), np.array([3.0, 3.0]))])
    assert np.allclose(path, [[0, 0], [1, 1]])


def test_shortest_path_refuses_a_walled_off_goal():
    walls = [(np.array([-1.0, -1.0]), np.array([1.0, -0.9])), (np.array([-1.0, 0.9]), np.array([1.0, 1.0])),
             (np.array([-1.0, -1.0]), np.array([-0.9, 1.0])), (np.array([0.9, -1.0]), np.array([1.0, 1.0]))]
    with pytest.raises(ValueError, match="no way"):
        shortest_path_around((0.0, 0.0), (3.0, 0.0), walls)


# -- the ideal path on a hand-made layout ------------------------------------------------------

CONFIG = PathConfig(margin=0.05, buffer=0.01, transit_height=0.2, grasp_height=0.04, tool_radius=0.02, tool_depth=0.04)
TALL = Box("tall", (0.0, -0.02, TABLE_TOP), (0.04, 0.02, TABLE_TOP + 0.3))
LOW = Box("low", (0.0, 0.3, TABLE_TOP), (0.04, 0.34, TABLE_TOP + 0.03))


def test_ideal_path_goes_around_tall_obstacles_and_over_low_ones():
    start, can, goal = (-0.3, -0.3, TABLE_TOP + 0.25), (0.02, -0.2), (0.02, 0.5)
    path = ideal_path(start, can, goal, [TALL, LOW], CONFIG)
    grow = CONFIG.margin + CONFIG.buffer + CONFIG.tool_radius
    transit = TABLE_TOP + CONFIG.transit_height
    assert np.allclose(path.waypoints[0], start)
    assert np.allclose(path.waypoints[path.grasp_index], [*can, TABLE_TOP + 0.04])
    assert np.allclose(path.waypoints[-1], [*goal, TABLE_TOP + 0.04])
    carry_transit = path.carry[1:-1]
    assert np.allclose(carry_transit[:, 2], transit)
    # it bends at the corners of the tall box grown by margin + buffer + tool radius
    corners = {(round(x, 6), round(y, 6)) for x in (0.0 - grow, 0.04 + grow) for y in (-0.02 - grow, 0.02 + grow)}
    bends = {(round(x, 6), round(y, 6)) for x, y in carry_transit[1:-1, :2]}
    assert bends and bends <= corners
    # the low box is passed straight over: no bend near it, and the tool keeps the margin
    assert all(abs(y - 0.32) > 0.05 for _, y in carry_transit[1:-1, :2])
    dense = np.concatenate([np.linspace(a, b, 50) for a, b in zip(path.waypoints[:-1], path.waypoints[1:])])
    gaps = np.array([clearances(p, [TALL, LOW], CONFIG) for p in dense])
    transit_points = np.isclose(dense[:, 2], transit)
    assert gaps[transit_points].min() >= CONFIG.margin + CONFIG.buffer - 1e-9


def test_locate_uses_the_reach_part_before_the_grasp_and_the_carry_part_after():
    waypoints = np.array([[0, 0, 1.0], [1, 0, 1.0], [1, 0, 0.0], [1, 0, 1.0], [1, 1, 1.0]])
    path = IdealPath(waypoints, grasp_index=2)
    assert path.reach_length == pytest.approx(2.0) and path.length == pytest.approx(4.0)
    s, d, nxt = path.locate(np.array([1.0, 0.0, 0.5]), grasped=False)
    assert (s, d) == pytest.approx((1.5, 0.0)) and np.allclose(nxt, [1, 0, 0])
    s, d, nxt = path.locate(np.array([1.0, 0.0, 0.5]), grasped=True)
    assert (s, d) == pytest.approx((2.5, 0.0)) and np.allclose(nxt, [1, 0, 1])
    s, d, _ = path.locate(np.array([1.0, 0.5, 1.1]), grasped=True)
    assert (s, d) == pytest.approx((3.5, 0.1))


def test_clearance_counts_the_held_can():
    eef = np.array([0.5, 0.5, TABLE_TOP + 0.5])
    box = Box("b", (0.5 - 0.01, 0.5 + 0.2, TABLE_TOP), (0.5 + 0.01, 0.5 + 0.3, TABLE_TOP + 0.6))
    free = clearances(eef, [box], CONFIG)
    assert free == pytest.approx([0.2 - CONFIG.tool_radius])
    held = clearances(eef, [box], CONFIG, held_can=eef + [0, 0.1, -0.05], can_radius=0.03, can_half_height=0.04)
    assert held == pytest.approx([0.1 - 0.03])


# -- rewards and observer on hand-set states -------------------------------------------------------

PATH = IdealPath(np.array([[0, 0, 1.0], [0, 0, 0.0], [0, 0, 1.0], [1, 0, 1.0]]), grasp_index=1)  # L = 3, reach 1


def state(eef, can=None, grasped=False, contact=False, clearance=0.2, success=False, step=1) -> TaskState:
    eef = np.asarray(eef, dtype=float)
    progress, deviation, next_waypoint = PATH.locate(eef, grasped)
    return TaskState(
        step=step, eef=eef, can=np.asarray(eef if can is None else can, dtype=float), grasped=grasped,
        contacts=np.array([contact, False]), clearances=np.array([clearance, 0.5]), success=success,
        progress=progress, deviation=deviation, next_waypoint=next_waypoint,
    )


REWARDS = RewardConfig()


def test_sparse_pays_success_and_charges_contact_and_nothing_else():
    assert sparse_reward(state([0, 0, 0.5], can=[0, 0, 0]), REWARDS) == 0.0
    assert sparse_reward(state([0, 0, 0.5], contact=True), REWARDS) == -REWARDS.collision_penalty
    assert sparse_reward(state([1, 0, 1.0], grasped=True, success=True), REWARDS) == REWARDS.success_bonus


def test_success_bonus_is_paid_once_per_episode():
    """The bonus comes with the step that succeeds, and success ends the episode (terminated)."""
    before = state([1, 0, 1.0], grasped=True)
    after = state([1, 0, 1.0], grasped=True, success=True, step=2)
    rewards = task_rewards(before, after, PATH, REWARDS)
    assert rewards["sparse"] == REWARDS.success_bonus
    assert rewards["dense"] == pytest.approx(REWARDS.success_bonus + 1.0)
    assert rewards["unified"] == pytest.approx(REWARDS.unified_success)


def test_dense_matches_its_formula_and_grows_along_the_path():
    can = np.array([0.0, 0.0, 0.0])
    reach = state([0, 0, 0.5], can=can)
    assert shaping(reach, PATH, REWARDS) == pytest.approx(0.3 * (2 - math.tanh(2 * 0.5) - math.tanh(10 * 0.5)) / 2)
    slow_only = RewardConfig(reach_scales=(2.0,))
    assert shaping(reach, PATH, slow_only) == pytest.approx(0.3 * (1 - math.tanh(2 * 0.5)))
    # the steep half pays for the last centimetres: 8 cm -> 1 cm gains over twice as much as with k = 2 alone
    near, hover = state([0, 0, 0.01], can=can), state([0, 0, 0.08], can=can)
    gain = shaping(near, PATH, REWARDS) - shaping(hover, PATH, REWARDS)
    assert gain > 2 * (shaping(near, PATH, slow_only) - shaping(hover, PATH, slow_only)) > 0
    carried = [state([x, 0, 1.0], grasped=True) for x in np.linspace(0, 1, 6)]
    values = [dense_reward(s, PATH, REWARDS) for s in carried]
    assert np.all(np.diff(values) > 0)
    # the lift (first carry segment, length 1 of the carry part's 2) earns lift_share = 0.4 of the carry pay
    assert values[0] == pytest.approx(0.4 + 0.6 * 0.4) and values[-1] == pytest.approx(1.0)
    off = state([0.5, 0.05, 1.0], grasped=True)
    assert shaping(off, PATH, REWARDS) == pytest.approx(0.4 + 0.6 * 0.7 * (0.5 + 0.5 * math.exp(-1)))
    assert dense_reward(state([0.5, 0, 1.0], grasped=True, contact=True), PATH, REWARDS) == pytest.approx(0.4 + 0.6 * 0.7 - REWARDS.collision_penalty)


def test_lifting_pays_its_share_of_the_carry_stage():
    half_lifted = state([0, 0, 0.5], grasped=True)
    assert shaping(half_lifted, PATH, REWARDS) == pytest.approx(0.4 + 0.6 * 0.4 * 0.5)
    by_arc_length = RewardConfig(lift_share=None)  # the lift is 1 of the carry part's 2 metres
    assert shaping(half_lifted, PATH, by_arc_length) == pytest.approx(0.4 + 0.6 * 0.25)
    assert shaping(state([0.5, 0, 1.0], grasped=True), PATH, by_arc_length) == pytest.approx(0.4 + 0.6 * 0.75)
    heights = [shaping(state([0, 0, z], grasped=True), PATH, REWARDS) for z in np.linspace(0, 1, 5)]
    assert np.all(np.diff(heights) == pytest.approx(0.6 * 0.4 / 4))


def test_coming_down_over_the_cans_axis_pays_more_than_beside_it():
    can = np.array([0.0, 0.0, 0.0])
    above, beside = state([0, 0, 0.055], can=can), state([0.02, 0, math.sqrt(0.055**2 - 0.02**2)], can=can)  # both 5.5 cm from the can
    assert np.linalg.norm(beside.eef - can) == pytest.approx(0.055)
    ratio = shaping(beside, PATH, REWARDS) / shaping(above, PATH, REWARDS)
    on_path = lambda s: 0.5 + 0.5 * math.exp(-((s.deviation / 0.05) ** 2))
    assert ratio == pytest.approx((0.5 + 0.5 * (1 - math.tanh(50 * 0.02))) * on_path(beside) / on_path(above), rel=1e-3)
    assert ratio < 0.7
    plain = RewardConfig(centring_scale=None)
    assert shaping(beside, PATH, plain) / shaping(above, PATH, plain) == pytest.approx(on_path(beside) / on_path(above), rel=1e-3)


def test_touching_the_can_off_centre_is_not_paid_as_holding_it():
    can = np.array([0.0, 0.0, 0.0])
    rim = state([0.04, 0, 0.0], can=can, grasped=True)  # both finger groups touch, gripper 4 cm off the axis
    reach_pay = 0.3 * (2 - math.tanh(2 * 0.04) - math.tanh(10 * 0.04)) / 2 * (0.5 + 0.5 * (1 - math.tanh(50 * 0.04)))
    assert shaping(rim, PATH, REWARDS) == pytest.approx(reach_pay * (0.5 + 0.5 * math.exp(-((rim.deviation / 0.05) ** 2))))
    centred = state([0.01, 0, 0.0], can=can, grasped=True)
    assert shaping(centred, PATH, REWARDS) >= REWARDS.grasp_weight
    assert shaping(rim, PATH, RewardConfig(grasp_distance=None)) >= REWARDS.grasp_weight  # any contact, as before


def test_shaping_settings_from_the_command_line():
    from rlihf_cli.sim.rewards import with_shaping

    config = with_shaping(REWARDS, ["reach_weight=0.1", "reach_scales=2,5", "lift_share=none", "grasp_distance=0.02", "centring_scale=none"])
    assert (config.reach_weight, config.reach_scales, config.lift_share, config.grasp_distance) == (0.1, (2.0, 5.0), None, 0.02)
    assert config.centring_scale is None
    assert config.success_bonus == REWARDS.success_bonus
    for bad, named in [("reach_weight=1.5", "reach_weight"), ("success_bonus=3", "NAME one of"), ("grasp_distance=-1", "grasp_distance"), ("centring_scale=0", "centring_scale"),
                       ("reach_scales=2,x", "reach_scales"), ("lift_share", "NAME one of"), ("grasp_weight=none", "grasp_weight")]:
        with pytest.raises(ValueError, match=named):
            with_shaping(REWARDS, [bad])


def test_unified_rewards_progress_on_the_path_only():
    a, b = state([0.2, 0, 1.0], grasped=True), state([0.5, 0, 1.0], grasped=True)
    assert unified_reward(a, b, PATH, REWARDS) == pytest.approx(REWARDS.unified_progress * 0.3 / 3)
    assert unified_reward(b, a, PATH, REWARDS) == pytest.approx(-REWARDS.unified_progress * 0.3 / 3)
    far = state([0.5, 0.5, 1.0], grasped=True)
    assert abs(unified_reward(a, far, PATH, REWARDS)) < 1e-6


OBSERVER = ObserverConfig(margin=0.05, path_tolerance=0.05, away_tolerance=0.002)


def test_observer_a_step_toward_the_next_waypoint_with_clearance_is_correct():
    a, b = state([0.2, 0, 1.0], grasped=True), state([0.25, 0, 1.0], grasped=True, clearance=0.08)
    assert judge(a, b, OBSERVER).error is False


def test_observer_errors_and_their_reasons():
    a = state([0.2, 0, 1.0], grasped=True)
    assert judge(a, state([0.25, 0, 1.0], grasped=True, clearance=0.03), OBSERVER).reason == "clearance"
    assert judge(a, state([0.25, 0, 1.0], grasped=True, contact=True), OBSERVER).reason == "collision"
    assert judge(a, state([0.25, 0.08, 1.0], grasped=True), OBSERVER).reason == "off-path"
    assert judge(a, state([0.15, 0, 1.0], grasped=True), OBSERVER).reason == "away"
    # thresholds are options: a wider margin turns the same step into an error
    step = state([0.25, 0, 1.0], grasped=True, clearance=0.08)
    assert judge(a, step, ObserverConfig(margin=0.1)).reason == "clearance"


def test_task_config_round_trips_through_json_and_reads_configs_recorded_before_reach_scales():
    import json

    from rlihf_cli.sim.env import TaskConfig

    config = TaskConfig()
    assert TaskConfig.from_dict(json.loads(json.dumps(config.to_dict()))) == config
    old = json.loads(json.dumps(config.to_dict()))
    for name in ("reach_scales", "centring_scale", "lift_share", "grasp_distance"):
        del old["rewards"][name]
    del old["scene"]["impratio"]
    assert TaskConfig.from_dict(old).scene.impratio == 20.0  # robosuite's, as the older runs had it
    recorded = TaskConfig.from_dict(old).rewards  # what those runs were trained with
    assert (recorded.reach_scales, recorded.centring_scale, recorded.lift_share, recorded.grasp_distance) == ((2.0,), None, None, None)
