"""Shared fixtures: a tiny synthetic cohort, written once per test session."""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

import pytest

from rlihf_cli.eeg.synth import SynthConfig, synthesise_cohort

TINY = SynthConfig(subjects=3, minutes=2.0, seed=3)


@pytest.fixture(scope="session")
def tiny_cohort_master(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("cohort") / "raw"
    synthesise_cohort(out, TINY)
    return out


@pytest.fixture
def tiny_cohort(tiny_cohort_master, tmp_path) -> Path:
    """A private copy of the tiny cohort that a test may damage."""
    copy = tmp_path / "raw"
    shutil.copytree(tiny_cohort_master, copy)
    return copy


@pytest.fixture
def cli(capsys, monkeypatch):
    """Run ``rlihf ARGS...`` in-process; returns (exit code, stdout, stderr)."""
    from rlihf_cli.cli import main

    def run(*args: str) -> tuple[int, str, str]:
        capsys.readouterr()
        monkeypatch.setattr(sys, "argv", ["rlihf", *map(str, args)])
        try:
            main()
            code = 0
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
        out, err = capsys.readouterr()
        return code, out, err

    return run


def store_epochset(store, cohort: dict, sfreq: float, ch_names: list[str], tag: str = "test", extra_attrs: dict | None = None):
    """Put hand-made epochs ``{subject: (X volts, y)}`` into ``store`` as an EpochSet artefact
    (``extra_attrs``: more of the set's attributes, such as the preprocessing the live path repeats)."""
    import numpy as np

    from rlihf_cli.artefacts import EpochSet, SubjectEpochs

    n_times = next(iter(cohort.values()))[0].shape[-1]
    attrs = {"sfreq": sfreq, "ch_names": ch_names, "n_times": n_times, "tmin": 0.0, "tmax": n_times / sfreq, "unit": "V"} | (extra_attrs or {})
    parts = [
        SubjectEpochs(subject=s, X=X.astype(np.float32), y=y.astype(np.int8), onset=np.arange(len(y)), run=np.zeros(len(y), np.int16))
        for s, (X, y) in cohort.items()
    ]
    directory, _ = store.produce(
        EpochSet.kind, EpochSet.schema_version, {"hand_made": tag}, {}, lambda staging, work: EpochSet.save(staging, attrs, parts)
    )
    return EpochSet.load(directory)


def strong_errp_cohort(n_subjects: int = 3, n_epochs: int = 120, seed: int = 0, shuffle_labels: bool = False) -> dict:
    """Small epochs (8 channels x 1 s at 64 Hz) with a clear fronto-central ErrP on errors."""
    import numpy as np

    from rlihf_cli.eeg.synth import errp_waveform

    rng = np.random.default_rng(seed)
    t = np.arange(64) / 64.0
    topography = np.array([0.6, 0.9, 1.0, 0.9, 0.8, 0.4, 0.2, 0.1])[:, None]
    cohort = {}
    for k in range(n_subjects):
        y = (rng.random(n_epochs) < 0.3).astype(int)
        y[:2] = [0, 1]
        X = rng.normal(0.0, 4.0, (n_epochs, 8, 64))
        for i in np.flatnonzero(y):
            X[i] += topography * errp_waveform(t, 8.0, rng.normal(0.0, 0.02))
        labels = rng.permutation(y) if shuffle_labels else y
        cohort[f"{k + 1:02d}"] = (X * 1e-6, labels)
    return cohort


FRONTAL_8 = ["Fz", "FC1", "FCz", "FC2", "Cz", "CP1", "Pz", "Oz"]
