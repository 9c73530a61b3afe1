"""The preprocess stage against an independent MNE computation, the HDF5 schema, caching and resume."""

from __future__ import annotations

import json
import re

import h5py
import mne
import numpy as np
import pytest

from rlihf_cli.artefacts import EpochSet
from rlihf_cli.eeg import preprocess
from rlihf_cli.eeg.preprocess import run
from rlihf_cli.eeg.preprocess_config import PreprocessConfig
from rlihf_cli.eeg.spec import load_spec
from rlihf_cli.store import Store, sha256_file


def independent_epochs(vhdr, reference="average", reject=None):
    """The thesis pipeline written out directly in MNE, for comparison."""
    raw = mne.io.read_raw_brainvision(vhdr, preload=True, verbose="error")
    raw.filter(1.0, 20.0, verbose="error")
    raw.set_eeg_reference(reference if reference == "average" else [reference], verbose="error")
    raw.resample(256.0, method="polyphase", verbose="error")
    events, ids = mne.events_from_annotations(raw, event_id={"Stimulus/S 10": 1, "Stimulus/S 20": 2}, verbose="error")
    epochs = mne.Epochs(raw, events, tmin=0.0, tmax=511 / 256, baseline=None, reject=reject, preload=True, verbose="error")
    return epochs.get_data(), (epochs.events[:, 2] == 2).astype(int)


def vmrk_feedback(vmrk_path):
    """(position at 1000 Hz, 1 if error) of each feedback marker, read straight from the text."""
    found = []
    for line in vmrk_path.read_text().splitlines():
        m = re.match(r"Mk\d+=Stimulus,S (\d\d),(\d+),", line)
        if m:
            found.append((int(m.group(2)) - 1, int(m.group(1) == "20")))
    return found


@pytest.fixture(scope="module")
def stored(tiny_cohort_master, tmp_path_factory):
    store = Store(tmp_path_factory.mktemp("store"))
    return run(PreprocessConfig(), tiny_cohort_master, store), store


def test_arrays_equal_independent_mne(stored, tiny_cohort_master):
    epochs, _ = stored
    for subject in ("01", "02"):
        X_ref, y_ref = independent_epochs(tiny_cohort_master / f"sub-{subject}.vhdr")
        got = epochs.subject(subject)
        assert got.X.dtype == np.float32 and got.X.shape == X_ref.shape == (len(y_ref), 32, 512)
        np.testing.assert_allclose(got.X, X_ref, rtol=1e-5, atol=1e-6 * np.abs(X_ref).max())
        np.testing.assert_array_equal(got.y, y_ref)


def test_labels_and_onsets_match_markers(stored, tiny_cohort_master):
    epochs, _ = stored
    for subject in epochs.subjects:
        markers = vmrk_feedback(tiny_cohort_master / f"sub-{subject}.vmrk")
        got = epochs.subject(subject)
        assert got.y.tolist() == [label for _, label in markers]
        expected_onsets = [round(pos / 1000 * 256) for pos, _ in markers]
        assert np.abs(got.onset - expected_onsets).max() <= 1
        assert got.n_rejected == 0 and got.run.tolist() == [0] * len(markers)


def test_hdf5_schema_and_manifest(stored, tiny_cohort_master):
    epochs, _ = stored
    with h5py.File(epochs.path, "r") as h5:
        assert sorted(h5) == ["sub-01", "sub-02", "sub-03"]
        assert h5.attrs["sfreq"] == 256.0 and h5.attrs["n_times"] == 512
        assert [str(c) for c in h5.attrs["ch_names"]] == epochs.attrs["ch_names"] and len(h5.attrs["ch_names"]) == 32
        assert (h5.attrs["l_freq"], h5.attrs["h_freq"]) == (1.0, 20.0)
        assert h5.attrs["reference"] == "average" and (h5.attrs["tmin"], h5.attrs["tmax"]) == (0.0, 2.0)
        group = h5["sub-02"]
        assert group["X"].dtype == np.float32 and group["y"].dtype == np.int8 and group["onset"].dtype == np.int64
        assert group["X"].shape[0] == group["y"].shape[0] == group["onset"].shape[0]
        assert str(group.attrs["source_files"][0]) == "sub-02.vhdr"
    sources = epochs.subject("02").sources
    assert len(sources[0]["sha256"]) == 64
    manifest = epochs.manifest
    assert manifest["files"]["epochs.h5"]["sha256"] == sha256_file(epochs.path)
    assert manifest["summary"]["subjects"] == 3
    assert sum(r["error"] + r["correct"] for r in manifest["summary"]["per_subject"]) == manifest["summary"]["epochs"]
    assert manifest["config"]["spec"]["name"] == "rlihf-synthetic" and manifest["config"]["sfreq"] == 256.0
    truth = json.loads((tiny_cohort_master / "ground_truth.json").read_text())
    assert [r["error"] for r in manifest["summary"]["per_subject"]] == [s["n_error"] for s in truth["subjects"]]


def test_second_run_is_a_cache_hit(stored, tiny_cohort_master, monkeypatch):
    epochs, store = stored
    mtime = epochs.path.stat().st_mtime_ns

    def fail(*args, **kwargs):
        raise AssertionError("a cache hit must not preprocess again")

    monkeypatch.setattr(preprocess, "preprocess_subject", fail)
    again = run(PreprocessConfig(), tiny_cohort_master, store)
    assert again.reused and again.key == epochs.key and again.path.stat().st_mtime_ns == mtime
    assert len(store.manifests("epochs")) == 1


def test_other_options_give_other_keys_and_data(stored, tiny_cohort_master):
    epochs, store = stored
    cz = run(PreprocessConfig(reference="Cz"), tiny_cohort_master, store)
    assert cz.key != epochs.key
    X_ref, _ = independent_epochs(tiny_cohort_master / "sub-01.vhdr", reference="Cz")
    got = cz.subject("01").X
    assert np.abs(got[:, cz.attrs["ch_names"].index("Cz")]).max() == 0.0
    np.testing.assert_allclose(got, X_ref, rtol=1e-5, atol=1e-6 * np.abs(X_ref).max())

    rejecting = run(PreprocessConfig(reject_uv=60.0), tiny_cohort_master, store)
    assert rejecting.key != epochs.key
    for row in rejecting.summary["per_subject"]:
        full = next(r for r in epochs.summary["per_subject"] if r["subject"] == row["subject"])
        assert row["error"] + row["correct"] + row["rejected"] == full["error"] + full["correct"]
    assert sum(r["rejected"] for r in rejecting.summary["per_subject"]) > 0
    X_ref, _ = independent_epochs(tiny_cohort_master / "sub-02.vhdr", reject={"eeg": 60e-6})
    assert rejecting.subject("02").X.shape == X_ref.shape


def test_interrupted_run_resumes_and_matches(tiny_cohort, stored, tmp_path, monkeypatch):
    epochs, _ = stored
    store = Store(tmp_path / "store")
    real = preprocess.preprocess_subject
    done = []

    def interrupted_after_one(subject, *args, **kwargs):
        if done:
            raise KeyboardInterrupt
        done.append(subject)
        return real(subject, *args, **kwargs)

    monkeypatch.setattr(preprocess, "preprocess_subject", interrupted_after_one)
    with pytest.raises(KeyboardInterrupt):
        run(PreprocessConfig(), tiny_cohort, store)
    assert store.manifests() == []
    work = list((tmp_path / "store" / ".work").iterdir())
    assert len(work) == 1 and [p.name for p in work[0].iterdir()] == ["sub-01.h5"]

    resumed_subjects = []
    monkeypatch.setattr(preprocess, "preprocess_subject", lambda s, *a, **k: resumed_subjects.append(s) or real(s, *a, **k))
    resumed = run(PreprocessConfig(), tiny_cohort, store)
    assert resumed_subjects == ["02", "03"]  # sub-01 was not redone
    assert resumed.key == epochs.key  # same bytes in, same key
    for subject in epochs.subjects:
        np.testing.assert_array_equal(resumed.subject(subject).X, epochs.subject(subject).X)
    assert not (tmp_path / "store" / ".work" / resumed.key).exists()


def test_subject_with_two_runs_is_concatenated(tiny_cohort, tmp_path):
    runs = tmp_path / "runs" / "sub-07"
    runs.mkdir(parents=True)
    for i, source in enumerate(("sub-01", "sub-02"), start=1):
        raw = mne.io.read_raw_brainvision(tiny_cohort / f"{source}.vhdr", preload=True, verbose="error")
        raw.save(runs / f"sub-07_run-{i}_raw.fif", verbose="error")
    spec = tmp_path / "fif.toml"
    spec.write_text('name = "fif-runs"\nreader = "fif"\nerror_codes = ["S 20"]\ncorrect_codes = [10]\n')
    epochs = run(PreprocessConfig(spec=load_spec(spec)), tmp_path / "runs", Store(tmp_path / "store"))
    assert epochs.subjects == ["07"]
    both = epochs.subject("07")
    X1, y1 = independent_epochs(tiny_cohort / "sub-01.vhdr")
    X2, y2 = independent_epochs(tiny_cohort / "sub-02.vhdr")
    assert both.run.tolist() == [0] * len(y1) + [1] * len(y2)
    np.testing.assert_array_equal(both.y, np.concatenate([y1, y2]))
    np.testing.assert_allclose(both.X, np.concatenate([X1, X2]), rtol=1e-5, atol=1e-6 * np.abs(X1).max())
    assert [s["file"] for s in both.sources] == ["sub-07/sub-07_run-1_raw.fif", "sub-07/sub-07_run-2_raw.fif"]


def write_bdf(path, raw):
    """A 24-bit BDF+ file with the markers as annotations, via edfio (MNE cannot export BDF)."""
    from edfio import Bdf, BdfSignal, EdfAnnotation

    data = raw.get_data() * 1e6
    signals = [
        BdfSignal(row, raw.info["sfreq"], label=name, physical_dimension="uV", physical_range=(-2000.0, 2000.0))
        for name, row in zip(raw.ch_names, data)
    ]
    notes = [EdfAnnotation(float(o), None, str(d)) for o, d in zip(raw.annotations.onset, raw.annotations.description)]
    Bdf(signals, annotations=notes, data_record_duration=1.0).write(path)


@pytest.mark.parametrize("fmt", ["edf", "bdf", "eeglab", "fif"])
def test_other_formats_through_a_spec(fmt, tiny_cohort, tmp_path):
    source = tiny_cohort / "sub-03.vhdr"
    raw = mne.io.read_raw_brainvision(source, preload=True, verbose="error")
    out = tmp_path / fmt
    out.mkdir()
    name = {"edf": "sub-03.edf", "bdf": "sub-03.bdf", "eeglab": "sub-03.set", "fif": "sub-03_raw.fif"}[fmt]
    if fmt == "fif":
        raw.save(out / name, verbose="error")
    elif fmt == "bdf":
        write_bdf(out / name, raw)
    else:
        mne.export.export_raw(out / name, raw, fmt=fmt, verbose="error")
    spec = tmp_path / f"{fmt}.toml"
    spec.write_text(
        f'name = "lab-{fmt}"\nreader = "{fmt}"\nerror_codes = ["S 20"]\ncorrect_codes = ["Stimulus/S 10"]\n'
        'channels = ["Fz", "FC1", "FCz", "FC2", "Cz", "Pz"]\n'
    )
    epochs = run(PreprocessConfig(spec=load_spec(spec)), out, Store(tmp_path / "store"))
    assert epochs.subjects == ["03"] and epochs.attrs["ch_names"] == ["Fz", "FC1", "FCz", "FC2", "Cz", "Pz"]
    got = epochs.subject("03")
    _, y_ref = independent_epochs(source)
    np.testing.assert_array_equal(got.y, y_ref)
    # an independent average reference over the six kept channels
    ref = raw.copy().pick(["Fz", "FC1", "FCz", "FC2", "Cz", "Pz"]).filter(1.0, 20.0, verbose="error")
    ref.set_eeg_reference("average", verbose="error").resample(256.0, method="polyphase", verbose="error")
    events, _ = mne.events_from_annotations(ref, event_id={"Stimulus/S 10": 1, "Stimulus/S 20": 2}, verbose="error")
    X_ref = mne.Epochs(ref, events, tmin=0, tmax=511 / 256, baseline=None, preload=True, verbose="error").get_data()
    tolerance = {"edf": 2e-3, "bdf": 1e-4, "eeglab": 1e-5, "fif": 1e-5}[fmt]  # EDF/BDF store 16/24-bit integers
    np.testing.assert_allclose(got.X, X_ref, atol=tolerance * np.abs(X_ref).max())


def test_cli_prints_one_key_and_ls_shows_it(cli, tiny_cohort, tmp_path):
    store = tmp_path / "store"
    code, out, err = cli("preprocess", tiny_cohort, "--store", store)
    assert code == 0
    lines = out.splitlines()
    assert len(lines) == 1 and re.fullmatch(r"[0-9a-f]{64}", lines[0])
    key = lines[0]
    assert "sub" not in out and "epochs" in err  # the table goes to stderr
    code, out2, _ = cli("preprocess", tiny_cohort, "--store", store, "--quiet")
    assert code == 0 and out2 == out
    code, listing, _ = cli("ls", "--store", store)
    assert code == 0 and key[:12] in listing and "epochs" in listing
    code, shown, _ = cli("show", key[:10], "--store", store)
    assert code == 0 and json.loads(shown)["key"] == key
    assert EpochSet.resolve(Store(store)).key == key
