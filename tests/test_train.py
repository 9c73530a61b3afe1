"""`rlihf train`: the EEG feedback path, reward composition, SAC runs into Policy artefacts, resume, bad input."""

from __future__ import annotations

import numpy as np
import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.eeg.streaming import RingBuffer
from rlihf_cli.rl.feedback import EpochSampler, LookupFeedback, StreamingFeedback, WeightSchedule
from rlihf_cli.rl.reward import TrainingReward
from rlihf_cli.rl.episode_log import EPISODE_COLUMNS, EPISODE_LOG, episode_row
from rlihf_cli.rl.sac_settings import SACSettings
from rlihf_cli.rl.train import run
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.sim.env import TaskConfig, make_env
from rlihf_cli.sim.scene import SceneConfig
from rlihf_cli.store import Store

TINY_SAC = SACSettings(learning_starts=50, batch_size=32, net_arch=(32, 32))
SHORT_TASK = TaskConfig(scene=SceneConfig(horizon=60))


def tiny(reward: str, **overrides) -> TrainConfig:
    return TrainConfig(**{"reward": reward, "steps": 200, "eval_every": 100, "sac": TINY_SAC, "task": SHORT_TASK, **overrides})


@pytest.fixture(scope="module")
def eeg_store(tmp_path_factory):
    """A store with a hand-made 3-subject epoch set (8 channels, 1 s at 64 Hz) and its LOSO decoder."""
    from rlihf_cli.eeg import decoder as decoder_stage

    store = Store(tmp_path_factory.mktemp("store"))
    epochs = store_epochset(store, strong_errp_cohort(n_epochs=60), 64.0, FRONTAL_8, "train-tests")
    decoder = decoder_stage.run(decoder_stage.DecoderConfig(max_epochs=2, patience=2, batch_size=32), epochs, store, threads=1)
    return store, epochs, decoder


class StubDecoder:
    """Returns a fixed p, or (``marker=True``) the window's first sample, which identifies the epoch."""

    def __init__(self, p: float = 0.3, marker: bool = False):
        self.p, self.marker, self.windows = p, marker, []

    def predict_proba(self, X):
        self.windows.append(np.array(X[0]))
        return np.array([float(X[0, 0, 0])]) if self.marker else np.array([self.p])


def marked_epochs(n: int = 30, channels: int = 2, times: int = 64) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(0)
    X = rng.normal(size=(n, channels, times)).astype(np.float32)
    X[:, 0, 0] = np.arange(n) / n  # epoch i starts with i / n
    y = (np.arange(n) % 3 == 0).astype(int)
    return X, y


# -- the feedback path ------------------------------------------------------------------------------


def test_ring_buffer_windows_equal_the_streamed_epochs_across_wrap_around():
    X, y = marked_epochs()
    stub = StubDecoder(marker=True)
    channel = StreamingFeedback(X, stub, sfreq=64.0, control_freq=20.0)
    order = np.random.default_rng(1).integers(0, len(X), 300)
    for event, index in enumerate(order):
        assert channel.p_error(int(index)) == pytest.approx(index / len(X))
        assert np.array_equal(stub.windows[-1], X[index])  # sample for sample
        assert channel.onset(event) == round(event * 3.2)
    assert channel.buffer.end > 3 * channel.buffer.capacity  # it wrapped around several times


def test_ring_buffer_refuses_gaps_and_overwritten_samples():
    buffer = RingBuffer(1, capacity=10)
    buffer.write(0, np.arange(8)[None])
    with pytest.raises(ValueError, match="gap"):
        buffer.write(9, np.zeros((1, 2)))
    buffer.write(8, np.arange(8, 16)[None])
    assert buffer.window(6, 10).ravel().tolist() == list(range(6, 16))
    with pytest.raises(ValueError, match="not in the buffer"):
        buffer.window(5, 3)


def test_epochs_are_drawn_without_replacement_until_the_pool_is_used_up():
    y = np.array([0, 1, 1, 0, 1, 0, 0, 1, 1])
    errors = np.flatnonzero(y == 1)
    sampler = EpochSampler(y, seed=4)
    first = [sampler.draw(True) for _ in range(len(errors))]
    second = [sampler.draw(True) for _ in range(len(errors))]
    assert sorted(first) == sorted(second) == errors.tolist() and first != second
    assert all(y[sampler.draw(False)] == 0 for _ in range(10))
    copy = EpochSampler(y, seed=4)
    copy.restore(sampler.state())
    assert [copy.draw(True) for _ in range(12)] == [sampler.draw(True) for _ in range(12)]
    assert [EpochSampler(y, seed=4).draw(True) for _ in range(1)] == first[:1]


def test_weight_schedules():
    assert WeightSchedule("constant", 0.4, 0.4, 100)(77) == 0.4
    linear = WeightSchedule("linear", 0.1, 0.7, 100)
    assert [linear(0), linear(50), linear(100), linear(500)] == pytest.approx([0.1, 0.4, 0.7, 0.7])


def test_dense_shaping_settings_name_dense_runs_only():
    from dataclasses import replace

    steep, slow = TaskConfig(), TaskConfig(rewards=replace(TaskConfig().rewards, reach_scales=(2.0,)))
    key = lambda reward, task: TrainConfig(reward=reward, subject="1" if reward == "rlihf" else None, task=task).as_key_config()
    assert key("dense", steep) != key("dense", slow)
    assert key("sparse", steep) == key("sparse", slow) and key("rlihf", steep) == key("rlihf", slow)
    assert "reach_scales" not in key("sparse", steep)["task"]["rewards"]
    assert key("sparse", steep)["task"]["rewards"]["collision_penalty"] == 0.25  # what sparse reads stays in
    by_arc = TaskConfig(rewards=replace(TaskConfig().rewards, lift_share=None))
    assert key("dense", by_arc) != key("dense", steep) and key("sparse", by_arc) == key("sparse", steep)


def test_episode_row_counts_grasp_steps_and_the_highest_lift():
    heights, grasped = [0.84, 0.845, 0.90, 0.87, 0.84], [False, True, True, True, False]
    steps = [{"reward": 0.1, "feedback": {"error": False},
              "info": {"grasped": g, "can_pos": np.array([0.0, 0.0, z]), "rewards": {"sparse": 0, "dense": 0.1, "unified": 0},
                       "is_success": False, "in_contact": False, "min_clearance": 0.1}}
             for z, g in zip(heights, grasped)]
    row = episode_row(1, 5, steps)
    assert row["grasp_steps"] == 3 and row["max_can_lift"] == pytest.approx(0.06)
    assert set(row) == set(EPISODE_COLUMNS)


def test_rlihf_reward_is_the_sparse_reward_plus_weighted_feedback_exactly():
    X, y = marked_epochs()
    env = TrainingReward(
        make_env(SHORT_TASK, reward="sparse"), "rlihf", sampler=EpochSampler(y, 0),
        feedback=LookupFeedback(X, StubDecoder(p=0.3)), schedule=WeightSchedule("constant", 0.4, 0.4, 100),
    )
    try:
        env.reset(seed=0)
        env.action_space.seed(0)
        for _ in range(40):
            _, reward, _, _, info = env.step(env.action_space.sample())
            assert reward == info["rewards"]["sparse"] + 0.4 * (1 - 0.3)
            assert y[info["feedback"]["epoch"]] == int(info["feedback"]["error"])  # an epoch of the observed class
    finally:
        env.close()


def test_streaming_and_lookup_give_identical_rewards(eeg_store):
    store, epochs, decoder = eeg_store
    subject = epochs.subject("02")
    fold = decoder.fold("02")
    rewards = {}
    for mode in ("streaming", "lookup"):
        channel = StreamingFeedback(subject.X, fold, 64.0, 20.0) if mode == "streaming" else LookupFeedback(subject.X, fold)
        env = TrainingReward(make_env(SHORT_TASK, reward="sparse"), "rlihf", sampler=EpochSampler(subject.y, 3),
                             feedback=channel, schedule=WeightSchedule("constant", 0.7, 0.7, 1))
        env.reset(seed=5)
        actions = np.random.default_rng(2).uniform(-1, 1, (50, 4)).astype(np.float32)
        rewards[mode] = [env.step(a)[1] for a in actions]
        env.close()
    assert rewards["streaming"] == rewards["lookup"]
    assert len(set(rewards["streaming"])) > 5  # the decoder's output varies from epoch to epoch


# -- training runs ------------------------------------------------------------------------------------


@pytest.mark.parametrize("reward", ["sparse", "dense", "rlihf"])
def test_each_reward_trains_into_a_policy_that_loads_and_acts(eeg_store, reward, tmp_path):
    store, epochs, decoder = eeg_store
    store = Store(tmp_path / "store")
    config = tiny(reward, subject="3" if reward == "rlihf" else None)
    policy = run(config, store, epochs, decoder)
    assert [step for step, _ in policy.checkpoints()] == [100, 200]
    model = policy.load_model()
    observation = make_env(SHORT_TASK).observation_space.sample()
    action, _ = model.predict(observation, deterministic=True)
    assert action.shape == (4,) and np.all(np.abs(action) <= 1)
    episodes = policy.episodes()
    assert [e["end_step"] for e in episodes] == [60, 120, 180] and all(e["steps"] == 60 for e in episodes)
    assert all(0 <= e["grasp_steps"] <= e["steps"] and e["max_can_lift"] >= 0 for e in episodes)
    assert policy.summary["steps"] == 200 and policy.config["reward"] == reward
    assert policy.summary["device"] == "cpu" and "device" not in policy.config  # an execution setting, like threads
    full = policy.manifest["full_config"]  # the whole config, also what the key leaves out
    assert full["task"]["rewards"]["reach_scales"] == [2.0, 10.0] and full["w_hf"] == 0.1 and full["sac"]["batch_size"] == 32
    if reward != "dense":
        assert "reach_scales" not in policy.config["task"]["rewards"]
    if reward == "rlihf":
        feedback = policy.feedback
        assert feedback["steps"] == 200 and 0 <= feedback["online_accuracy"] <= 1
        assert feedback["tp"] + feedback["tn"] + feedback["fp"] + feedback["fn"] == 200
        assert policy.config["subject"] == "03" and set(policy.manifest["inputs"]) == {"epochs", "decoder"}
        assert all(0 <= e["mean_p_error"] <= 1 for e in episodes)
        # the episode return is the sparse return plus the weighted feedback
        for e in episodes:
            assert e["return"] == pytest.approx(e["return_sparse"] + 0.1 * e["steps"] * (1 - e["mean_p_error"]))
    else:
        assert policy.feedback is None
        assert all(e["return"] == pytest.approx(e[f"return_{reward}"]) for e in episodes)


def test_same_seed_same_episode_log_and_another_seed_differs(tmp_path):
    logs = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        policy = run(tiny("dense", seed=seed), Store(tmp_path / name))
        logs.append((policy.directory / policy.EPISODES).read_text())
    assert logs[0] == logs[1] and logs[0] != logs[2]


def test_an_interrupted_run_resumes_at_the_first_episode_boundary_after_the_mark(tmp_path):
    store = Store(tmp_path / "store")
    config = tiny("dense")

    def interrupt(step):
        if step == 150:
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        run(config, store, on_step=interrupt)
    assert store.manifests("policy") == []  # nothing stored yet, the checkpoint waits in the work dir
    notes = []

    class Notes:
        def start(self, *a, **k): pass
        def advance(self, amount=1.0): pass
        def describe(self, text): pass
        def note(self, message): notes.append(message)

    policy = run(config, store, progress=Notes())
    # 60-step episodes: the first boundary at or after step 100 is step 120
    assert any("resuming from the checkpoint at step 120 (2 episodes logged)" in n for n in notes)
    assert policy.summary["resumed_from"] == [120]
    assert [step for step, _ in policy.checkpoints()] == [100, 200]
    assert [e["end_step"] for e in policy.episodes()] == [60, 120, 180]
    uninterrupted = run(config, Store(tmp_path / "plain"))
    assert (policy.directory / policy.EPISODES).read_bytes() == (uninterrupted.directory / policy.EPISODES).read_bytes()
    assert policy.summary["weights_sha256"] == uninterrupted.summary["weights_sha256"]
    assert not store.work_dir(policy.key).exists()


# -- bad input --------------------------------------------------------------------------------------------


def test_bad_training_input_exits_2_and_stores_nothing(eeg_store, cli, tmp_path):
    store, epochs, decoder = eeg_store
    other = Store(tmp_path / "other")
    seven = {s: (X[:, :7], y) for s, (X, y) in strong_errp_cohort(n_epochs=60).items()}
    narrow = store_epochset(store, seven, 64.0, FRONTAL_8[:7], "seven-channels")
    from rlihf_cli.eeg import decoder as decoder_stage
    partial = decoder_stage.run(decoder_stage.DecoderConfig(max_epochs=1, patience=1, batch_size=32, subjects=("1",)), epochs, store, threads=1)
    base = ["train", "--store", store.root, "--steps", "200", "--eval-every", "100", "--quiet"]
    cases = [
        (["--reward", "rlihf", "--subject", "9", "--decoder", decoder.key], "no subject '9'"),
        (["--reward", "rlihf", "--subject", "2", "--decoder", partial.key], "its folds"),
        (["--reward", "rlihf", "--subject", "2", "--decoder", decoder.key, "--epochs", narrow.key], "7 channels"),
        (["--reward", "rlihf", "--subject", "2", "--w-hf", "11"], "--w-hf"),
        (["--reward", "rlihf", "--subject", "2", "--w-hf", "2.5"], "by never placing the can"),
        (["--reward", "rlihf", "--subject", "2", "--w-hf", "0.7", "--gamma", "0.999"], "(1 - gamma) x success bonus = 0.2"),
        (["--reward", "rlihf", "--subject", "2", "--w-hf-schedule", "linear", "--w-hf-end", "3"], "--w-hf 3 is above"),
        (["--reward", "dense", "--steps", "50"], "below --eval-every"),
        (["--reward", "rlihf"], "--subject"),
        (["--reward", "sparse", "--subject", "2"], "only used with --reward rlihf"),
        (["--reward", "dense", "--net-arch", "big"], "--net-arch"),
        (["--reward", "rlihf", "--subject", "2", "--feedback", "psychic"], "--feedback"),
        (["--reward", "sparse", "--shaping", "reach_weight=0.1"], "does not apply to --reward sparse"),
        (["--reward", "dense", "--shaping", "lift_share=2"], "--shaping lift_share must be"),
        (["--reward", "dense", "--demos", "-1"], "--demos"),
        (["--reward", "dense", "--expert-starts", "1.5"], "--expert-starts must be a share"),
        (["--reward", "dense", "--device", "tpu"], "--device must be one of"),
    ]
    for args, fragment in cases:
        code, out, err = cli(*base, *args)
        assert code == 2, (args, err)
        assert fragment in err, (fragment, err)
        assert out == ""
    assert store.manifests("policy") == [] and other.manifests() == []


# -- expert demonstrations ----------------------------------------------------------------------------


def test_expert_demos_fill_the_replay_buffer_with_the_experts_own_transitions(tmp_path):
    from rlihf_cli.rl.demos import demo_seed
    from rlihf_cli.rl.train import Run
    from rlihf_cli.sim.rollout import expert_policy, rollout

    def demo_run(horizon):
        task = TaskConfig(scene=SceneConfig(horizon=horizon))
        config = TrainConfig(reward="dense", steps=200, eval_every=100, task=task,
                             sac=SACSettings(learning_starts=50, batch_size=32, net_arch=(32, 32), demos=2, expert_starts=1.0))
        training = Run(config, tmp_path / f"work{horizon}", None, threads=1, tensorboard=None)
        return task, training, training.model()

    task, training, model = demo_run(400)
    buffer, n = model.replay_buffer, training.demos["transitions"]
    assert training.demos["successes"] == 2 and buffer.pos == n and buffer.buffer_size == 200 + 2 * 400
    assert training.env.steps == 0  # demos are not training steps, and they start from the start pose
    env = make_env(task)
    expected = [rollout(env, expert_policy, demo_seed(0, i)) for i in range(2)]
    env.close()
    rewards = np.concatenate([e.rewards["dense"] for e in expected])
    assert n == len(rewards) and np.allclose(buffer.rewards[:n, 0], rewards, atol=1e-5)
    ends = np.cumsum([e.steps for e in expected]) - 1
    assert np.flatnonzero(buffer.dones[:n, 0]).tolist() == ends.tolist() and not buffer.timeouts[:n].any()
    # a demo cut off by the horizon is a truncation, not a terminal state
    _, short, model = demo_run(100)
    assert short.demos == {"episodes": 2, "transitions": 200, "successes": 0}
    assert model.replay_buffer.timeouts[[99, 199], 0].all() and model.replay_buffer.dones[[99, 199], 0].all()
    assert model.replay_buffer.dones[:200, 0].sum() == 2


def test_the_experts_help_names_the_run():
    plain = TrainConfig(reward="sparse").as_key_config()["sac"]
    helped = TrainConfig(reward="sparse", sac=SACSettings(demos=5, expert_starts=0.5)).as_key_config()["sac"]
    assert (plain["demos"], plain["expert_starts"]) == (0, 0.0) and (helped["demos"], helped["expert_starts"]) == (5, 0.5)


def test_expert_starts_are_logged_per_episode_and_fill_the_horizon(tmp_path):
    policy = run(tiny("dense", steps=300, eval_every=300, sac=SACSettings(learning_starts=50, batch_size=32, net_arch=(32, 32),
                                                                          expert_starts=1.0)), Store(tmp_path))
    rows = EPISODE_LOG.read(policy.directory / policy.EPISODES)
    assert str(rows["expert_steps"].dtype) == "Int64" and rows["success"].dtype == bool  # typed as declared
    assert len(rows) and rows["expert_steps"].between(1, 59).all()
    assert ((rows["steps"] + rows["expert_steps"]) == 60).all() and not rows["success"].any()
    assert rows["steps"].sum() <= 300 < (rows["steps"] + rows["expert_steps"]).sum()
