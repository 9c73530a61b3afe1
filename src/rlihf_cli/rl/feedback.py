"""The EEG feedback path of RLIHF: observer label -> recorded epoch -> ring buffer -> decoder -> reward.

Per control step the simulated observer labels the motion error or correct; an epoch of
that class is drawn from the subject's own recorded epochs; its samples are written into
the EEG stream (a ring buffer on the 256 Hz sample clock) at the event's onset, which
advances in step with the 20 Hz control clock; the 2 s window at the onset is cut from the
stream and handed to the subject's leave-one-subject-out decoder; ``r_hf = 1 - p_error``.

Replaying recorded epochs (as the thesis does) hands the decoder the window at once; a live
amplifier would deliver it 2 s after the event, and the reward of a step would arrive that
much later. Successive events are 50 ms apart but their epochs last 2 s, so each event's
epoch overwrites the tail of the previous one in the stream.

Because the decoder is fixed during training, its output for a stored epoch never changes:
:class:`LookupFeedback` precomputes it once per epoch with the same one-epoch call and
gives identical rewards, faster. Streaming is the default.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rlihf_cli.eeg.streaming import RingBuffer

FEEDBACK_MODES = ("streaming", "lookup", "lsl")  # lsl: live EEG, rlihf_cli/live/
SCHEDULES = ("constant", "linear")


class EpochSampler:
    """Epoch indices of a class from the subject's pool: without replacement until the pool
    is used up, then reshuffled (seeded)."""

    def __init__(self, labels: np.ndarray, seed: int):
        labels = np.asarray(labels)
        self.rng = np.random.default_rng(seed)
        self.pools = {label: np.flatnonzero(labels == label) for label in (0, 1)}
        for label, pool in self.pools.items():
            if len(pool) == 0:
                raise ValueError(f"the subject has no {'error' if label else 'correct'} epochs to draw from")
        self.queues = {label: self.rng.permutation(pool) for label, pool in self.pools.items()}
        self.position = {0: 0, 1: 0}

    def draw(self, error: bool) -> int:
        label = int(error)
        if self.position[label] == len(self.queues[label]):
            self.queues[label] = self.rng.permutation(self.pools[label])
            self.position[label] = 0
        index = int(self.queues[label][self.position[label]])
        self.position[label] += 1
        return index

    def state(self) -> dict:
        return {
            "rng": self.rng.bit_generator.state,
            "queues": {str(k): v.tolist() for k, v in self.queues.items()},
            "position": {str(k): v for k, v in self.position.items()},
        }

    def restore(self, state: dict) -> None:
        self.rng.bit_generator.state = state["rng"]
        self.queues = {int(k): np.asarray(v, dtype=np.int64) for k, v in state["queues"].items()}
        self.position = {int(k): int(v) for k, v in state["position"].items()}


class StreamingFeedback:
    """p(error) of the epoch shown at each control step, read back out of the EEG stream."""

    def __init__(self, epochs: np.ndarray, decoder, sfreq: float, control_freq: float):
        self.epochs = np.asarray(epochs, dtype=np.float32)
        self.decoder = decoder
        self.samples_per_step = sfreq / control_freq
        self.n_times = self.epochs.shape[2]
        self.buffer = RingBuffer(self.epochs.shape[1], capacity=4 * self.n_times)
        self.events = 0

    def onset(self, event: int) -> int:
        """The sample at which control step ``event`` happens on the EEG clock."""
        return int(round(event * self.samples_per_step))

    def window(self, index: int) -> np.ndarray:
        """Stream epoch ``index`` at the next event's onset and cut the decoder's window there."""
        onset = self.onset(self.events)
        self.buffer.write(onset, self.epochs[index])
        self.events += 1
        return self.buffer.window(onset, self.n_times)

    def p_error(self, index: int) -> float:
        return float(self.decoder.predict_proba(self.window(index)[None])[0])

    def state(self) -> dict:
        return {"events": self.events}

    def restore(self, state: dict) -> None:
        # the buffer restarts empty at the restored clock: every window is written before it is read
        self.events = int(state["events"])
        self.buffer = RingBuffer(self.epochs.shape[1], self.buffer.capacity, start=self.onset(self.events))


class LookupFeedback:
    """The same probabilities, computed once per stored epoch with the same one-epoch call."""

    def __init__(self, epochs: np.ndarray, decoder):
        epochs = np.asarray(epochs, dtype=np.float32)
        self.table = np.array([float(decoder.predict_proba(np.ascontiguousarray(x)[None])[0]) for x in epochs])

    def p_error(self, index: int) -> float:
        return float(self.table[index])

    def state(self) -> dict:
        return {}

    def restore(self, state: dict) -> None:
        pass


class FeedbackTally:
    """Running counts of the decoder's online judgements against the observer's labels."""

    def __init__(self, counts: dict | None = None):
        self.counts = counts or {"tp": 0, "tn": 0, "fp": 0, "fn": 0, "p_sum_error": 0.0, "p_sum_correct": 0.0}

    def add(self, error: bool, p_error: float) -> None:
        predicted = p_error >= 0.5
        self.counts[{(True, True): "tp", (False, False): "tn", (False, True): "fp", (True, False): "fn"}[(error, predicted)]] += 1
        self.counts["p_sum_error" if error else "p_sum_correct"] += p_error

    def summary(self) -> dict:
        c = self.counts
        n_error, n_correct = c["tp"] + c["fn"], c["tn"] + c["fp"]
        total = n_error + n_correct

        def ratio(a, b):
            return round(a / b, 4) if b else None

        return {
            "steps": total,
            "online_accuracy": ratio(c["tp"] + c["tn"], total),
            "online_balanced_accuracy": round((c["tp"] / n_error + c["tn"] / n_correct) / 2, 4) if n_error and n_correct else None,
            "mean_p_error_on_error_steps": ratio(c["p_sum_error"], n_error),
            "mean_p_error_on_correct_steps": ratio(c["p_sum_correct"], n_correct),
            "error_steps": n_error,
            "correct_steps": n_correct,
            **{k: c[k] for k in ("tp", "tn", "fp", "fn")},
        }


@dataclass(frozen=True)
class WeightSchedule:
    """w_hf over training: ``constant`` at ``start``, or ``linear`` from ``start`` to ``end`` over ``steps``."""

    kind: str
    start: float
    end: float
    steps: int

    def __call__(self, step: int) -> float:
        if self.kind == "constant" or self.steps <= 0:
            return self.start
        return self.start + (self.end - self.start) * min(1.0, step / self.steps)
