"""The trainer's side of the live loop: markers out, EEG in, one decoded p(error) per feedback event.

At each feedback event the trainer pushes a marker (``live/markers.py``); the EEG after the
marker's LSL timestamp is read from a ``mne_lsl.stream.StreamLSL`` buffer, preprocessed as
the decoder's epochs were (``live/online.py``) and decoded by the subject's fold. Events
are decoded in the order they happened, each as soon as the stream holds the samples its
epoch needs. A stream that delivers nothing pauses the run with a warning; one that stays
silent past the timeout, or whose samples around an event have a gap or the wrong rate,
stops the run with an error naming the stream: a reward is never made up.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import asdict, dataclass, field

import numpy as np

from rlihf_cli.errors import BadInput
from rlihf_cli.live.lslconfig import lsl
from rlihf_cli.live.markers import Marker, MarkerOutlet
from rlihf_cli.live.online import OnlineEpochs, Preprocessing

SIMULATED_SOURCE = "rlihf-play-eeg"
"""Source ids of the simulated subject's streams start with this: only then do markers carry the label."""
UNIT_SCALE = {"v": 1.0, "volts": 1.0, "volt": 1.0, "mv": 1e-3, "millivolts": 1e-3, "uv": 1e-6, "µv": 1e-6, "microvolts": 1e-6,
              "nv": 1e-9, "nanovolts": 1e-9}
"""Channel unit strings as LSL apps write them, in volts."""
BUFFER_S = 20.0
"""Seconds of EEG the stream's buffer holds: an epoch's segment (about 5.5 s) and the trainer's longest stall
between its onset and its decode. StreamLSL shifts the whole buffer at every chunk, so no more than needed."""
PAUSE_AFTER_S = 1.0
"""Silence of the stream after which the run pauses (with a warning) until samples come again."""


class StreamError(BadInput):
    """The live EEG stream stopped, broke off or changed; the run stops and keeps its last checkpoint."""


@dataclass(frozen=True)
class LiveSettings:
    """The options of ``rlihf train --feedback lsl``."""

    eeg_stream: str | None
    """Name of the LSL EEG stream (an amplifier's app, or ``rlihf play-eeg``)."""
    marker_stream: str = "rlihf-events"
    """Name of the marker stream the trainer publishes."""
    interval_s: float = 2.0
    """Seconds of robot motion per feedback event (one epoch, one decoded reward)."""
    timeout_s: float = 10.0
    """Seconds to wait for the EEG stream (and the simulated subject's marker listener); a stall this long stops the run."""

    def check(self) -> None:
        if not self.eeg_stream:
            raise BadInput("--feedback lsl needs --eeg-stream NAME, the LSL stream of the EEG amplifier (or of rlihf play-eeg).")
        if not self.marker_stream:
            raise BadInput("--marker-stream must name the marker stream, not be empty.")
        if not self.interval_s > 0:
            raise BadInput(f"--feedback-interval must be a positive number of seconds, not {self.interval_s:g}.")
        if not self.timeout_s > 0:
            raise BadInput(f"--stream-timeout must be a positive number of seconds, not {self.timeout_s:g}.")


@dataclass
class Event:
    """One feedback event: the interval of control steps it judges, its marker, and what the decoder made of it."""

    event: int
    step: int  # the training step that ended the interval
    steps: int  # control steps in the interval
    label: int  # the observer's label for the interval (1 error)
    onset: float  # LSL time of the marker
    ready_at: float | None = None  # LSL time its p(error) was decoded
    p_error: float | None = None
    preprocess_s: float | None = None
    decode_s: float | None = None
    settled_at: float | None = None  # LSL time the reward reached the replay buffer

    @property
    def latency_s(self) -> float | None:
        return None if self.settled_at is None else self.settled_at - self.onset


@dataclass
class Stream:
    """What the trainer learned about the EEG stream when it connected."""

    name: str
    source_id: str
    rate: float
    channels: int
    simulated: bool
    unit_scale: float
    pad_s: float = field(default=0.0)


class LiveFeedback:
    """Pushes markers and turns the EEG after each into p(error) with the fold ``decoder``."""

    def __init__(self, settings: LiveSettings, decoder, pre: Preprocessing, run: str, note=lambda text: None):
        self.settings, self.decoder, self.pre, self.run, self.note = settings, decoder, pre, run, note
        self.pending: deque[Event] = deque()
        self.stream = self.markers = self.info = self.online = None
        self.clock = None
        self._newest = -np.inf  # LSL time of the newest sample seen
        self._heard_at = 0.0  # local time it was seen
        self._looked_at = 0.0  # local time of the previous look at the stream

    # -- connecting ----------------------------------------------------------------------------

    def connect(self) -> Stream:
        lib = lsl()
        from mne_lsl.stream import StreamLSL

        self.clock = lib.local_clock
        name, timeout = self.settings.eeg_stream, self.settings.timeout_s
        stream = StreamLSL(bufsize=BUFFER_S, name=name)
        try:
            # no acquisition thread: the trainer pulls samples itself at every look (_newest_time), so that nothing
            # contends for the interpreter while an epoch is decoded; unread samples wait in liblsl's inlet queue
            stream.connect(acquisition_delay=None, processing_flags=("clocksync",), timeout=timeout)
        except RuntimeError as error:
            if " 0 were found" in str(error):
                raise BadInput(f"no LSL stream named {name!r} appeared within {timeout:g} s (--stream-timeout); "
                               "start the amplifier's LSL app or `rlihf play-eeg` first.") from None
            raise BadInput(f"several LSL streams are named {name!r}; stop all but one, or give the amplifier's stream another name.") from None
        try:
            self.info = self._check(stream)
        except BadInput:
            stream.disconnect()
            raise
        self.stream = stream
        self.markers = MarkerOutlet(self.settings.marker_stream)
        if self.info.simulated and not self.markers.wait_for_listener(timeout):
            self.close()
            raise BadInput(f"the simulated subject on LSL stream {name!r} did not subscribe to marker stream "
                           f"{self.settings.marker_stream!r} within {timeout:g} s; start `rlihf play-eeg` with --marker-stream "
                           f"{self.settings.marker_stream}.")
        self._heard_at = self._looked_at = time.monotonic()
        return self.info

    def _check(self, stream) -> Stream:
        sinfo = stream.sinfo
        name, pre = sinfo.name, self.pre
        if sinfo.sfreq == 0:
            raise BadInput(f"LSL stream {name!r} has an irregular sampling rate; EEG needs a regular one.")
        names = sinfo.get_channel_names() or []
        missing = [c for c in pre.ch_names if c not in names]
        if missing:
            shown = ", ".join(missing[:6]) + (", ..." if len(missing) > 6 else "")
            raise BadInput(f"LSL stream {name!r} lacks channel(s) {shown} that the decoder for subject {self.decoder.subject} "
                           f"was trained on (the stream has {len(names)} channels: {', '.join(names[:4])}{', ...' if len(names) > 4 else ''}).")
        self.picks = np.array([names.index(c) for c in pre.ch_names])
        units = sinfo.get_channel_units()
        scale = 1e-6  # EEG apps stream microvolts unless they say otherwise
        if units:
            picked = {str(units[i]).strip().lower() for i in self.picks}
            known = {UNIT_SCALE.get(u) for u in picked}
            if None in known or len(known) != 1:
                raise BadInput(f"LSL stream {name!r} gives its channels in units {', '.join(sorted(picked))}; rlihf reads V, mV, µV or nV, one for all.")
            scale = known.pop()
        self.online = OnlineEpochs(pre, sinfo.sfreq, name)
        return Stream(name, sinfo.source_id, float(sinfo.sfreq), len(names), sinfo.source_id.startswith(SIMULATED_SOURCE),
                      scale, self.online.pad_s)

    # -- events --------------------------------------------------------------------------------

    def push(self, event: int, step: int, steps: int, label: bool) -> Event:
        """A feedback event now: its marker goes out, its epoch is awaited."""
        marker = Marker(self.run, event, step, steps, int(label) if self.info.simulated else None)
        record = Event(event, step, steps, int(label), self.markers.push(marker))
        self.pending.append(record)
        return record

    def poll(self) -> list[Event]:
        """The pending events whose epochs the stream now holds, decoded (oldest first)."""
        newest = self._watch()
        done = []
        while self.pending and newest >= self.online.end_time(self.pending[0].onset) and self._decode(self.pending[0]):
            done.append(self.pending.popleft())
        return done

    def wait(self) -> list[Event]:
        """Every pending event, decoded (the run waits for their epochs)."""
        done = []
        while self.pending:
            done += self.poll()
            if self.pending:
                time.sleep(0.005)
        return done

    def _watch(self) -> float:
        """The LSL time of the newest sample; pauses while the stream is silent and raises once it is lost.

        Time the trainer spent away from the stream (an episode's reset holds the interpreter for
        a second or so, and the acquisition thread cannot fill the buffer meanwhile) does not
        count as the stream's silence."""
        newest, now = self._newest_time(), time.monotonic()
        away, self._looked_at = now - self._looked_at, now
        if newest > self._newest:
            self._newest, self._heard_at = newest, now
            return newest
        if away > 0.25:
            self._heard_at = min(now, self._heard_at + away)
        silent = now - self._heard_at
        if silent < PAUSE_AFTER_S:
            return newest
        name = self.info.name
        self.note(f"EEG stream {name!r}: no samples for {silent:.1f} s; the run is paused until they come again")
        while True:
            time.sleep(0.01)
            newest = self._newest_time()
            if newest > self._newest:
                self.note(f"EEG stream {name!r}: samples again after {time.monotonic() - self._heard_at:.1f} s; the run goes on")
                self._newest, self._heard_at = newest, time.monotonic()
                return newest
            silent = time.monotonic() - self._heard_at
            if silent > self.settings.timeout_s:
                raise StreamError(f"LSL stream {name!r} delivered no samples for {silent:.0f} s (--stream-timeout)")

    def _newest_time(self) -> float:
        if self.stream.connected:
            self.stream.acquire()
        if not self.stream.connected:
            raise StreamError(f"LSL stream {self.info.name!r} disconnected")
        _, times = self.stream.get_data(winsize=0.01)
        return float(times[-1]) if len(times) and times[-1] > 0 else -np.inf

    def _decode(self, event: Event) -> bool:
        """Decode ``event`` if the stream holds its whole segment (False: not yet)."""
        online = self.online
        span = self._newest - online.start_time(event.onset) + 0.5
        data, times = self.stream.get_data(winsize=span)
        problem = online.check_segment(times, event.onset)
        if problem == "short":
            if self._newest - online.end_time(event.onset) < 0.5:
                return False  # a sample or two still to come
            problem = "it is missing samples around the event"
        if problem:
            raise StreamError(f"LSL stream {self.info.name!r} cannot give the epoch of feedback event {event.event}: {problem}")
        tick = time.perf_counter()
        epoch = online.epoch(data[self.picks] * self.info.unit_scale, times, event.onset)
        event.preprocess_s = time.perf_counter() - tick
        tick = time.perf_counter()
        event.p_error = float(self.decoder.predict_proba(epoch[None])[0])
        event.decode_s = time.perf_counter() - tick
        event.ready_at = self.clock()
        return True

    def close(self) -> None:
        if self.markers is not None:
            self.markers.close()
            self.markers = None
        if self.stream is not None:
            self.stream.disconnect()
            self.stream = None


def event_rows(events: list[Event]) -> list[dict]:
    return [asdict(e) | {"latency_s": e.latency_s} for e in events]
