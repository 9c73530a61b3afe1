"""``--feedback lsl`` inside a training run: what ``rl/train.py``'s ``Run`` asks of the live path.

The run paces the environment at the control rate, wraps it in :class:`LiveReward`, gives
SAC a :class:`PendingReplayBuffer`, and adds :class:`ApplyFeedback` to its callbacks: at
every step it hands the rewards that have arrived to the buffer, and it completes the
episode log, whose rows wait until every feedback event of their episode has been decoded.
Before each checkpoint (at an episode boundary) the run waits for the pending rewards
(:meth:`LivePath.drain`), so a checkpoint never holds a transition without its reward.

Resume: live EEG cannot be replayed. A resumed live run starts from its last checkpoint
exactly (weights, replay buffer with every reward, RNGs, episode index, event counter), and
what it learns after that comes from new EEG; unlike a replay run it does not end byte for
byte as an uninterrupted run would. The summary says so (``resume``).
"""

from __future__ import annotations

import math
import time
from collections import deque

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback

from rlihf_cli.live.buffer import PendingReplayBuffer
from rlihf_cli.live.feedback import Event, LiveFeedback, LiveSettings, StreamError, event_rows
from rlihf_cli.live.online import Preprocessing
from rlihf_cli.live.reward import LiveReward, RealTime
from rlihf_cli.rl.episode_log import episode_row
from rlihf_cli.tables import TableSpec

RESUME_GUARANTEE = ("exact up to the last checkpoint (no reward pending in it); live EEG after it, "
                    "so a resumed run is not byte-equal to an uninterrupted one")

EVENT_LOG = TableSpec("feedback events", (
    ("event", "int64"), ("step", "int64"), ("steps", "int64"), ("label", "int64"), ("onset", "float64"),
    ("ready_at", "float64"), ("p_error", "float64"), ("preprocess_s", "float64"), ("decode_s", "float64"),
    ("settled_at", "float64"), ("latency_s", "float64"),
))
"""One row per feedback event: its interval, the marker's LSL time (``onset``), when its p(error) was decoded
and when the reward reached the replay buffer (``settled_at``, LSL time), and the latency between marker and reward."""


class LivePath:
    def __init__(self, settings: LiveSettings, decoder, pre: Preprocessing, run: str, control_freq: float, note=lambda text: None):
        self.settings, self.control_freq, self.note = settings, control_freq, note
        self.steps_per_event = max(1, int(round(settings.interval_s * control_freq)))
        self.feedback = LiveFeedback(settings, decoder, pre, run, note)
        self.events: list[Event] = []  # decoded and settled, in order
        self.decoded: deque[Event] = deque()  # decoded, waiting for the last of their transitions to be stored
        self.stream = None
        self.run = self.log = None

    def connect(self) -> None:
        self.stream = self.feedback.connect()

    def key_config(self) -> dict:
        """What names a live run beside its TrainConfig: the feedback channel and where its EEG came from."""
        s = self.stream
        return {"mode": "lsl", "eeg_stream": s.name, "source_id": s.source_id, "stream_rate": s.rate,
                "marker_stream": self.settings.marker_stream, "interval_s": self.settings.interval_s}

    # -- what Run builds -----------------------------------------------------------------------

    def pace(self, env):
        self.pacer = RealTime(env, self.control_freq)
        return self.pacer

    def wrap(self, env, observer, schedule) -> LiveReward:
        return LiveReward(env, observer, self.feedback, schedule, self.steps_per_event)

    def sac_kwargs(self) -> dict:
        return {"replay_buffer_class": PendingReplayBuffer}

    def callbacks(self, run, progress, label: str) -> list[BaseCallback]:
        self.run = run
        self.log = ApplyFeedback(self, run, progress, label)
        return [self.log]

    # -- rewards -------------------------------------------------------------------------------

    def apply(self, model, events: list[Event]) -> None:
        """Hand decoded events to the replay buffer (and the episode log), in order, each once all its
        transitions are stored (SB3 stores a step's transition after the callbacks of that step)."""
        buffer, log = model.replay_buffer, self.log
        self.decoded.extend(events)
        while self.decoded and buffer.stored(self.decoded[0].event) == self.decoded[0].steps:
            event = self.decoded.popleft()
            buffer.settle(event.event, event.p_error)
            event.settled_at = self.feedback.clock()
            self.events.append(event)
            if log is not None and log.settle(event):  # a training event (not one of the expert demos')
                self.run.tally.add(bool(event.label), event.p_error)

    def drain(self, model) -> None:
        """Wait for every pending reward, each going into the buffer as soon as it is decoded (the robot stands still meanwhile)."""
        while self.feedback.pending:
            self.apply(model, self.feedback.poll())
            time.sleep(0.005)
        if self.decoded:
            raise RuntimeError(f"feedback event {self.decoded[0].event} was decoded but its transitions are not all in the buffer")

    # -- state and results ---------------------------------------------------------------------

    def state(self) -> dict:
        return {"next_event": self.run.env.next_event if self.run else 0, "events": event_rows(self.events)}

    def restore(self, state: dict, env: LiveReward) -> None:
        env.next_event = int(state["next_event"])
        self.events = [Event(**{k: v for k, v in row.items() if k != "latency_s"}) for row in state["events"]]

    def summary(self) -> dict:
        def stats(values, scale=1.0):
            values = np.asarray([v for v in values if v is not None and not math.isnan(v)], dtype=float) * scale
            if not len(values):
                return None
            return {"median": round(float(np.median(values)), 4), "p95": round(float(np.percentile(values, 95)), 4),
                    "max": round(float(values.max()), 4)}

        s = self.stream
        correct = [(e.p_error >= 0.5) == bool(e.label) for e in self.events]
        return {"live": {
            "eeg_stream": s.name, "source_id": s.source_id, "stream_rate_hz": s.rate, "stream_channels": s.channels,
            "simulated_subject": s.simulated, "marker_stream": self.settings.marker_stream,
            "interval_s": self.settings.interval_s, "steps_per_event": self.steps_per_event, "events": len(self.events),
            "event_accuracy": round(float(np.mean(correct)), 4) if correct else None,
            "epoch_window_s": self.feedback.pre.window_s, "filter_lookahead_s": round(s.pad_s, 4),
            "latency_s": stats([e.latency_s for e in self.events]),
            "decode_ms": stats([e.decode_s for e in self.events], 1000.0),
            "preprocess_ms": stats([e.preprocess_s for e in self.events], 1000.0),
            "late_steps": getattr(self, "pacer", None) and self.pacer.late_steps,
            "resume": RESUME_GUARANTEE,
        }}

    def export(self, staging) -> None:
        EVENT_LOG.write(staging / "feedback_events.csv", event_rows(self.events))

    def close(self) -> None:
        self.feedback.close()


class ApplyFeedback(BaseCallback):
    """Applies arriving rewards before each gradient step, and writes episode rows once their rewards are in."""

    def __init__(self, path: LivePath, run, progress, label: str):
        super().__init__()
        self.path, self.run, self.progress, self.label = path, run, progress, label
        self.steps: list[dict] = []  # the episode under way
        self.finished: list[list[dict]] = []  # episodes whose rewards are still pending
        self.waiting: dict[int, list[dict]] = {}  # event -> its step records

    def _on_training_start(self) -> None:
        self.path.drain(self.model)  # the expert demos' feedback, if any

    def _on_step(self) -> bool:
        info = self.locals["infos"][0]
        feedback = info["feedback"]
        record = {"reward": feedback["reward"], "info": info, "feedback": feedback}
        self.steps.append(record)
        self.waiting.setdefault(feedback["event"], []).append(record)
        if self.locals["dones"][0]:
            record["end_step"] = self.num_timesteps
            self.finished.append(self.steps)
            self.steps = []
        try:
            self.path.apply(self.model, self.path.feedback.poll())
            if self.num_timesteps > self.model.learning_starts and self.model.replay_buffer.settled < 1:
                while self.model.replay_buffer.settled < 1:  # SAC's first gradient step needs one rewarded transition
                    self.path.apply(self.model, self.path.feedback.poll())
                    time.sleep(0.005)
        except StreamError as error:
            last = self.run.resume.latest()
            kept = f"its last checkpoint (step {last.step}) is kept" if last else "it has no checkpoint yet"
            raise StreamError(f"{error} at training step {self.num_timesteps}; the run stopped and {kept}: start the stream "
                              "again and rerun the same command to resume.") from None
        return True

    def settle(self, event: Event) -> bool:
        """Fill ``event``'s reward into its steps' records; False when no training step of this run had it."""
        records = self.waiting.pop(event.event, [])
        for record in records:
            feedback = record["feedback"]
            feedback["p_error"] = event.p_error
            feedback["pending"] = False
            record["reward"] = feedback["reward"] = feedback["env_reward"] + feedback["w_hf"] * (1.0 - event.p_error)
        while self.finished and all(not s["feedback"]["pending"] for s in self.finished[0]):
            self._log(self.finished.pop(0))
        return bool(records)

    def _log(self, steps: list[dict]) -> None:
        """The episode's row as a replay run writes it, but with the decoder judged per feedback event."""
        rows = self.run.episodes
        row = episode_row(len(rows) + 1, steps[-1]["end_step"], steps)
        judged = [(s["feedback"]["p_error"], s["feedback"]["event_label"]) for s in steps if "event_label" in s["feedback"]]
        if judged:
            row["mean_p_error"] = float(np.mean([p for p, _ in judged]))
            row["online_accuracy"] = float(np.mean([(p >= 0.5) == bool(label) for p, label in judged]))
        rows.append(row)
        outcome = "success" if row["success"] else "no success"
        self.progress.describe(f"{self.label} ep {row['episode']}: {row['return']:.1f}, {outcome}, {len(judged)} feedback events")
