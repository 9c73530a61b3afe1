"""``rlihf play-eeg``: a simulated subject that speaks LSL as an amplifier's app does.

It streams continuous EEG at the epoch set's channels (in µV, as EEG apps do) at a chosen
rate, and listens to the trainer's marker stream. At each marker it plays an epoch of the
class the marker's label names, drawn from the subject's recorded epochs (without
replacement until a class's pool is used up, then reshuffled; seeded), from the marker's
LSL time on: the epoch's samples replace the stream's, since a recorded epoch already holds
the subject's background EEG; a later epoch overwrites the tail of an earlier one. Between
epochs the stream carries a synthetic background: 1/f noise in the epoch set's band at the
level of the subject's epochs, channel by channel. Epochs are resampled to the stream's rate
with the polyphase method.

Samples are pushed ``lag_s`` behind real time and stamped with their own times, as an
amplifier's app stamps acquisition times, so that a marker that arrives within the lag is
played exactly at its timestamp; a later one is played at the first sample not yet sent
and counted as late.
"""

from __future__ import annotations

import json
import math
import signal
import time
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path

import numpy as np

from rlihf_cli.errors import BadInput
from rlihf_cli.live.feedback import SIMULATED_SOURCE
from rlihf_cli.live.lslconfig import lsl
from rlihf_cli.live.markers import MarkerInlet
from rlihf_cli.rl.feedback import EpochSampler


@dataclass(frozen=True)
class PlayerConfig:
    stream_name: str = "rlihf-eeg"
    marker_stream: str = "rlihf-events"
    sfreq: float | None = None
    """Stream rate in Hz; None: the epoch set's."""
    seed: int = 0
    lag_s: float = 0.1
    chunk_s: float = 0.02
    duration_s: float | None = None
    drop_channels: tuple[str, ...] = ()
    log: Path | None = None
    """JSON lines, one per marker: the epoch played for it and when."""
    record: Path | None = None
    """An .npz of every sample pushed (µV) and its timestamp."""


@dataclass
class PlayerStats:
    markers: int = 0
    late: int = 0
    unlabelled: int = 0
    played: dict = field(default_factory=lambda: {0: 0, 1: 0})
    samples: int = 0


def resampling(stream_rate: float, epoch_rate: float) -> tuple[int, int]:
    ratio = Fraction(stream_rate).limit_denominator(1000) / Fraction(epoch_rate).limit_denominator(1000)
    if abs(float(ratio) * epoch_rate - stream_rate) > 1e-6 or max(ratio.numerator, ratio.denominator) > 1000:
        raise BadInput(f"--sfreq {stream_rate:g} Hz is no simple rational multiple of the epochs' {epoch_rate:g} Hz.")
    return ratio.numerator, ratio.denominator


def synthetic_background(rng: np.random.Generator, level: np.ndarray, rate: float, band: tuple[float, float], seconds: float = 30.0) -> np.ndarray:
    """``[channels, samples]`` of 1/f noise limited to ``band`` (Hz), each channel at its ``level`` (s.d., volts)."""
    n = int(round(seconds * rate))
    spectrum = np.fft.rfft(rng.standard_normal((len(level), n)), axis=-1)
    f = np.fft.rfftfreq(n, 1.0 / rate)
    spectrum *= np.where((f >= band[0]) & (f <= band[1]), 1.0 / np.sqrt(np.maximum(f, 1e-3)), 0.0)
    noise = np.fft.irfft(spectrum, n=n, axis=-1)
    return noise / noise.std(axis=-1, keepdims=True) * level[:, None]


class SimulatedSubject:
    def __init__(self, X: np.ndarray, y: np.ndarray, ch_names: list[str], epoch_rate: float, subject: str, band: tuple[float, float],
                 config: PlayerConfig):
        unknown = [c for c in config.drop_channels if c not in ch_names]
        if unknown:
            raise BadInput(f"--drop-channel {', '.join(unknown)}: not among the epoch set's channels ({', '.join(ch_names[:4])}, ...).")
        self.config, self.subject = config, subject
        self.keep = [i for i, c in enumerate(ch_names) if c not in config.drop_channels]
        self.ch_names = [ch_names[i] for i in self.keep]
        self.X, self.y = np.asarray(X, dtype=np.float32)[:, self.keep], np.asarray(y)
        self.rate = float(config.sfreq or epoch_rate)
        self.up, self.down = resampling(self.rate, epoch_rate)
        self.sampler = EpochSampler(self.y, seed=config.seed)
        rng = np.random.default_rng([config.seed, 7])
        level = self.X.std(axis=(0, 2)).astype(np.float64)
        self.background = synthetic_background(rng, level, self.rate, (band[0], min(band[1], 0.45 * self.rate)))
        self._resampled: dict[int, np.ndarray] = {}
        self.stats = PlayerStats()
        self._stop = False

    def epoch(self, index: int) -> np.ndarray:
        """Epoch ``index`` at the stream's rate (volts)."""
        if index not in self._resampled:
            from scipy.signal import resample_poly

            x = self.X[index].astype(np.float64)
            self._resampled[index] = x if self.up == self.down else resample_poly(x, self.up, self.down, axis=-1)
        return self._resampled[index]

    def stop(self, *_) -> None:
        self._stop = True

    def run(self, note=lambda text: None) -> PlayerStats:
        lib = lsl()
        config = self.config
        info = lib.StreamInfo(config.stream_name, "EEG", len(self.ch_names), self.rate, "float32",
                              source_id=f"{SIMULATED_SOURCE}-{self.subject}")
        info.set_channel_names(self.ch_names)
        info.set_channel_types("eeg")
        info.set_channel_units("microvolts")
        outlet = lib.StreamOutlet(info, chunk_size=max(1, int(self.rate * config.chunk_s)))
        clock = lib.local_clock
        start = clock()
        ends = None if config.duration_s is None else start + config.duration_s
        markers = None
        pushed = 0  # index of the next sample to send
        playing: list[tuple[int, np.ndarray]] = []
        log = open(config.log, "a") if config.log else None
        recorded: list[np.ndarray] = []
        looked = -math.inf
        note(f"streaming {len(self.ch_names)} channels at {self.rate:g} Hz as LSL stream {config.stream_name!r}; "
             f"listening for markers on {config.marker_stream!r}")
        try:
            while not self._stop and (ends is None or clock() < ends):
                if markers is None and time.monotonic() - looked > 0.5:
                    looked = time.monotonic()
                    try:
                        markers = MarkerInlet(config.marker_stream, timeout=0.05)
                        note(f"subscribed to marker stream {config.marker_stream!r}")
                    except TimeoutError:
                        pass
                try:
                    arrived = markers.pull() if markers is not None else []
                except Exception:  # the trainer went away for good: look for its marker stream again
                    markers.close()
                    markers, arrived = None, []
                for stamp, marker in arrived:
                    first = int(round((stamp - start) * self.rate))  # the sample nearest the marker, as epochs are cut
                    late = first < pushed
                    first = max(first, pushed)
                    self.stats.markers += 1
                    self.stats.late += late
                    if marker.label is None:
                        self.stats.unlabelled += 1
                        continue
                    index = self.sampler.draw(bool(marker.label))
                    self.stats.played[marker.label] += 1
                    playing.append((first, self.epoch(index)))
                    if log:
                        log.write(json.dumps({"event": marker.event, "run": marker.run, "step": marker.step, "label": marker.label,
                                              "epoch": index, "marker_time": stamp, "start_time": start + first / self.rate,
                                              "late": late}) + "\n")
                        log.flush()
                due = int(math.floor((clock() - config.lag_s - start) * self.rate)) + 1
                if due > pushed:
                    block = self._block(pushed, due, playing)
                    times = start + np.arange(pushed, due) / self.rate
                    data = np.ascontiguousarray((block * 1e6).T, dtype=np.float32)
                    if len(data) == 1:
                        outlet.push_sample(data[0], timestamp=float(times[0]))
                    else:
                        outlet.push_chunk(data, timestamp=times)
                    if config.record:
                        recorded.append(np.column_stack([times, data.astype(np.float64)]))
                    pushed = due
                    self.stats.samples = pushed
                    playing = [(s, x) for s, x in playing if s + x.shape[1] > pushed]
                time.sleep(config.chunk_s)
        finally:
            if log:
                log.close()
            if config.record and recorded:
                table = np.concatenate(recorded)
                np.savez(config.record, times=table[:, 0], data=table[:, 1:].astype(np.float32), ch_names=np.array(self.ch_names),
                         sfreq=self.rate)
            if markers is not None:
                markers.close()
            del outlet
        return self.stats

    def _block(self, a: int, b: int, playing: list[tuple[int, np.ndarray]]) -> np.ndarray:
        """Samples ``a .. b`` of the stream (volts): background, then each playing epoch over it in the order they began."""
        n = self.background.shape[1]
        idx = np.arange(a, b) % n
        block = self.background[:, idx].copy()
        for first, x in playing:
            s, e = max(first, a), min(first + x.shape[1], b)
            if s < e:
                block[:, s - a : e - a] = x[:, s - first : e - first]
        return block


def play(epochs, subject: str, config: PlayerConfig, note=lambda text: None) -> PlayerStats:
    """Stream subject ``subject`` of the EpochSet ``epochs`` until stopped (SIGINT, SIGTERM) or ``duration_s``."""
    from rlihf_cli.artefacts import match_subject

    subject = match_subject(subject, epochs.subjects, f"--subject: epoch set {epochs.key[:12]}")
    attrs = epochs.attrs
    data = epochs.subject(subject)
    band = (float(attrs.get("l_freq", 1.0)), float(attrs.get("h_freq", 20.0)))
    if config.sfreq is not None and config.sfreq <= 0:
        raise BadInput(f"--sfreq must be a positive rate in Hz, not {config.sfreq:g}.")
    player = SimulatedSubject(data.X, data.y, list(attrs["ch_names"]), float(attrs["sfreq"]), subject, band, config)
    signal.signal(signal.SIGTERM, player.stop)
    signal.signal(signal.SIGINT, player.stop)
    return player.run(note)
