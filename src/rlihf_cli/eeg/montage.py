"""The 32-channel actiChamp layout (10-20 names) and its electrode positions."""

from __future__ import annotations

from functools import lru_cache

import numpy as np

ACTICHAMP_32 = (
    "Fp1", "Fp2", "F7", "F3", "Fz", "F4", "F8", "FC5", "FC1", "FCz", "FC2", "FC6",
    "T7", "C3", "Cz", "C4", "T8", "TP9", "CP5", "CP1", "CP2", "CP6", "TP10",
    "P7", "P3", "Pz", "P4", "P8", "POz", "O1", "Oz", "O2",
)  # fmt: skip


@lru_cache(maxsize=None)
def standard_positions() -> dict[str, np.ndarray]:
    """Head-frame positions in metres of MNE's standard 10-20 montage, by channel name."""
    import mne

    return dict(mne.channels.make_standard_montage("standard_1020").get_positions()["ch_pos"])


def positions(ch_names: tuple[str, ...] | list[str]) -> np.ndarray:
    """``[n_channels, 3]`` positions (metres) for the given channel names."""
    table = standard_positions()
    return np.array([table[name] for name in ch_names])
