"""The classic ErrP baseline: shrinkage LDA on windowed means of fronto-central channels.

Features are the mean amplitude (µV) in consecutive windows after feedback onset at
the channels where the ErrP lives; the classifier is linear discriminant analysis with
Ledoit-Wolf shrinkage and equal class priors (Blankertz et al., 2011).
"""

from __future__ import annotations

import numpy as np
from sklearn.discriminant_analysis import LinearDiscriminantAnalysis

FRONTO_CENTRAL = ("Fz", "FC1", "FCz", "FC2", "Cz", "C3", "C4", "CP1", "CP2", "Pz")


def window_means(X: np.ndarray, sfreq: float, tmin: float, tmax: float, window_s: float, channels: list[int]) -> np.ndarray:
    """``[epochs, channels * windows]`` mean amplitudes of ``X`` (``[epochs, channels, times]``)."""
    width = max(1, int(round(window_s * sfreq)))
    start = int(round(tmin * sfreq))
    n_windows = max(1, (min(int(round(tmax * sfreq)), X.shape[-1]) - start) // width)
    picked = X[:, channels, start : start + n_windows * width]
    return picked.reshape(X.shape[0], len(channels), n_windows, width).mean(axis=-1).reshape(X.shape[0], -1)


def lda_channels(ch_names: list[str]) -> list[int]:
    """Indices of the fronto-central channels present (all channels if none of them are)."""
    present = [ch_names.index(c) for c in FRONTO_CENTRAL if c in ch_names]
    return present or list(range(len(ch_names)))


def fit_lda(features: np.ndarray, y: np.ndarray) -> LinearDiscriminantAnalysis:
    return LinearDiscriminantAnalysis(solver="lsqr", shrinkage="auto", priors=[0.5, 0.5]).fit(features, y)
