"""A ring buffer for an EEG sample stream, addressed by absolute sample index.

This is the piece a live amplifier would feed: samples arrive in chunks and are written
at their absolute position in the stream, and the decoder asks for the window that
starts at an event's onset. Positions wrap around a fixed-size array, so memory stays
constant over a run of any length; asking for samples that have already been overwritten
(or not yet written) is an error rather than silently wrong data.
"""

from __future__ import annotations

import numpy as np


class RingBuffer:
    """``capacity`` samples of ``n_channels`` float32 channels."""

    def __init__(self, n_channels: int, capacity: int, start: int = 0):
        if capacity < 1 or n_channels < 1:
            raise ValueError("a ring buffer needs at least one channel and one sample of capacity")
        self.capacity = capacity
        self._data = np.zeros((n_channels, capacity), dtype=np.float32)
        self._first = start  # the stream begins here (e.g. when a resumed run picks it up again)
        self.end = start
        """Absolute index one past the newest sample written; the buffer holds ``oldest .. end``."""

    @property
    def oldest(self) -> int:
        return max(self._first, self.end - self.capacity)

    def write(self, start: int, samples: np.ndarray) -> None:
        """Write ``[n_channels, n]`` samples at absolute positions ``start .. start + n``.

        Writing may overlap what is already held (a later event's epoch overwrites the tail
        of an earlier one) but may not leave a gap after the newest sample.
        """
        samples = np.asarray(samples, dtype=np.float32)
        n = samples.shape[1]
        if n > self.capacity:
            raise ValueError(f"cannot write {n} samples into a ring buffer of {self.capacity}")
        if start > self.end or start < self.oldest:
            raise ValueError(f"a write at sample {start} would leave a gap or reach before the buffer (it holds {self.oldest}..{self.end})")
        first = start % self.capacity
        head = min(n, self.capacity - first)
        self._data[:, first : first + head] = samples[:, :head]
        self._data[:, : n - head] = samples[:, head:]
        self.end = max(self.end, start + n)

    def window(self, start: int, length: int) -> np.ndarray:
        """A copy of samples ``start .. start + length`` (``[n_channels, length]``)."""
        if start < self.oldest or start + length > self.end:
            raise ValueError(f"samples {start}..{start + length} are not in the buffer (it holds {self.oldest}..{self.end})")
        first = start % self.capacity
        head = min(length, self.capacity - first)
        return np.concatenate([self._data[:, first : first + head], self._data[:, : length - head]], axis=1)
