"""The feedback cannot leak: a subject's decoder fold never trained on that subject's recordings,
and `rlihf train --epochs KEY` refuses an epoch set that would replay such a recording."""

from __future__ import annotations

import hashlib
import shutil

import numpy as np
import pytest

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.artefacts import Decoder, EpochSet, Policy, SubjectEpochs
from rlihf_cli.eeg import decoder as decoder_stage
from rlihf_cli.eeg.leakage import check_no_leakage
from rlihf_cli.errors import BadInput
from rlihf_cli.store import Store

QUICK_DECODER = decoder_stage.DecoderConfig(max_epochs=1, patience=1, batch_size=32)


def test_each_fold_was_trained_without_any_of_its_subjects_recordings(tiny_cohort_master, tmp_path):
    """The real pipeline: preprocess the synthetic cohort, pretrain the decoder, and compare the
    sha256 of each subject's source files with those of every epoch its fold trained or validated on."""
    from rlihf_cli.eeg.metrics import classification_metrics
    from rlihf_cli.eeg.preprocess import run as preprocess
    from rlihf_cli.eeg.preprocess_config import PreprocessConfig

    store = Store(tmp_path / "store")
    epochs = preprocess(PreprocessConfig(), tiny_cohort_master, store)
    decoder = decoder_stage.run(QUICK_DECODER, epochs, store, threads=1)
    parts = {s: epochs.subject(s) for s in epochs.subjects}
    per_epoch = [(s, part.sources[r]["sha256"]) for s, part in parts.items() for r in part.run.tolist()]
    metrics = {m["subject"]: m for m in decoder.metrics() if m["model"] == "eegnet"}
    assert decoder.folds == epochs.subjects == ["01", "02", "03"]
    for s in decoder.folds:
        assert [src["file"] for src in parts[s].sources] == [f"sub-{s}.vhdr"]  # the sources name the subject's own recording
        own = {src["sha256"] for src in parts[s].sources}
        split = decoder.split(s)
        seen = [per_epoch[i] for i in np.concatenate([split["train"], split["val"]])]
        assert len(seen) == len(per_epoch) - len(parts[s].y)  # every other subject's epoch, none of s's
        assert own and not own & {sha for _, sha in seen}
        assert {owner for owner, _ in seen} == set(decoder.folds) - {s}
        assert [per_epoch[i][0] for i in split["test"]] == [s] * len(parts[s].y)
        # the weights train uses for s are that fold's: they reproduce its held-out accuracy on s
        p = decoder.fold(s).predict_proba(parts[s].X)
        assert classification_metrics(p, parts[s].y.astype(int))["accuracy"] == pytest.approx(metrics[s]["accuracy"])
        check_no_leakage(decoder, epochs, s)


def _sha(name: str) -> str:
    return hashlib.sha256(f"recording {name}".encode()).hexdigest()


def epochset_with_sources(store: Store, cohort: dict, files: dict[str, str], tag: str) -> EpochSet:
    """A hand-made epoch set whose subject s has one source recording, ``files[s]``, hashed by name."""
    n_times = next(iter(cohort.values()))[0].shape[-1]
    attrs = {"sfreq": 64.0, "ch_names": FRONTAL_8, "n_times": n_times, "tmin": 0.0, "tmax": n_times / 64.0, "unit": "V"}
    parts = [SubjectEpochs(subject=s, X=X.astype(np.float32), y=y.astype(np.int8), onset=np.arange(len(y)), run=np.zeros(len(y), np.int16),
                           sources=[{"file": files[s], "sha256": _sha(files[s])}]) for s, (X, y) in cohort.items()]
    directory, _ = store.produce(EpochSet.kind, EpochSet.schema_version, {"hand_made": tag}, {}, lambda staging, work: EpochSet.save(staging, attrs, parts))
    return EpochSet.load(directory)


@pytest.fixture(scope="module")
def sourced(tmp_path_factory):
    """A decoder trained on epoch set A (subject s recorded in sub-s.vhdr), and two more epoch sets
    of the same shape: B re-preprocesses the same recordings under the same ids, C gives subject 01's
    and 02's recordings each other's ids."""
    store = Store(tmp_path_factory.mktemp("store"))
    own = {s: f"sub-{s}.vhdr" for s in ("01", "02", "03")}
    a = epochset_with_sources(store, strong_errp_cohort(n_epochs=60), own, "A")
    b = epochset_with_sources(store, strong_errp_cohort(n_epochs=60, seed=1), own, "B")
    c = epochset_with_sources(store, strong_errp_cohort(n_epochs=60, seed=2), own | {"01": own["02"], "02": own["01"]}, "C")
    decoder = decoder_stage.run(QUICK_DECODER, a, store, threads=1)
    return store, a, b, c, decoder


def test_train_replays_another_epoch_set_only_when_the_fold_never_saw_its_recordings(sourced, cli):
    store, a, b, c, decoder = sourced
    base = ["train", "--store", store.root, "--reward", "rlihf", "--subject", "2", "--decoder", decoder.key, "--steps", "100",
            "--eval-every", "100", "--horizon", "50", "--learning-starts", "50", "--batch-size", "16", "--net-arch", "16,16",
            "--feedback", "lookup", "--quiet"]
    code, out, err = cli(*base, "--epochs", c.key)
    assert code == 2 and out == "", err
    assert c.key[:12] in err and "sub-01.vhdr" in err and "fold for subject 02" in err and "leak" in err
    assert store.manifests("policy") == []
    code, out, err = cli(*base, "--epochs", b.key)
    assert code == 0, err
    policy = Policy.resolve(store, out.strip())
    assert policy.manifest["inputs"] == {"epochs": b.key, "decoder": decoder.key}
    # subject 03 of C is the recording it was under A, which fold 03 never saw
    check_no_leakage(decoder, c, "3")
    with pytest.raises(BadInput, match="fold for subject 01"):
        check_no_leakage(decoder, c, "1")


def test_an_epoch_set_without_source_records_is_checked_by_subject_or_refused(sourced, tmp_path):
    store, a, b, c, decoder = sourced
    bare = store_epochset(store, strong_errp_cohort(n_epochs=60), 64.0, FRONTAL_8, "no-sources")
    bare_decoder = decoder_stage.run(QUICK_DECODER, bare, store, threads=1)
    check_no_leakage(bare_decoder, bare, "2")  # its own set: leave-one-subject-out by subject id
    with pytest.raises(BadInput, match=r"records no source files .* cannot be checked"):
        check_no_leakage(bare_decoder, b, "2")
    with pytest.raises(BadInput, match=r"records no source files"):
        check_no_leakage(decoder, bare, "2")
    # a decoder whose epoch set is not in the store cannot vouch for another set
    elsewhere = Store(tmp_path / "elsewhere")
    shutil.copytree(decoder.directory, elsewhere.artefact_dir(Decoder.kind, decoder.key))
    shutil.copytree(b.directory, elsewhere.artefact_dir(EpochSet.kind, b.key))
    with pytest.raises(BadInput, match=rf"trained on epoch set {a.key[:12]}, which is no longer in store"):
        check_no_leakage(Decoder.resolve(elsewhere), EpochSet.resolve(elsewhere), "2")
