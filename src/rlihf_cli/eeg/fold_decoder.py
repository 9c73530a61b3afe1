"""One leave-one-subject-out fold of the decoder, as the training loop uses it online."""

from __future__ import annotations

import numpy as np
import torch

from rlihf_cli.eeg.eegnet import EEGNet
from rlihf_cli.errors import BadInput


class FoldDecoder:
    """One fold's EEGNet, ready for online use: ``predict_proba(epochs) -> p_error``."""

    def __init__(self, subject: str, model: EEGNet, scale: float, ch_names: list[str]):
        self.subject = subject
        self.model = model.eval()
        self.scale = scale
        self.ch_names = ch_names

    def predict_proba(self, X: np.ndarray) -> np.ndarray:
        """p(error) for ``[batch, channels, times]`` (or one ``[channels, times]``) epochs in volts.

        Uses the network's spatial-first evaluation (``EEGNet.eval_logits``): the same
        function, about 4x faster on one epoch, which is what the training loop asks for at
        every control step.
        """
        X = np.asarray(X)
        if X.ndim == 2:
            X = X[None]
        expected = (len(self.ch_names), self.model.shape.n_times)
        if X.ndim != 3 or X.shape[1:] != expected:
            raise BadInput(f"the decoder for subject {self.subject} expects epochs of {expected[0]} channels x {expected[1]} samples, got shape {X.shape}.")
        x = torch.from_numpy(np.ascontiguousarray(X, dtype=np.float32) * np.float32(self.scale))
        return torch.softmax(self.model.eval_logits(x), dim=1)[:, 1].numpy()
