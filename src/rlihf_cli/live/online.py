"""Online preprocessing: the epoch after a marker, cut from the live stream and preprocessed as the
decoder's training epochs were (``eeg/preprocess.py``).

Offline, a recording is band-passed with MNE's zero-phase FIR filter, re-referenced and
resampled with the polyphase method before its epochs are cut. Online, the same calls run
on a segment of the stream around each epoch: the segment reaches the FIR filter's half
length and the resampler's neighbourhood beyond both ends of the epoch, so every sample of
the epoch is computed from real samples, exactly as within a whole recording, and no
causal filter (with the phase shift the decoder never saw) is needed. The price is
latency: the segment ends ``pad_s`` after the epoch (1.65 s for the 1 Hz high-pass edge).
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction

import numpy as np

from rlihf_cli.errors import BadInput


@dataclass(frozen=True)
class Preprocessing:
    """What the decoder's training epochs went through, read from the epoch set."""

    ch_names: tuple[str, ...]
    l_freq: float
    h_freq: float
    reference: str
    sfreq: float
    tmin: float
    n_times: int

    @classmethod
    def of_epochs(cls, attrs: dict, where: str) -> "Preprocessing":
        missing = [k for k in ("ch_names", "l_freq", "h_freq", "reference", "sfreq", "tmin", "n_times") if k not in attrs]
        if missing:
            raise BadInput(f"{where} records no {', '.join(missing)}: live feedback needs the preprocessing its epochs went through.")
        return cls(tuple(attrs["ch_names"]), float(attrs["l_freq"]), float(attrs["h_freq"]), str(attrs["reference"]),
                   float(attrs["sfreq"]), float(attrs["tmin"]), int(attrs["n_times"]))

    @property
    def window_s(self) -> float:
        return self.n_times / self.sfreq


class OnlineEpochs:
    """Cuts and preprocesses the decoder's epoch at an onset from a stream at ``stream_rate``."""

    def __init__(self, pre: Preprocessing, stream_rate: float, stream: str):
        import mne

        self.pre, self.rate = pre, float(stream_rate)
        ratio = Fraction(pre.sfreq).limit_denominator(1000) / Fraction(self.rate).limit_denominator(1000)
        if ratio > 1 or abs(float(ratio) * self.rate - pre.sfreq) > 1e-6:
            raise BadInput(f"LSL stream {stream!r} runs at {self.rate:g} Hz; the decoder's epochs are at {pre.sfreq:g} Hz, "
                           f"which cannot be resampled from it (the stream must run at {pre.sfreq:g} Hz or a rational multiple above).")
        if pre.h_freq >= self.rate / 2:
            raise BadInput(f"LSL stream {stream!r} runs at {self.rate:g} Hz, too slow for the decoder's {pre.h_freq:g} Hz low-pass edge.")
        self.up, self.down = ratio.numerator, ratio.denominator
        taps = mne.filter.create_filter(None, self.rate, pre.l_freq, pre.h_freq, verbose="error")
        resampler_half = 0 if self.up == self.down else int(np.ceil(10 * max(self.up, self.down) / self.up))
        self.pad = (len(taps) - 1) // 2 + resampler_half + int(np.ceil(0.05 * self.rate))
        """Samples of the stream needed beyond each end of the epoch."""
        span = int(np.ceil(pre.window_s * self.rate)) + 2 * self.pad + 2
        self.length = -(-span // self.down) * self.down  # a whole number of resampling periods: the ratio stays up/down
        """Samples per segment."""

    @property
    def pad_s(self) -> float:
        return self.pad / self.rate

    def start_time(self, onset: float) -> float:
        """The time from which the segment of the epoch at ``onset`` begins."""
        return onset + self.pre.tmin - self.pad_s

    def end_time(self, onset: float) -> float:
        """The time of the segment's last sample: once the stream holds it, the epoch can be computed."""
        return self.start_time(onset) + (self.length - 1) / self.rate

    def epoch(self, data: np.ndarray, times: np.ndarray, onset: float) -> np.ndarray:
        """The preprocessed ``[channels, n_times]`` epoch (volts) at ``onset``, from ``data`` ``[channels, samples]``
        (volts, the decoder's channels in its order) stamped ``times``, which hold the whole segment."""
        import mne

        pre = self.pre
        first = int(np.searchsorted(times, self.start_time(onset) - 0.5 / self.rate))
        segment = np.asarray(data[:, first : first + self.length], dtype=np.float64)
        x = mne.filter.filter_data(segment, self.rate, pre.l_freq, pre.h_freq, verbose="error")
        if pre.reference == "average":
            x -= x.mean(axis=0, keepdims=True)
        else:
            names = [c.strip() for c in pre.reference.split(",")]
            x -= x[[pre.ch_names.index(c) for c in names]].mean(axis=0, keepdims=True)
        if self.up != self.down:
            x = mne.filter.resample(x, up=self.up, down=self.down, method="polyphase", verbose="error")
        k = int(round((onset + pre.tmin - times[first]) * pre.sfreq))
        return x[:, k : k + pre.n_times]

    def check_segment(self, times: np.ndarray, onset: float) -> str | None:
        """Why the stream's samples around ``onset`` cannot be trusted (a gap, a wrong rate), ``"short"`` while
        the segment is incomplete, or None."""
        first = int(np.searchsorted(times, self.start_time(onset) - 0.5 / self.rate))
        stamps = times[first : first + self.length]
        if len(stamps) < self.length:
            return "short"
        steps = np.diff(stamps)
        worst = float(steps.max())
        if worst > 2.0 / self.rate + 0.025:
            at = float(stamps[int(steps.argmax())])
            return f"its samples have a gap of {1000 * worst:.0f} ms at LSL time {at:.3f}"
        delivered = (len(stamps) - 1) / float(stamps[-1] - stamps[0])
        if abs(delivered - self.rate) > 0.05 * self.rate:
            return f"it delivers {delivered:.1f} Hz, not its nominal {self.rate:g} Hz"
        return None
