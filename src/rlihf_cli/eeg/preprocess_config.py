"""The options of ``rlihf preprocess`` (kept apart from the stage so that the CLI reads its defaults without MNE)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rlihf_cli.eeg.spec import SYNTHETIC_SPEC, DatasetSpec
from rlihf_cli.errors import BadInput


@dataclass(frozen=True)
class PreprocessConfig:
    """Options of ``rlihf preprocess`` (the thesis's values are the defaults)."""

    l_freq: float = 1.0  # band-pass low edge, Hz
    h_freq: float = 20.0  # band-pass high edge, Hz
    reference: str = "average"  # 'average', or channel name(s), comma-separated
    sfreq: float = 256.0  # rate after resampling (polyphase), Hz
    tmin: float = 0.0  # epoch start relative to feedback onset, s
    tmax: float = 2.0  # epoch end relative to feedback onset (exclusive), s
    reject_uv: float | None = None  # drop epochs whose peak-to-peak amplitude exceeds this, µV
    spec: DatasetSpec = field(default=SYNTHETIC_SPEC)

    @property
    def n_times(self) -> int:
        return int(round((self.tmax - self.tmin) * self.sfreq))

    @property
    def reference_channels(self) -> str | list[str]:
        return "average" if self.reference == "average" else [c.strip() for c in self.reference.split(",") if c.strip()]

    def check(self) -> None:
        if not 0 < self.l_freq < self.h_freq:
            raise BadInput(f"--l-freq {self.l_freq} and --h-freq {self.h_freq} must satisfy 0 < l-freq < h-freq.")
        if self.h_freq >= self.sfreq / 2:
            raise BadInput(f"--h-freq {self.h_freq} Hz must be below the Nyquist frequency of --sfreq {self.sfreq} Hz.")
        if self.n_times < 2:
            raise BadInput(f"--tmin {self.tmin} and --tmax {self.tmax} give an epoch shorter than two samples.")
        if self.reject_uv is not None and self.reject_uv <= 0:
            raise BadInput(f"--reject-uv {self.reject_uv} must be a positive amplitude in µV.")
        if not self.reference_channels:
            raise BadInput("--reference is empty; give 'average' or channel names.")

    def to_config(self) -> dict[str, Any]:
        return {
            "l_freq": self.l_freq,
            "h_freq": self.h_freq,
            "filter": "mne-fir-firwin-zero-phase",
            "reference": self.reference,
            "sfreq": self.sfreq,
            "resample": "polyphase",
            "tmin": self.tmin,
            "tmax": self.tmax,
            "n_times": self.n_times,
            "baseline": None,
            "reject_uv": self.reject_uv,
            "spec": self.spec.to_config(),
        }
