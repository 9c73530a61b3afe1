"""The pretrain-decoder stage's settings and the identity of its artefact, apart from torch.

Kept out of ``decoder.py`` so that reading a protocol or planning a sweep (which compute the
decoder's key) does not import torch and scikit-learn.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import TYPE_CHECKING

from rlihf_cli.errors import BadInput

if TYPE_CHECKING:
    from rlihf_cli.eeg.eegnet import EEGNetShape


@dataclass(frozen=True)
class DecoderConfig:
    """Options of ``rlihf pretrain-decoder`` that shape the result (all in the artefact key)."""

    F1: int = 8  # EEGNet temporal filters
    D: int = 2  # spatial filters per temporal filter
    F2: int = 16  # separable-convolution filters
    kernel_length: int | None = None  # temporal kernel in samples; None: half the sampling rate
    separable_length: int = 16  # separable-convolution kernel, samples
    dropout: float = 0.25  # dropout rate (0.25: the paper's cross-subject setting)
    max_epochs: int = 30  # training epochs at most
    patience: int = 5  # stop after this many epochs without a lower validation loss
    batch_size: int = 64
    lr: float = 1e-3  # Adam learning rate
    val_fraction: float = 0.15  # share of the training subjects' epochs held out for early stopping
    seed: int = 0
    scale: float = 1e6  # volts -> microvolts before the network
    subjects: tuple[str, ...] | None = None  # folds to run (held-out subjects); None: every subject
    lda_tmin: float = 0.1  # LDA feature window start after onset, s
    lda_tmax: float = 0.8  # LDA feature window end, s
    lda_window: float = 0.05  # width of each windowed mean, s

    def check(self) -> None:
        for name in ("F1", "D", "F2", "separable_length", "max_epochs", "batch_size"):
            if getattr(self, name) < 1:
                raise BadInput(f"--{name.lower().replace('_', '-')} {getattr(self, name)} must be at least 1.")
        if self.kernel_length is not None and self.kernel_length < 1:
            raise BadInput(f"--kernel-length {self.kernel_length} must be at least 1 sample.")
        if not 0 <= self.dropout < 1:
            raise BadInput(f"--dropout {self.dropout} must be in [0, 1).")
        if not 0 < self.val_fraction < 0.5:
            raise BadInput(f"--val-fraction {self.val_fraction} must be in (0, 0.5).")
        if self.lr <= 0:
            raise BadInput(f"--lr {self.lr} must be positive.")
        if self.patience < 1:
            raise BadInput(f"--patience {self.patience} must be at least 1 epoch.")

    def shape(self, n_channels: int, n_times: int, sfreq: float) -> "EEGNetShape":
        from rlihf_cli.eeg.eegnet import EEGNetShape

        return EEGNetShape(
            n_channels=n_channels,
            n_times=n_times,
            F1=self.F1,
            D=self.D,
            F2=self.F2,
            kernel_length=self.kernel_length or int(round(sfreq / 2)),
            separable_length=self.separable_length,
            dropout=self.dropout,
        )


def identity(config: DecoderConfig, epochs_key: str) -> tuple[dict, dict[str, str]]:
    """The config and inputs that name the Decoder artefact (``rlihf sweep`` plans with them too)."""
    return asdict(config) | {"architecture": "EEGNet (Lawhern et al. 2018)"}, {"epochs": epochs_key}
