"""The simulated observer's stall rule: on hand-set states along a hand-made path, then in the scene."""

from __future__ import annotations

import numpy as np
import pytest

from rlihf_cli.sim.env import TaskConfig, make_env
from rlihf_cli.sim.state import TaskState
from rlihf_cli.sim.expert import ScriptedExpert
from rlihf_cli.sim.observer import REASONS, Observer, ObserverConfig
from rlihf_cli.sim.path import IdealPath
from rlihf_cli.sim.rollout import rollout
from rlihf_cli.sim.scene import SceneConfig

CONFIG = ObserverConfig()
W, PAUSE = CONFIG.stall_window, CONFIG.pause_steps

# start -> above the can -> grasp point | lift -> above the goal -> place point (metres)
PATH = IdealPath(
    waypoints=np.array([[0.0, 0, 0.2], [0.3, 0, 0.2], [0.3, 0, 0.03], [0.3, 0, 0.2], [0.6, 0, 0.2], [0.6, 0, 0.03]]),
    grasp_index=2,
)
START, ABOVE_CAN, GRASP, PLACE = PATH.waypoints[0], PATH.waypoints[1], PATH.waypoints[2], PATH.waypoints[5]


def state(eef, grasped=False, contact=False, success=False) -> TaskState:
    eef = np.asarray(eef, dtype=float)
    progress, deviation, next_waypoint = PATH.locate(eef, grasped)
    return TaskState(
        step=0, eef=eef, can=eef.copy(), grasped=grasped, contacts=np.array([contact]), clearances=np.array([0.5]),
        success=success, progress=progress, deviation=deviation, next_waypoint=next_waypoint,
    )


def labels(states: list[TaskState], config: ObserverConfig = CONFIG) -> list[str | None]:
    """The reasons an observer reset at ``states[0]`` gives the steps to ``states[1:]``."""
    observer = Observer(config)
    observer.reset(PATH, states[0])
    return [observer.judge(s).reason for s in states[1:]]


def along(start, step: float, steps: int, grasped=False) -> list[TaskState]:
    """The start and ``steps`` states moving ``step`` metres each along +x."""
    return [state(np.asarray(start) + [i * step, 0, 0], grasped) for i in range(steps + 1)]


# -- hand-set states ---------------------------------------------------------------------------------

def test_standing_still_is_a_stall_once_the_window_is_full():
    still = [state(START)] * 31  # the start and 30 steps standing there
    assert labels(still) == [None] * (W - 1) + ["stall"] * (30 - W + 1)
    assert "stall" in REASONS


@pytest.mark.parametrize("per_step, stalls", [(1.1e-3, False), (0.9e-3, True)])
def test_creeping_slower_than_min_advance_per_window_is_a_stall(per_step, stalls):
    """min_advance 2 cm per 20 steps: 1.1 mm a step is slow but progress, 0.9 mm a step is not."""
    reasons = labels(along(START, per_step, 100))
    assert reasons[: W - 1] == [None] * (W - 1)
    assert reasons[W - 1 :] == (["stall"] if stalls else [None]) * (100 - W + 1)


def test_rocking_back_and_forth_is_a_stall():
    """Each step back is under away_tolerance, so only the stall rule sees that nothing gets done."""
    rocking = [state(START + [0.0015 * (i % 2), 0, 0]) for i in range(41)]
    assert labels(rocking) == [None] * (W - 1) + ["stall"] * (40 - W + 1)


def test_hovering_above_the_can_outside_the_pause_radius_is_a_stall():
    for height in (0.03, 0.17):  # just outside pause_radius, and at the transit height
        hover = [state(GRASP + [0, 0, height])] * 31
        assert labels(hover) == [None] * (W - 1) + ["stall"] * (30 - W + 1)


@pytest.mark.parametrize("point, grasped", [(GRASP, True), (PLACE, True), (GRASP + [0, 0, 0.015], False)])
def test_pausing_at_the_grasp_or_place_point_is_allowed_for_pause_steps(point, grasped):
    """The pause steps do not count toward the window: it fills only with the steps after them."""
    stay = [state(point, grasped)] * (PAUSE + 40 + 1)
    assert labels(stay) == [None] * (PAUSE + W - 1) + ["stall"] * (40 - W + 1)


def test_after_the_grasp_pause_the_lift_is_progress():
    pause = [state(GRASP)] + [state(GRASP, grasped=True)] * 60
    lift = [state(GRASP + [0, 0, 0.005 * i], grasped=True) for i in range(1, 30)]
    assert labels(pause + lift) == [None] * (len(pause) + len(lift) - 1)


def test_each_point_has_its_own_pause():
    at_grasp, at_place = [state(GRASP, grasped=True)] * PAUSE, [state(PLACE, grasped=True)] * PAUSE
    reasons = labels([state(GRASP)] + at_grasp + at_place)
    assert reasons == [None] * PAUSE + ["away"] + [None] * (PAUSE - 1)  # the jump to the goal moved away from the lift


def test_leaving_the_pause_point_and_coming_back_does_not_renew_the_pause():
    at_grasp = [state(GRASP, grasped=True)] * PAUSE
    up_and_back = [state(GRASP + [0, 0, 0.05], grasped=True), state(GRASP, grasped=True)]
    reasons = labels([state(GRASP)] + at_grasp + up_and_back + [state(GRASP, grasped=True)] * 30)
    assert reasons[:PAUSE + 1] == [None] * (PAUSE + 1) and reasons[PAUSE + 1] == "away"
    # The pause is spent: the window fills from here on and is a stall once it is full.
    assert reasons[PAUSE + W - 1 :] == ["stall"] * (len(reasons) - PAUSE - W + 1)


def test_the_other_rules_come_first_and_the_window_moves_on_through_them():
    touching = [state(START, contact=True)] * W
    reasons = labels([state(START)] + touching + [state(START)] * 5)
    assert reasons[:W] == ["collision"] * W
    assert reasons[W:] == ["stall"] * 5  # the window was full when the contact ended


def test_the_step_that_places_the_can_is_never_a_stall():
    still = [state(START)] * 30
    assert labels(still + [state(START, success=True)])[-1] is None


def test_the_same_episode_gets_the_same_labels_after_reset():
    episode = along(START, 0.002, 30) + [state(START + [0.06, 0, 0])] * 40 + along(START + [0.06, 0, 0], 0.004, 20)
    observer = Observer(CONFIG)
    runs = []
    for _ in range(2):
        observer.reset(PATH, episode[0])
        runs.append([observer.judge(s).reason for s in episode[1:]])
    assert runs[0] == runs[1] == labels(episode)
    assert "stall" in runs[0] and None in runs[0]


def test_min_advance_none_is_the_observer_without_the_stall_rule():
    assert labels([state(START)] * 50, ObserverConfig(min_advance=None)) == [None] * 49


def test_judging_before_reset_and_bad_settings_are_refused():
    with pytest.raises(RuntimeError, match="reset"):
        Observer().judge(state(START))
    for bad in (ObserverConfig(stall_window=0), ObserverConfig(min_advance=-0.01), ObserverConfig(pause_steps=-1)):
        with pytest.raises(ValueError, match="observer"):
            Observer(bad)


# -- in the scene -----------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def env():
    environment = make_env(TaskConfig(scene=SceneConfig(horizon=320)))
    yield environment
    environment.close()


def drive(env, seed: int, make_policy, steps: int) -> list[str | None]:
    """Reasons for ``steps`` steps from ``env.reset(seed=seed)`` of the policy ``make_policy(task)``."""
    env.reset(seed=seed)
    task = env.unwrapped
    act = make_policy(task)
    observer = Observer(CONFIG)
    observer.reset(task.path, task.state)
    reasons = []
    for _ in range(steps):
        env.step(act())
        reasons.append(observer.judge(task.state).reason)
    return reasons


def test_zero_actions_from_the_start_pose_are_stalls_in_a_rollout():
    short = make_env(TaskConfig(scene=SceneConfig(horizon=60)))
    try:
        episode = rollout(short, lambda task, seed: lambda observation: np.zeros(4, dtype=np.float32), seed=0)
    finally:
        short.close()
    assert episode.errors.tolist() == [False] * (W - 1) + [True] * (60 - W + 1)


def test_creeping_along_the_path_is_a_stall(env):
    """The expert's way at a twentieth of its speed: ~0.3 mm of progress a step."""
    def creep(task):
        expert = ScriptedExpert(task.path, 4)

        def act():
            action = expert.act(task.state.eef)
            action[:3] *= 0.05
            return action

        return act

    assert drive(env, 0, creep, 60) == [None] * (W - 1) + ["stall"] * (60 - W + 1)


def hover(height: float):
    """The expert's reach until the gripper is ``height`` above the grasp point, then holding it there."""
    def make_policy(task):
        expert = ScriptedExpert(task.path, 4)
        target = task.path.waypoints[task.path.grasp_index] + [0, 0, height]

        def act():
            eef = task.state.eef
            if expert.phase == "reach" and eef[2] > target[2] + 0.01:
                action = expert.act(eef)
            else:
                action = np.zeros(4)
                action[:3] = np.clip((target - eef) / 0.05, -0.5, 0.5)
            action[-1] = 0.0
            return action

        return act

    return make_policy


def test_hovering_above_the_can_is_a_stall(env):
    reasons = drive(env, 1, hover(0.145), 90)  # at the transit height, where the reach ends
    assert reasons[:30] == [None] * 30 and set(reasons[60:]) == {"stall"}


def test_hovering_inside_the_pause_radius_is_a_stall_after_the_pause(env):
    reasons = drive(env, 1, hover(0.012), 210)
    first = reasons.index("stall")
    assert PAUSE + W <= first and set(reasons[first:]) == {"stall"}


def test_the_expert_is_almost_never_wrong_and_its_grasp_pause_is_correct(env):
    """One seed here (each costs seconds); the README gives the share over more."""
    env.reset(seed=0)
    task = env.unwrapped
    expert = ScriptedExpert(task.path, 4)
    states, phases = [task.state], []
    done = False
    while not done:
        action = expert.act(task.state.eef)
        phases.append(expert.phase)  # what this step's action was for
        _, _, terminated, truncated, _ = env.step(action)
        states.append(task.state)
        done = terminated or truncated
    assert terminated

    def judged(config):
        observer = Observer(config)
        observer.reset(task.path, states[0])
        return [observer.judge(s).reason for s in states[1:]]

    reasons = judged(CONFIG)
    closing = [r for r, p in zip(reasons, phases) if p == "close"]
    assert len(closing) >= 35 and closing == [None] * len(closing)
    assert "stall" not in reasons and np.mean([r is not None for r in reasons]) < 0.01
    # Without the pause allowance the same closing is a stall: the allowance is what keeps it correct.
    assert "stall" in [r for r, p in zip(judged(ObserverConfig(pause_steps=0)), phases) if p == "close"]


def test_the_training_reward_restarts_the_observer_on_reset(env):
    from rlihf_cli.rl.reward import TrainingReward

    wrapped = TrainingReward(env, "sparse")
    zero = np.zeros(4, dtype=np.float32)
    for _ in range(2):
        wrapped.reset(seed=0)
        reasons = [wrapped.step(zero)[-1]["feedback"]["reason"] for _ in range(W + 2)]
        assert reasons == [None] * (W - 1) + ["stall"] * 3
