"""The reference: the same preprocessing steps as `rlihf preprocess`, written as a plain MNE script."""

import sys
from pathlib import Path

import h5py
import mne
import numpy as np

raw_dir, out = Path(sys.argv[1]), Path(sys.argv[2])
with h5py.File(out, "w") as h5:
    for vhdr in sorted(raw_dir.glob("*.vhdr")):
        raw = mne.io.read_raw_brainvision(vhdr, preload=True, verbose="error")
        raw.filter(1.0, 20.0, verbose="error")
        raw.set_eeg_reference("average", verbose="error")
        raw.resample(256.0, method="polyphase", verbose="error")
        events, _ = mne.events_from_annotations(raw, event_id={"Stimulus/S 10": 1, "Stimulus/S 20": 2}, verbose="error")
        epochs = mne.Epochs(raw, events, tmin=0.0, tmax=511 / 256, baseline=None, preload=True, verbose="error")
        group = h5.create_group(vhdr.stem)
        group["X"] = epochs.get_data().astype(np.float32)
        group["y"] = (epochs.events[:, 2] == 2).astype(np.int8)
        group["onset"] = epochs.events[:, 0] - raw.first_samp
