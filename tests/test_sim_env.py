"""The robosuite scene as a gymnasium environment: API contract, seeding, expert and random rollouts."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest

from rlihf_cli.sim import metrics
from rlihf_cli.sim.env import ENV_ID, TaskConfig, make_env, register
from rlihf_cli.sim.path import PathConfig
from rlihf_cli.sim.rewards import RewardConfig
from rlihf_cli.sim.rollout import POLICIES, rollout
from rlihf_cli.sim.scene import TABLE_TOP, SceneConfig


@pytest.fixture(scope="module")
def env():
    environment = make_env()
    yield environment
    environment.close()


@pytest.fixture(scope="module")
def expert_episodes(env):
    return [rollout(env, POLICIES["expert"], seed) for seed in (0, 1, 2)]


def test_check_env_passes_and_spaces_are_float32(env):
    from stable_baselines3.common.env_checker import check_env

    check_env(env, warn=True, skip_render_check=True)
    assert env.observation_space.dtype == np.float32 and env.action_space.shape == (4,)
    observation, info = env.reset(seed=0)
    assert observation.dtype == np.float32 and env.observation_space.contains(observation)
    for key in ("eef_pos", "can_pos", "clearance", "contact", "is_success", "stage", "grasped", "min_clearance"):
        assert key in info
    assert set(info["clearance"]) == {"lemon", "cereal", "bottle", "bread"}
    assert info["stage"] == "reach" and not info["is_success"]


def test_pose_control_has_a_seven_dimensional_action():
    environment = make_env(TaskConfig(scene=SceneConfig(action="pose")))
    try:
        assert environment.action_space.shape == (7,)
    finally:
        environment.close()


def test_seeded_resets_reproduce_the_initial_state(env):
    first, info_a = env.reset(seed=7)
    env.step(env.action_space.sample())
    again, info_b = env.reset(seed=7)
    other, info_c = env.reset(seed=8)
    assert np.array_equal(first, again) and np.array_equal(info_a["can_pos"], info_b["can_pos"])
    assert not np.allclose(info_a["can_pos"], info_c["can_pos"])
    offset = info_c["can_pos"][:2] - np.asarray(SceneConfig().can_xy)
    assert np.all(np.abs(offset) <= SceneConfig().can_jitter + 1e-6)
    assert info_c["can_pos"][2] == pytest.approx(TABLE_TOP + 0.04, abs=0.005)


def test_the_expert_succeeds_close_to_the_ideal_path(expert_episodes):
    margin = PathConfig().margin
    for episode in expert_episodes:
        summary = episode.summary()
        assert episode.success and summary["steps"] < 1000
        assert 0.95 <= summary["path_efficiency"] <= 1.1
        assert summary["path_deviation"] < 0.01
        assert summary["collisions"] == 0 and summary["min_clearance"] >= margin
        assert summary["error_fraction"] < 0.02
        assert episode.rewards["sparse"].sum() == pytest.approx(200.0)
        # the metrics in the summary are those of sim.metrics on the stored trajectory
        assert summary["path_deviation"] == pytest.approx(metrics.path_deviation(episode.eef, episode.ideal))


def test_the_held_can_stays_in_the_hand_where_robosuites_contact_settings_flung_it(env):
    """Seeds 2 000 003 and 2 000 007: at robosuite's impratio 20 the can left the hand at the top of the lift."""
    assert env.unwrapped.task.sim.model.opt.impratio == SceneConfig().impratio == 10.0
    for seed in (2_000_003, 2_000_007):
        episode = rollout(env, POLICIES["expert"], seed)
        assert episode.success and episode.steps < 300
    old = make_env(TaskConfig(scene=SceneConfig(impratio=20.0)))
    assert old.unwrapped.task.sim.model.opt.impratio == 20.0
    flung = rollout(old, POLICIES["expert"], 2_000_003)
    old.close()
    assert not flung.success  # the test would pass without the fix only if the failure were gone anyway


def test_success_terminates_and_the_horizon_truncates(env):
    env.reset(seed=0)
    expert = POLICIES["expert"](env.unwrapped, 0)
    terminated = truncated = False
    while not (terminated or truncated):
        _, reward, terminated, truncated, info = env.step(expert(None))
    assert terminated and not truncated and info["is_success"] and info["stage"] == "placed"
    assert reward >= 200.0  # the dense reward of the final step carries the success bonus

    short = make_env(TaskConfig(scene=SceneConfig(horizon=30)), reward="sparse")
    try:
        episode = rollout(short, POLICIES["random"], seed=0)
        assert episode.steps == 30 and not episode.success
    finally:
        short.close()


def test_random_actions_fail_and_look_wrong_to_the_observer():
    short = make_env(TaskConfig(scene=SceneConfig(horizon=300)))
    try:
        episode = rollout(short, POLICIES["random"], seed=3)
    finally:
        short.close()
    assert not episode.success and episode.summary()["path_deviation"] > 0.03
    assert episode.errors.mean() > 0.5


def test_the_environment_is_registered_with_gymnasium():
    register()
    environment = gym.make(ENV_ID, reward="sparse")
    try:
        assert environment.spec.max_episode_steps == 1000
        _, info = environment.reset(seed=1)
        _, reward, terminated, truncated, _ = environment.step(np.zeros(4, dtype=np.float32))
        assert reward == 0.0 and not terminated and not truncated
    finally:
        environment.close()


def test_rollout_command_prints_metrics_as_json(cli):
    code, out, _ = cli("rollout", "--policy", "random", "--episodes", "2", "--horizon", "20", "--json", "--quiet")
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["seed"] for r in rows] == [0, 1] and all(r["steps"] == 20 and not r["success"] for r in rows)
    for key in ("path_efficiency", "path_deviation", "collisions", "min_clearance", "return_unified"):
        assert key in rows[0]


@pytest.mark.parametrize("args, fragment", [
    (("--policy", "sac"), "--policy"),
    (("--action", "joint"), "--action"),
    (("--episodes", "0"), "--episodes"),
])
def test_rollout_command_refuses_bad_options(cli, args, fragment):
    code, out, err = cli("rollout", *args, "--quiet")
    assert code == 2 and fragment in err and out == ""


def test_driving_into_the_cereal_box_is_a_collision(env):
    """Contacts are detected per obstacle, cost the sparse penalty and look like errors to the observer."""
    from rlihf_cli.sim.observer import judge

    env.reset(seed=0)
    task = env.unwrapped
    cereal = next(b for b in task.boxes if b.name == "cereal")
    target = cereal.centre  # inside the box: the gripper must hit it
    hits = []
    for _ in range(150):
        previous = task.state
        action = np.zeros(4, dtype=np.float32)
        action[:3] = np.clip((target - task.state.eef) / 0.05, -0.5, 0.5)
        _, _, _, _, info = env.step(action)
        if info["contact"]["cereal"]:
            hits.append((info, judge(previous, task.state)))
    assert hits, "the gripper never touched the cereal box"
    info, judgement = hits[0]
    assert info["rewards"]["sparse"] == -RewardConfig().collision_penalty and info["in_contact"]
    assert not any(info["contact"][name] for name in ("lemon", "bottle", "bread"))
    assert judgement.reason == "collision"
    assert info["clearance"]["cereal"] < 0.02  # touching: no clearance left (up to the rod model of the gripper)


def test_robosuite_is_imported_without_warnings():
    import subprocess
    import sys

    code = "from rlihf_cli.sim.scene import make_task, SceneConfig; make_task(SceneConfig()).reset()"
    result = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert result.returncode == 0, result.stderr
    assert "robosuite" not in result.stderr and "WARNING" not in result.stderr
