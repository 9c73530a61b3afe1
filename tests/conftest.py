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
