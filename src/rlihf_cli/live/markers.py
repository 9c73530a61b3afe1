"""The trainer's marker stream: one LSL string sample per feedback event.

A marker is a JSON object: the run's key (its first 12 characters), the event's index, the
training step that ended its interval, how many control steps the interval had, and, only
when the EEG comes from a simulated subject, the observer's label for the interval
(``label``: 1 error, 0 correct) so that the subject can answer with an epoch of that class.
The marker's LSL timestamp is the event's onset: the EEG epoch after it holds the response.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass

from rlihf_cli.live.lslconfig import lsl

MARKER_TYPE = "Markers"


@dataclass(frozen=True)
class Marker:
    run: str
    event: int
    step: int
    steps: int
    label: int | None = None

    def encode(self) -> str:
        fields = {k: v for k, v in asdict(self).items() if v is not None}
        return json.dumps(fields, separators=(",", ":"), sort_keys=True)

    @classmethod
    def decode(cls, text: str) -> "Marker":
        fields = json.loads(text)
        return cls(str(fields["run"]), int(fields["event"]), int(fields["step"]), int(fields["steps"]),
                   None if fields.get("label") is None else int(fields["label"]))


class MarkerOutlet:
    """The trainer's side: an irregular-rate LSL string stream named ``name``."""

    def __init__(self, name: str):
        lib = lsl()
        self.name = name
        info = lib.StreamInfo(name, MARKER_TYPE, 1, 0.0, "string", source_id=name)
        self.outlet = lib.StreamOutlet(info)
        self.clock = lib.local_clock

    def wait_for_listener(self, timeout: float) -> bool:
        return bool(self.outlet.wait_for_consumers(timeout))

    def push(self, marker: Marker) -> float:
        """Push ``marker`` stamped now; returns its LSL timestamp."""
        stamp = self.clock()
        self.outlet.push_sample([marker.encode()], timestamp=stamp)
        return stamp

    def close(self) -> None:
        del self.outlet


class MarkerInlet:
    """The listening side (``play-eeg``): the markers of the stream ``name``, in the listener's clock."""

    def __init__(self, name: str, timeout: float):
        lib = lsl()
        found = lib.resolve_streams(timeout=timeout, name=name, stype=MARKER_TYPE)
        if not found:
            raise TimeoutError(f"no LSL marker stream named {name!r}")
        self.inlet = lib.StreamInlet(found[0], processing_flags=("clocksync",))
        self.inlet.open_stream(timeout=timeout)

    def pull(self) -> list[tuple[float, Marker]]:
        """The markers that arrived since the last call, with their timestamps."""
        samples, stamps = self.inlet.pull_chunk(timeout=0.0)
        return [(float(t), Marker.decode(s[0])) for s, t in zip(samples, stamps)]

    def close(self) -> None:
        self.inlet.close_stream()
        del self.inlet
