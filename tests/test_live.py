"""Live EEG over LSL on the loopback interface: markers out, EEG in, rewards held until decoded.

The integration tests run ``rlihf play-eeg`` as a separate process and a short training
run at the real 20 Hz control rate against it; every stream has a name of its own so that
tests on one machine never see each other's streams.
"""

from __future__ import annotations

import json
import os
import shutil
import signal
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.live.lslconfig import LOOPBACK_CONFIG, configure, sockets_of

configure()  # before anything imports mne_lsl

from rlihf_cli.artefacts import EpochSet, Policy  # noqa: E402
from rlihf_cli.live.buffer import PendingReplayBuffer  # noqa: E402
from rlihf_cli.live.feedback import LiveSettings  # noqa: E402
from rlihf_cli.live.markers import Marker  # noqa: E402
from rlihf_cli.live.online import OnlineEpochs, Preprocessing  # noqa: E402
from rlihf_cli.live.path import EVENT_LOG  # noqa: E402
from rlihf_cli.store import Store  # noqa: E402

SRC = Path(__file__).resolve().parents[1] / "src"
ATTRS = {"sfreq": 64.0, "ch_names": FRONTAL_8, "n_times": 64, "tmin": 0.0, "tmax": 1.0, "unit": "V",
         "l_freq": 1.0, "h_freq": 20.0, "reference": "average"}
# 1 s epochs at 64 Hz, one feedback event per second: a marker's reward arrives about 2.9 s after it.
TRAIN = ["train", "--reward", "rlihf", "--subject", "2", "--feedback", "lsl", "--feedback-interval", "1", "--w-hf", "0.5",
         "--horizon", "40", "--learning-starts", "30", "--batch-size", "16", "--net-arch", "16,16", "--quiet"]


@pytest.fixture(scope="module")
def live_master(tmp_path_factory) -> Path:
    """A store with a 3-subject epoch set (8 channels, 1 s at 64 Hz, its preprocessing recorded) and its LOSO decoder."""
    from rlihf_cli.eeg import decoder as decoder_stage

    root = tmp_path_factory.mktemp("live-store")
    store = Store(root)
    preprocessing = {k: ATTRS[k] for k in ("l_freq", "h_freq", "reference")}
    epochs = store_epochset(store, strong_errp_cohort(n_epochs=60), ATTRS["sfreq"], FRONTAL_8, "live-tests", preprocessing)
    decoder_stage.run(decoder_stage.DecoderConfig(max_epochs=4, patience=4, batch_size=16), epochs, store, threads=1)
    return root


@pytest.fixture
def live_store(live_master, tmp_path) -> Path:
    root = tmp_path / "store"
    shutil.copytree(live_master, root)
    return root


def _name() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


def _player(store: Path, name: str, *extra: str) -> subprocess.Popen:
    epochs = EpochSet.resolve(Store(store))
    args = [sys.executable, "-m", "rlihf_cli", "play-eeg", "--epochs", epochs.key, "--subject", "2", "--stream-name", name,
            "--marker-stream", f"{name}-markers", "--store", str(store), "--quiet", *extra]
    return subprocess.Popen(args, env={**os.environ, "PYTHONPATH": str(SRC)}, stderr=subprocess.PIPE, text=True)


def _stop(player: subprocess.Popen) -> None:
    if player.poll() is None:
        player.send_signal(signal.SIGTERM)
    player.wait(timeout=30)


def _trainer(store: Path, name: str, *extra: str) -> subprocess.Popen:
    args = [sys.executable, "-m", "rlihf_cli", *TRAIN, "--eeg-stream", name, "--marker-stream", f"{name}-markers",
            "--store", str(store), *extra]
    return subprocess.Popen(args, env={**os.environ, "PYTHONPATH": str(SRC)}, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


# -- pieces --------------------------------------------------------------------------------------


def test_markers_round_trip_and_carry_a_label_only_when_given():
    labelled = Marker("abc", 3, 119, 40, 1)
    assert Marker.decode(labelled.encode()) == labelled
    plain = Marker("abc", 4, 159, 40)
    assert "label" not in json.loads(plain.encode()) and Marker.decode(plain.encode()).label is None


def test_lsl_config_keeps_discovery_on_loopback_and_a_lab_may_name_its_own(tmp_path, monkeypatch):
    config = configure()
    assert config.loopback and os.environ["LSLAPICFG"] == str(config.path) and config.path.read_text() == LOOPBACK_CONFIG
    for line in ("ResolveScope = machine", "ListenAddress = 127.0.0.1", "AddressesOverride = {127.0.0.1}", "KnownPeers = {127.0.0.1}",
                 "IPv6 = disable"):
        assert line in LOOPBACK_CONFIG
    lab = tmp_path / "lab_lsl_api.cfg"
    lab.write_text("[multicast]\nResolveScope = site\n")
    monkeypatch.setenv("LSLAPICFG", str(lab))
    assert configure().path == lab and not configure().loopback
    monkeypatch.setenv("LSLAPICFG", str(tmp_path / "missing.cfg"))
    from rlihf_cli.errors import BadInput

    with pytest.raises(BadInput, match="missing.cfg"):
        configure()


def test_pending_transitions_are_never_sampled_and_settle_with_their_feedback():
    from gymnasium import spaces

    buffer = PendingReplayBuffer(50, spaces.Box(-1, 1, (2,)), spaces.Box(-1, 1, (1,)), handle_timeout_termination=False)
    for i in range(30):
        event, pending = i // 10, i >= 10  # event 0 already settled (as demo steps without feedback would be)
        info = {"feedback": {"pending": pending, "event": event, "env_reward": float(i), "w_hf": 0.5}}
        buffer.add(np.full((1, 2), i / 100), np.zeros((1, 2)), np.zeros((1, 1)), np.array([float(i)]), np.array([False]), [info])
    assert buffer.settled == 10 and buffer.stored(1) == 10
    np.random.seed(0)
    assert set(np.round(buffer.sample(500).observations[:, 0].numpy() * 100).astype(int)) <= set(range(10))
    with pytest.raises(RuntimeError, match="before event 1"):
        buffer.settle(2, 0.2)
    rewards = buffer.settle(1, 0.2)
    assert rewards == pytest.approx([i + 0.5 * 0.8 for i in range(10, 20)]) and buffer.settled == 20
    assert buffer.rewards[10:20, 0] == pytest.approx(rewards)
    drawn = set(np.round(buffer.sample(2000).observations[:, 0].numpy() * 100).astype(int))
    assert drawn == set(range(20))


def test_online_epoch_equals_the_offline_mne_pipeline_on_a_resampled_stream():
    """1000 Hz stream, 256 Hz decoder: filter, reference and polyphase resampling on a segment give what MNE gives on the
    whole recording, wherever the segment shares the recording's 256 Hz grid."""
    import mne

    rate, n = 1000.0, 24_000
    rng = np.random.default_rng(1)
    data = np.cumsum(rng.normal(size=(4, n)), axis=1) * 1e-6 + rng.normal(size=(4, n)) * 5e-6
    times = 100.0 + np.arange(n) / rate
    pre = Preprocessing(("A", "B", "C", "D"), 1.0, 20.0, "average", 256.0, 0.0, 512)
    online = OnlineEpochs(pre, rate, "test")
    assert (online.up, online.down) == (32, 125) and online.length % 125 == 0 and online.pad_s > 1.65
    raw = mne.io.RawArray(data.copy(), mne.create_info(list(pre.ch_names), rate, "eeg"), verbose="error")
    raw.filter(1.0, 20.0, verbose="error").set_eeg_reference("average", projection=False, verbose="error")
    offline = raw.resample(256.0, method="polyphase", verbose="error").get_data()
    for first in (2500, 10_000, 15_000):  # segment starts on the shared grid (multiples of 125 samples)
        onset = times[first] + online.pad_s
        epoch = online.epoch(data, times, onset)
        k = int(round((onset - times[0]) * 256))
        assert epoch.shape == (4, 512)
        np.testing.assert_allclose(epoch, offline[:, k : k + 512], atol=1e-12, rtol=1e-6)
    assert online.check_segment(times, times[5000]) is None
    gapped = np.concatenate([times[:8000], times[8100:] + 0.0])
    assert "gap" in online.check_segment(gapped, gapped[6000])
    assert "delivers 500.0 Hz" in online.check_segment(100.0 + np.arange(n) / 500.0, 110.0)


def test_a_stream_below_the_decoders_rate_is_refused():
    from rlihf_cli.errors import BadInput

    pre = Preprocessing(("A",), 1.0, 20.0, "average", 256.0, 0.0, 512)
    with pytest.raises(BadInput, match="'amp' runs at 128 Hz"):
        OnlineEpochs(pre, 128.0, "amp")


def test_real_time_pacing_holds_the_control_rate():
    from rlihf_cli.live.reward import RealTime
    from rlihf_cli.sim.env import TaskConfig, make_env
    from rlihf_cli.sim.scene import SceneConfig

    env = RealTime(make_env(TaskConfig(scene=SceneConfig(horizon=50)), reward="sparse"), 20.0)
    try:
        env.reset(seed=0)
        tick = time.monotonic()
        for _ in range(11):
            env.step(env.action_space.sample() * 0)
        assert time.monotonic() - tick >= 0.5 - 1e-3  # 10 periods between 11 steps
    finally:
        env.close()


# -- live runs -----------------------------------------------------------------------------------


def _offline_p(store: Path, recording: Path, onsets: np.ndarray) -> np.ndarray:
    """p(error) of each onset's epoch, from the recorded stream through MNE's filter and reference as preprocess does."""
    import mne

    from rlihf_cli.artefacts import Decoder

    rec = np.load(recording)
    raw = mne.io.RawArray((rec["data"] * np.float32(1e-6)).T.astype(np.float64),
                          mne.create_info([str(c) for c in rec["ch_names"]], float(rec["sfreq"]), "eeg"), verbose="error")
    raw.filter(1.0, 20.0, verbose="error").set_eeg_reference("average", projection=False, verbose="error")
    x, times = raw.get_data(), rec["times"]
    fold = Decoder.resolve(Store(store)).fold("02")
    return np.array([float(fold.predict_proba(x[:, k : k + 64][None])[0]) for k in (int(np.argmin(np.abs(times - t))) for t in onsets)])


def test_live_rewards_equal_offline_decoding_of_the_streamed_eeg_and_sockets_stay_on_loopback(live_store, tmp_path):
    from rlihf_cli.artefacts import Decoder
    from rlihf_cli.rl.sac_settings import SACSettings
    from rlihf_cli.rl.train import run
    from rlihf_cli.rl.train_config import TrainConfig
    from rlihf_cli.sim.env import TaskConfig
    from rlihf_cli.sim.scene import SceneConfig

    name, recording = _name(), tmp_path / "stream.npz"
    player = _player(live_store, name, "--record", str(recording), "--log", str(tmp_path / "played.jsonl"))
    seen = {}

    def look(step: int) -> None:
        if step == 90:
            seen["trainer"], seen["player"] = sockets_of(os.getpid()), sockets_of(player.pid)

    store = Store(live_store)
    config = TrainConfig(reward="rlihf", subject="2", steps=120, eval_every=60, w_hf=0.5, task=TaskConfig(scene=SceneConfig(horizon=40)),
                         sac=SACSettings(learning_starts=30, batch_size=16, net_arch=(16, 16)))
    try:
        policy = run(config, store, EpochSet.resolve(store), Decoder.resolve(store), feedback_mode="lsl",
                     live=LiveSettings(name, f"{name}-markers", 1.0, 20.0), on_step=look)
    finally:
        _stop(player)
    events = EVENT_LOG.records(EVENT_LOG.read(policy.directory / "feedback_events.csv"))
    assert len(events) == 120 // 20 and [e["event"] for e in events] == list(range(6))
    played = [json.loads(line) for line in (tmp_path / "played.jsonl").read_text().splitlines()]
    assert [p["label"] for p in played] == [e["label"] for e in events] and not any(p["late"] for p in played)

    online = np.array([e["p_error"] for e in events])
    offline = _offline_p(live_store, recording, np.array([e["onset"] for e in events]))
    np.testing.assert_allclose(online, offline, atol=1e-6)
    assert np.ptp(online) > 1e-3  # the decoder tells the played epochs apart

    for row in policy.episodes():  # each step of an interval got r_sparse + w_hf * (1 - p) of its event
        first = row["end_step"] - row["steps"]
        feedback = sum(e["steps"] * (1 - e["p_error"]) for e in events if first <= e["step"] < row["end_step"])
        assert row["return"] == pytest.approx(row["return_sparse"] + 0.5 * feedback, abs=1e-6)
    live = policy.summary["live"]
    assert live["simulated_subject"] and live["events"] == 6 and "not byte-equal" in live["resume"]
    assert live["latency_s"]["median"] >= 1.0 + live["filter_lookahead_s"]  # the epoch window and the filter's look-ahead

    for side in ("trainer", "player"):
        sockets = seen[side]
        assert sockets, side
        for s in sockets:
            assert ":" not in s.local[0], (side, s)  # no IPv6
            assert s.remote is None or s.remote[0] == "127.0.0.1", (side, s)
            # liblsl binds its data acceptor and UDP time service to the wildcard address (no setting restricts them):
            # those only listen; every other socket is bound to 127.0.0.1
            assert s.local[0] == "127.0.0.1" or (s.local[0] == "0.0.0.0" and (s.status == "LISTEN" or s.remote is None)), (side, s)
        assert any(s.kind == "tcp" and s.remote and s.remote[0] == "127.0.0.1" for s in sockets), side


def test_a_stream_that_stops_mid_run_stops_the_run_with_its_checkpoint_kept_and_the_rerun_resumes(live_store):
    name = _name()
    player = _player(live_store, name)
    args = ["--steps", "80", "--eval-every", "40", "--stream-timeout", "3"]
    trainer = _trainer(live_store, name, *args)
    try:
        deadline = time.monotonic() + 120
        while not list(live_store.glob(".work/*/resume/LATEST")):
            assert trainer.poll() is None and time.monotonic() < deadline, trainer.stderr.read() if trainer.poll() is not None else "slow"
            time.sleep(0.1)
        player.kill()  # the amplifier is gone
        player.wait()
        out, err = trainer.communicate(timeout=60)
    finally:
        _stop(player)
        if trainer.poll() is None:
            trainer.kill()
    assert trainer.returncode == 2, err
    assert f"LSL stream '{name}' delivered no samples" in err and "last checkpoint (step 40) is kept" in err, err
    assert not list(live_store.glob("policy/*/manifest.json")) and out == ""

    player = _player(live_store, name)
    try:
        trainer = _trainer(live_store, name, *args)
        out, err = trainer.communicate(timeout=120)
    finally:
        _stop(player)
    assert trainer.returncode == 0, err
    policy = Policy.resolve(Store(live_store), out.strip())
    assert policy.summary["resumed_from"] == [40] and policy.summary["episodes"] == 2
    events = EVENT_LOG.records(EVENT_LOG.read(policy.directory / "feedback_events.csv"))
    assert [e["event"] for e in events] == list(range(4))  # none lost, none twice
    assert [r["end_step"] for r in policy.episodes()] == [40, 80]


def test_a_stream_without_a_decoder_channel_or_below_its_rate_is_refused(live_store, cli):
    short, slow = _name(), _name()
    players = [_player(live_store, short, "--drop-channel", "FCz"), _player(live_store, slow, "--sfreq", "32")]
    try:
        code, out, err = cli(*TRAIN, "--steps", "40", "--eval-every", "40", "--eeg-stream", short, "--marker-stream", f"{short}-markers",
                             "--stream-timeout", "20", "--store", live_store)
        assert code == 2 and f"LSL stream '{short}' lacks channel(s) FCz" in err and out == ""
        code, out, err = cli(*TRAIN, "--steps", "40", "--eval-every", "40", "--eeg-stream", slow, "--marker-stream", f"{slow}-markers",
                             "--stream-timeout", "20", "--store", live_store)
        assert code == 2 and f"LSL stream '{slow}' runs at 32 Hz" in err and out == ""
    finally:
        for player in players:
            _stop(player)
    assert not list(live_store.glob("policy/*")) and not list(live_store.glob(".work/*"))


@pytest.mark.parametrize("args, message", [
    (["--eeg-stream", "nobody-streams-this", "--stream-timeout", "0.5"], "no LSL stream named 'nobody-streams-this' appeared within 0.5 s"),
    (["--eeg-stream", "x", "--feedback-interval", "-1"], "--feedback-interval must be a positive number of seconds, not -1"),
    ([], "--feedback lsl needs --eeg-stream NAME"),
])
def test_bad_live_options_exit_2_with_nothing_stored(live_store, cli, args, message):
    code, out, err = cli(*TRAIN, "--steps", "40", "--eval-every", "40", *args, "--store", live_store)
    assert code == 2 and message in " ".join(err.split()) and out == ""
    assert not list(live_store.glob("policy/*")) and not list(live_store.glob(".work/*"))


def test_lsl_feedback_needs_the_rlihf_reward(live_store, cli):
    code, out, err = cli("train", "--reward", "sparse", "--feedback", "lsl", "--eeg-stream", "x", "--steps", "40", "--eval-every", "40",
                         "--store", live_store)
    assert code == 2 and "--feedback lsl gives the rlihf reward its EEG" in err
    code, out, err = cli("train", "--reward", "rlihf", "--subject", "2", "--eeg-stream", "x", "--steps", "40", "--eval-every", "40",
                         "--store", live_store)
    assert code == 2 and "need --feedback lsl" in err


def test_a_silent_stream_pauses_then_stops_the_run_but_a_busy_trainer_is_no_stall():
    from rlihf_cli.live.feedback import PAUSE_AFTER_S, Stream, StreamError
    from rlihf_cli.live.feedback import LiveFeedback as Live

    class Source:  # stands in for StreamLSL: a stream whose newest sample is stamped with the wall clock until it stops
        connected, stopped, starved = True, False, None

        def acquire(self):
            pass

        def get_data(self, winsize):
            if self.starved is not None:  # the acquisition thread had no chance to run while the trainer was busy
                newest, self.starved = self.starved, None
                return None, np.array([newest])
            return None, np.array([1e9 if self.stopped else time.monotonic()])

    notes = []
    live = Live(LiveSettings("amp", timeout_s=PAUSE_AFTER_S + 0.5), None, None, "run", notes.append)
    live.stream, live.info = Source(), Stream("amp", "amp-1", 256.0, 8, False, 1e-6)
    live.stream.starved = live._watch()
    time.sleep(PAUSE_AFTER_S + 0.2)  # the trainer was busy (an episode's reset); the stream went on
    live._watch()
    live._watch()
    assert notes == [] and live.stream.starved is None
    live.stream.stopped = True
    live._watch()  # the last new sample
    tick = time.monotonic()
    with pytest.raises(StreamError, match="'amp' delivered no samples for 2 s"):
        while True:
            live._watch()
            time.sleep(0.05)
    assert time.monotonic() - tick >= PAUSE_AFTER_S + 0.5 - 0.1
    assert notes and "'amp': no samples for" in notes[0] and "paused" in notes[0]
