"""The synthetic cohort: deterministic, readable by MNE as BrainVision, and carrying an ErrP."""

from __future__ import annotations

import json
import re

import mne
import numpy as np

from rlihf_cli.eeg.montage import ACTICHAMP_32, positions
from rlihf_cli.eeg.preprocess import run
from rlihf_cli.eeg.preprocess_config import PreprocessConfig
from rlihf_cli.eeg.synth import SynthConfig, synthesise_cohort
from rlihf_cli.store import Store


def _bytes_of(directory):
    return {p.name: p.read_bytes() for p in sorted(directory.iterdir())}


def test_same_seed_identical_bytes_other_seed_differs(tmp_path):
    config = SynthConfig(subjects=2, minutes=0.5, seed=11)
    synthesise_cohort(tmp_path / "a", config)
    synthesise_cohort(tmp_path / "b", config)
    synthesise_cohort(tmp_path / "c", SynthConfig(subjects=2, minutes=0.5, seed=12))
    a, b, c = _bytes_of(tmp_path / "a"), _bytes_of(tmp_path / "b"), _bytes_of(tmp_path / "c")
    assert sorted(a) == ["ground_truth.json"] + [f"sub-0{i}.{e}" for i in (1, 2) for e in ("eeg", "vhdr", "vmrk")]
    assert a == b
    assert a["sub-01.eeg"] != c["sub-01.eeg"]


def test_a_subject_does_not_depend_on_cohort_size(tmp_path):
    synthesise_cohort(tmp_path / "one", SynthConfig(subjects=1, minutes=0.5, seed=5))
    synthesise_cohort(tmp_path / "two", SynthConfig(subjects=2, minutes=0.5, seed=5))
    assert (tmp_path / "one" / "sub-01.eeg").read_bytes() == (tmp_path / "two" / "sub-01.eeg").read_bytes()


def test_mne_reads_the_recording_as_written(tiny_cohort_master):
    truth = json.loads((tiny_cohort_master / "ground_truth.json").read_text())
    assert truth["config"] == {"subjects": 3, "minutes": 2.0, "seed": 3, "sfreq": 1000.0}
    raw = mne.io.read_raw_brainvision(tiny_cohort_master / "sub-02.vhdr", preload=True, verbose="error")
    assert raw.ch_names == list(ACTICHAMP_32)
    assert raw.info["sfreq"] == 1000.0 and raw.n_times == 120_000
    assert set(raw.get_channel_types()) == {"eeg"}
    # electrode positions round-trip through the [Coordinates] section
    pos = raw.get_montage().get_positions()["ch_pos"]
    np.testing.assert_allclose(np.array([pos[c] for c in ACTICHAMP_32]), positions(ACTICHAMP_32), atol=1e-6)
    # microvolts on disk, volts in MNE: the raw float32 samples equal MNE's data times 1e6
    on_disk = np.fromfile(tiny_cohort_master / "sub-02.eeg", dtype="<f4").reshape(-1, 32).T
    np.testing.assert_allclose(raw.get_data() * 1e6, on_disk, rtol=1e-6, atol=1e-4)
    assert 5.0 < np.median(on_disk.std(axis=1)) < 200.0  # EEG-sized, in µV

    subject = truth["subjects"][1]
    descriptions = list(raw.annotations.description)
    assert descriptions.count("Stimulus/S 20") == subject["n_error"]
    assert descriptions.count("Stimulus/S 10") == subject["n_trials"] - subject["n_error"]
    assert descriptions.count("Stimulus/S  1") == subject["n_trials"]
    assert 0.15 <= subject["n_error"] / subject["n_trials"] <= 0.35
    vmrk = (tiny_cohort_master / "sub-02.vmrk").read_text()
    assert re.search(r"^Mk1=New Segment,,1,1,0,\d{20}$", vmrk, re.M)


def test_line_noise_alpha_and_blinks_are_where_they_belong(tiny_cohort_master):
    raw = mne.io.read_raw_brainvision(tiny_cohort_master / "sub-01.vhdr", preload=True, verbose="error")
    psd = raw.compute_psd(fmin=1, fmax=100, verbose="error")
    freqs, power = psd.freqs, psd.get_data()
    at = lambda f: np.argmin(np.abs(freqs - f))  # noqa: E731
    ch = raw.ch_names.index
    assert power[:, at(50)].mean() > 5 * power[:, at(45)].mean()  # mains peak
    alpha = power[:, (freqs >= 8) & (freqs <= 12)].mean(axis=1)
    assert alpha[ch("Oz")] > 2 * alpha[ch("Fz")]  # posterior alpha
    assert power[ch("Cz"), at(4)] > power[ch("Cz"), at(30)]  # 1/f background
    p2p = np.ptp(raw.filter(1.0, 20.0, verbose="error").get_data(), axis=1)
    assert p2p[ch("Fp1")] > 1.5 * p2p[ch("Oz")]  # blinks dominate frontal channels


def test_errp_present_in_error_minus_correct_at_fcz(tmp_path):
    synthesise_cohort(tmp_path / "raw", SynthConfig(subjects=2, minutes=5.0, seed=0))
    epochs = run(PreprocessConfig(), tmp_path / "raw", Store(tmp_path / "store"))
    fcz = epochs.attrs["ch_names"].index("FCz")
    subjects = [epochs.subject(s) for s in epochs.subjects]
    X = np.concatenate([s.X[:, fcz] for s in subjects]) * 1e6
    y = np.concatenate([s.y for s in subjects])
    diff = X[y == 1].mean(axis=0) - X[y == 0].mean(axis=0)
    t = np.arange(diff.size) / epochs.attrs["sfreq"]
    late_sd = diff[t > 1.0].std()  # no ErrP after 1 s: the residual noise level
    negative, positive = diff[(t >= 0.2) & (t <= 0.3)].min(), diff[(t >= 0.3) & (t <= 0.45)].max()
    assert negative < -2 * late_sd and negative < -1.0
    assert positive > 2 * late_sd and positive > 1.0
    assert 0.2 <= t[np.argmin(np.where((t >= 0.15) & (t <= 0.3), diff, np.inf))] <= 0.3


def test_interrupted_synthesis_keeps_finished_subjects(tmp_path):
    config = SynthConfig(subjects=3, minutes=0.5, seed=8)
    synthesise_cohort(tmp_path / "whole", config)

    def stop_after_first(truth):
        raise KeyboardInterrupt

    partial = tmp_path / "partial"
    try:
        synthesise_cohort(partial, config, on_subject=stop_after_first)
    except KeyboardInterrupt:
        pass
    recorded = json.loads((partial / "ground_truth.json").read_text())
    assert recorded["complete"] is False and [s["subject"] for s in recorded["subjects"]] == ["01"]
    first_written = (partial / "sub-01.eeg").stat().st_mtime_ns

    synthesise_cohort(partial, config)
    assert (partial / "sub-01.eeg").stat().st_mtime_ns == first_written  # kept, not redone
    assert _bytes_of(partial) == _bytes_of(tmp_path / "whole")
