"""Training episodes: each from its own seed, and (--expert-starts) where the scripted expert left off."""

from __future__ import annotations

import numpy as np

from rlihf_cli.rl.expert_starts import EXPERT_START_SEED, MOST_EXPERT_STEPS, ExpertStarts, episode_seed
from rlihf_cli.sim.env import TaskConfig, make_env
from rlihf_cli.sim.expert import ScriptedExpert
from rlihf_cli.sim.scene import SceneConfig

TASK = TaskConfig(scene=SceneConfig(horizon=300))


def _expert_for(env, steps: int) -> np.ndarray:
    """The observation after ``steps`` expert steps from the env's current reset, computed apart from the wrapper."""
    task = env.unwrapped
    expert = ScriptedExpert(task.path, env.action_space.shape[0])
    observation = task._observation()
    for _ in range(steps):
        action = np.clip(expert.act(task.state.eef), env.action_space.low, env.action_space.high).astype(np.float32)
        observation, *_ = env.step(action)
    return observation


def test_the_policy_takes_over_the_state_the_expert_left_and_what_is_left_of_the_horizon():
    starts = ExpertStarts(make_env(TASK), share=1.0, seed=0)
    observation, info = starts.reset(seed=5)  # the caller's seed is ignored: episode 0 has its own
    k = info["expert_steps"]
    assert 1 <= k <= MOST_EXPERT_STEPS and "rewards" not in info
    plain = make_env(TASK)
    plain.reset(seed=episode_seed(0, 0))
    assert np.array_equal(observation, _expert_for(plain, k))
    assert starts.unwrapped.state.step == k
    steps, truncated = 0, False
    while not truncated:
        _, _, terminated, truncated, info = starts.step(np.zeros(starts.action_space.shape, dtype=np.float32))
        assert info["expert_steps"] == k and not terminated
        steps += 1
    assert steps == 300 - k
    starts.close()
    plain.close()


def test_the_share_and_the_hand_over_step_follow_their_own_seeded_draws():
    starts = ExpertStarts(make_env(TASK), share=0.5, seed=3)
    expected = []
    for k in range(6):
        rng = np.random.default_rng([EXPERT_START_SEED, episode_seed(3, k)])
        expected.append(int(rng.integers(1, MOST_EXPERT_STEPS + 1)) if rng.random() < 0.5 else 0)
    got = [starts.reset()[1]["expert_steps"] for _ in range(6)]
    assert got == expected and 0 in got and any(got)
    starts.close()


def test_an_episode_starts_the_same_whatever_came_before_it():
    """Episode k's start depends on the run's seed and k only: what resume relies on."""
    for seed in (0, 1):
        first = ExpertStarts(make_env(TASK), share=0.5, seed=seed)
        for _ in range(3):
            first.reset()
            for _ in range(7):
                first.step(first.action_space.sample())
        third = first.reset()[0]
        jumped = ExpertStarts(make_env(TASK), share=0.5, seed=seed)
        jumped.episode = 3
        assert np.array_equal(jumped.reset()[0], third) and jumped.episode == 4
        first.close(), jumped.close()
    assert episode_seed(0, 3) != episode_seed(1, 3) and episode_seed(0, 3) != episode_seed(0, 4)


def test_no_share_or_paused_means_the_start_pose():
    plain = make_env(TASK)
    for starts in (ExpertStarts(make_env(TASK), share=0.0, seed=0), ExpertStarts(make_env(TASK), share=1.0, seed=0)):
        with starts.paused():
            observation, info = starts.reset(seed=7)
        assert info["expert_steps"] == 0 and starts.unwrapped.state.step == 0
        assert np.array_equal(observation, plain.reset(seed=7)[0])
        starts.close()
    plain.close()


def test_a_short_horizon_still_leaves_the_policy_a_step():
    short = TaskConfig(scene=SceneConfig(horizon=3))
    starts = ExpertStarts(make_env(short), share=1.0, seed=0)
    for i in range(4):
        _, info = starts.reset(seed=i)
        assert 1 <= info["expert_steps"] <= 2
        assert not starts.step(np.zeros(starts.action_space.shape, dtype=np.float32))[3] or info["expert_steps"] == 2
    starts.close()
