"""Bad input: exit code 2, one sentence naming the file, option or value, nothing in the store."""

from __future__ import annotations

import re

import pytest

from rlihf_cli.eeg.synth import SynthConfig, synthesise_cohort
from rlihf_cli.store import Store


def assert_refused(result, *named: str, store=None):
    code, out, err = result
    assert code == 2, err
    assert out == ""
    lines = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "Traceback" not in err, err  # one sentence, no traceback
    assert lines[0].rstrip().endswith(".")
    for name in named:
        assert str(name) in lines[0], f"{name!r} not named in: {lines[0]}"
    if store is not None and store.exists():
        assert Store(store).manifests() == []
        assert not (store / "epochs").exists()
        staging = store / ".staging"
        assert not staging.exists() or not list(staging.iterdir())


def drop_marker_lines(vmrk, pattern):
    text = vmrk.read_text().splitlines()
    vmrk.write_text("\n".join(line for line in text if not re.search(pattern, line)) + "\n")


def test_empty_directory(cli, tmp_path):
    (tmp_path / "empty").mkdir()
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tmp_path / "empty", "--store", store), tmp_path / "empty", store=store)


def test_missing_directory(cli, tmp_path):
    assert_refused(cli("preprocess", tmp_path / "nope", "--store", tmp_path / "s"), tmp_path / "nope")


def test_vhdr_whose_eeg_is_missing(cli, tiny_cohort, tmp_path):
    (tiny_cohort / "sub-02.eeg").unlink()
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--store", store), "sub-02.vhdr", "sub-02.eeg", "missing", store=store)


@pytest.mark.parametrize("cut", [3, 32 * 4 * 60_000])  # a partial sample frame; half the recording
def test_truncated_eeg(cli, tiny_cohort, tmp_path, cut):
    eeg = tiny_cohort / "sub-03.eeg"
    data = eeg.read_bytes()
    eeg.write_bytes(data[: len(data) - cut])
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--store", store), eeg, "truncated", store=store)


def test_no_feedback_markers(cli, tiny_cohort, tmp_path):
    drop_marker_lines(tiny_cohort / "sub-01.vmrk", r"S (10|20),")
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--store", store), "sub-01.vhdr", "no feedback markers", store=store)


def test_one_class_absent(cli, tiny_cohort, tmp_path):
    drop_marker_lines(tiny_cohort / "sub-02.vmrk", r"S 20,")
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--store", store), "sub-02.vhdr", "no error", store=store)


def test_spec_names_channels_the_file_lacks(cli, tiny_cohort, tmp_path):
    spec = tmp_path / "spec.toml"
    spec.write_text('name = "x"\nerror_codes = ["S 20"]\ncorrect_codes = ["S 10"]\nchannels = ["Cz", "EOG1"]\n')
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--spec", spec, "--store", store), "sub-01.vhdr", "EOG1", store=store)


def test_sampling_rate_below_target(cli, tmp_path):
    synthesise_cohort(tmp_path / "raw", SynthConfig(subjects=1, minutes=0.5, seed=1, sfreq=200.0))
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tmp_path / "raw", "--store", store), "sub-01.vhdr", "200 Hz", "256 Hz", store=store)


@pytest.mark.parametrize(
    "text, complaint",
    [
        ('name = "x"\nerror_codes = ["S 20"\n', "not valid TOML"),
        ('name = "x"\nerror_codes = ["S 20"]\ncorrect_codes = ["S 10"]\nchanels = ["Cz"]\n', "chanels"),
        ('name = "x"\ncorrect_codes = ["S 10"]\n', "error_codes"),
        ('name = "x"\nerror_codes = []\ncorrect_codes = ["S 10"]\n', "error_codes"),
        ('name = "x"\nerror_codes = ["S 10"]\ncorrect_codes = ["S 10"]\n', "both error and correct"),
        ('name = "x"\nreader = "nwb"\nerror_codes = [1]\ncorrect_codes = [2]\n', "nwb"),
        ('name = "x"\nsubject_regex = "sub-"\nerror_codes = [1]\ncorrect_codes = [2]\n', "capture group"),
    ],
)
def test_malformed_spec(cli, tiny_cohort, tmp_path, text, complaint):
    spec = tmp_path / "spec.toml"
    spec.write_text(text)
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--spec", spec, "--store", store), spec, complaint, store=store)


def test_missing_spec_file(cli, tiny_cohort, tmp_path):
    assert_refused(cli("preprocess", tiny_cohort, "--spec", tmp_path / "none.toml"), tmp_path / "none.toml")


@pytest.mark.parametrize(
    "options, named",
    [
        (["--l-freq", "30"], "--l-freq"),
        (["--h-freq", "200"], "--h-freq"),
        (["--reject-uv", "-5"], "--reject-uv"),
        (["--tmax", "0"], "--tmax"),
        (["--reference", "Xx9"], "Xx9"),
    ],
)
def test_bad_options(cli, tiny_cohort, tmp_path, options, named):
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, *options, "--store", store), named, store=store)


def test_rejection_that_empties_a_class(cli, tiny_cohort, tmp_path):
    store = tmp_path / "store"
    assert_refused(cli("preprocess", tiny_cohort, "--reject-uv", "1", "--store", store), "--reject-uv", store=store)


def test_store_commands_name_the_key(cli, tmp_path):
    store = tmp_path / "store"
    assert_refused(cli("show", "abc123", "--store", store), "abc123")
    assert_refused(cli("verify", "abc123", "--store", store), "abc123")
    assert_refused(cli("ls", "policy", "--store", store), "policy")
    assert_refused(cli("gc", "--keep-latest", "-1", "--store", store), "--keep-latest")


def test_synth_refuses_to_overwrite_another_cohort(cli, tmp_path):
    out = tmp_path / "raw"
    code, stdout, _ = cli("synth-eeg", out, "--subjects", "1", "--minutes", "0.5", "-q")
    assert code == 0 and stdout.strip() == str(out)
    before = (out / "sub-01.eeg").read_bytes()
    code, stdout, err = cli("synth-eeg", out, "--subjects", "1", "--minutes", "0.5")
    assert code == 0 and "nothing to do" in err
    assert_refused(cli("synth-eeg", out, "--subjects", "1", "--minutes", "0.5", "--seed", "9"), out, "--overwrite")
    assert (out / "sub-01.eeg").read_bytes() == before
    assert_refused(cli("synth-eeg", out, "--subjects", "0"), "--subjects")


def test_usage_error_exits_2(cli):
    code, _, err = cli("preprocess")
    assert code == 2 and "RAW_DIR" in err.upper()
