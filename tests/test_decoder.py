"""EEGNet and leave-one-subject-out decoding: shapes, constraints, learning, integrity, determinism."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest
import torch
from sklearn.metrics import balanced_accuracy_score, confusion_matrix, roc_auc_score

from conftest import FRONTAL_8, store_epochset, strong_errp_cohort
from rlihf_cli.artefacts import Decoder
from rlihf_cli.eeg import decoder as stage
from rlihf_cli.eeg.decoder import fold_indices, load_cohort
from rlihf_cli.eeg.decoder_config import DecoderConfig
from rlihf_cli.eeg.eegnet import EEGNet, EEGNetShape
from rlihf_cli.eeg.lda import window_means
from rlihf_cli.eeg.metrics import classification_metrics
from rlihf_cli.errors import BadInput
from rlihf_cli.store import Store

FAST = DecoderConfig(max_epochs=12, patience=12, batch_size=32, lr=3e-3)


@pytest.mark.parametrize("n_channels, n_times, kernel", [(32, 512, 128), (8, 64, 32), (3, 100, 25), (64, 257, 64)])
def test_eegnet_accepts_any_channels_and_length(n_channels, n_times, kernel):
    model = EEGNet(EEGNetShape(n_channels, n_times, kernel_length=kernel))
    assert model(torch.randn(5, n_channels, n_times)).shape == (5, 2)
    assert model.classifier.in_features == 16 * (n_times // 32)
    # the published layer sizes: F1 temporal filters, D*F1 depthwise spatial filters over all channels
    assert model.temporal[1].weight.shape == (8, 1, 1, kernel)
    assert model.spatial.weight.shape == (16, 1, n_channels, 1) and model.spatial.groups == 8


def test_max_norm_constraints_hold_after_a_step():
    model = EEGNet(EEGNetShape(8, 64, kernel_length=32))
    with torch.no_grad():
        model.spatial.weight.mul_(50.0)
        model.classifier.weight.mul_(50.0)
    assert model.spatial.weight.flatten(1).norm(dim=1).max() > 1.0  # violated before
    optimiser = torch.optim.SGD(model.parameters(), lr=10.0)
    loss = torch.nn.functional.cross_entropy(model(torch.randn(16, 8, 64)), torch.randint(0, 2, (16,)))
    loss.backward()
    optimiser.step()
    model.apply_max_norm()
    assert model.spatial.weight.flatten(1).norm(dim=1).max() <= 1.0 + 1e-5
    assert model.classifier.weight.norm(dim=1).max() <= 0.25 + 1e-6


def test_metrics_agree_with_sklearn():
    rng = np.random.default_rng(1)
    y = rng.integers(0, 2, 200)
    p = np.clip(0.3 * y + rng.random(200) * 0.7, 0, 1)
    got = classification_metrics(p, y)
    predicted = (p >= 0.5).astype(int)
    tn, fp, fn, tp = confusion_matrix(y, predicted).ravel()
    assert (got["tn"], got["fp"], got["fn"], got["tp"]) == (tn, fp, fn, tp)
    assert got["balanced_accuracy"] == pytest.approx(balanced_accuracy_score(y, predicted))
    assert got["auc"] == pytest.approx(roc_auc_score(y, p))
    assert got["accuracy"] == pytest.approx(np.mean(predicted == y))


def test_window_means_by_hand():
    X = np.arange(2 * 3 * 20, dtype=float).reshape(2, 3, 20)
    feats = window_means(X, sfreq=10.0, tmin=0.2, tmax=1.0, window_s=0.2, channels=[0, 2])
    expected = [[X[e, c, s : s + 2].mean() for c in (0, 2) for s in (2, 4, 6, 8)] for e in range(2)]
    np.testing.assert_allclose(feats, expected)


def test_loso_folds_never_see_the_held_out_subject(tmp_path):
    epochs = store_epochset(Store(tmp_path / "s"), strong_errp_cohort(n_subjects=4), 64.0, FRONTAL_8)
    cohort = load_cohort(epochs)
    for held_out in cohort.subjects:
        train, val, test = fold_indices(cohort.subject, cohort.y, held_out, 0.15, seed=0)
        assert set(cohort.subject[test]) == {held_out} and test.size == np.sum(cohort.subject == held_out)
        assert held_out not in set(cohort.subject[train]) | set(cohort.subject[val])
        assert not set(train) & set(val)
        assert sorted(np.concatenate([train, val, test])) == list(range(len(cohort.y)))
        assert set(cohort.y[val]) == {0, 1}  # stratified


def test_learns_a_strong_errp_and_not_shuffled_labels(tmp_path):
    store = Store(tmp_path / "s")
    real = stage.run(FAST, store_epochset(store, strong_errp_cohort(), 64.0, FRONTAL_8, "real"), store, threads=2)
    shuffled = stage.run(FAST, store_epochset(store, strong_errp_cohort(shuffle_labels=True), 64.0, FRONTAL_8, "shuffled"), store, threads=2)
    real_bacc = [r["balanced_accuracy"] for r in real.metrics() if r["model"] == "eegnet"]
    shuffled_bacc = [r["balanced_accuracy"] for r in shuffled.metrics() if r["model"] == "eegnet"]
    assert len(real_bacc) == 3 and min(real_bacc) > 0.7, real_bacc
    assert abs(np.mean(shuffled_bacc) - 0.5) < 0.12, shuffled_bacc


def test_artefact_predictions_reproduce_its_metrics(tmp_path):
    store = Store(tmp_path / "s")
    epochs = store_epochset(store, strong_errp_cohort(), 64.0, FRONTAL_8)
    decoder = stage.run(FAST, epochs, store, threads=2)
    assert decoder.folds == ["01", "02", "03"]
    rows = decoder.metrics()
    assert {r["model"] for r in rows} == {"eegnet", "lda"} and len(rows) == 6
    for subject in decoder.folds:
        held_out = epochs.subject(subject)
        p = decoder.fold(int(subject)).predict_proba(held_out.X)  # '1' and 1 find '01'
        row = next(r for r in rows if r["subject"] == subject and r["model"] == "eegnet")
        assert row["accuracy"] == pytest.approx(np.mean((p >= 0.5) == (held_out.y == 1)))
        assert row["n_test"] == len(held_out.y) and row["tp"] + row["fn"] == held_out.n_error
        assert decoder.fold(subject).predict_proba(held_out.X[0]).shape == (1,)
        split = decoder.split(subject)  # the stored split: the held-out subject only in test
        owner = load_cohort(epochs).subject
        assert set(owner[split["test"]]) == {subject} and subject not in set(owner[split["train"]]) | set(owner[split["val"]])
        assert len(split["train"]) == row["n_train"] and len(split["val"]) == row["n_val"]
    eegnet_acc = [r["accuracy"] for r in rows if r["model"] == "eegnet"]
    assert decoder.summary["eegnet_accuracy_mean"] == pytest.approx(np.mean(eegnet_acc), abs=1e-4)
    assert decoder.summary["folds"] == 3
    with pytest.raises(BadInput, match="expects epochs of 8 channels"):
        decoder.fold("01").predict_proba(np.zeros((2, 7, 64)))
    wider = store_epochset(store, {s: (np.zeros((4, 9, 64)), np.array([0, 1, 0, 1])) for s in ("01", "02")}, 64.0, FRONTAL_8 + ["O1"], "wider")
    with pytest.raises(BadInput, match="expects 8 channels"):
        decoder.check_compatible(wider)
    decoder.check_compatible(epochs)


def test_same_seed_same_metrics_other_seed_differs(tmp_path):
    cohort = strong_errp_cohort()
    config = DecoderConfig(max_epochs=3, patience=3, batch_size=32, subjects=("1",))
    metrics = []
    for name, seed in (("a", 0), ("b", 0), ("c", 1)):
        store = Store(tmp_path / name)
        decoder = stage.run(DecoderConfig(**{**config.__dict__, "seed": seed}), store_epochset(store, cohort, 64.0, FRONTAL_8), store, threads=1)
        metrics.append((decoder.directory / Decoder.METRICS).read_bytes())
        assert decoder.folds == ["01"] and decoder.config["subjects"] == ["01"]
        # the fold's file is the same bytes in any process: torch names its archive after a path's
        # stem, and the temporary file's stem holds the pid
        with zipfile.ZipFile(decoder.directory / "folds" / "sub-01.pt") as archive:
            assert {name.split("/")[0] for name in archive.namelist()} == {"archive"}
    assert metrics[0] == metrics[1]
    assert metrics[0] != metrics[2]


def test_interrupted_training_keeps_finished_folds(tmp_path, monkeypatch):
    store = Store(tmp_path / "s")
    epochs = store_epochset(store, strong_errp_cohort(), 64.0, FRONTAL_8)
    config = DecoderConfig(max_epochs=2, patience=2, batch_size=32)
    real, trained = stage.train_fold, []

    def stop_after_one(job, *args, **kwargs):
        if trained:
            raise KeyboardInterrupt
        trained.append(job.held_out)
        return real(job, *args, **kwargs)

    monkeypatch.setattr(stage, "train_fold", stop_after_one)
    with pytest.raises(KeyboardInterrupt):
        stage.run(config, epochs, store, threads=1)
    assert store.manifests("decoder") == []
    resumed = []
    monkeypatch.setattr(stage, "train_fold", lambda job, *a, **k: resumed.append(job.held_out) or real(job, *a, **k))
    decoder = stage.run(config, epochs, store, threads=1)
    assert resumed == ["02", "03"] and decoder.folds == ["01", "02", "03"]


def test_cli_trains_prints_key_and_refuses_bad_epoch_sets(cli, tmp_path):
    from test_bad_input import assert_refused

    store = Store(tmp_path / "s")
    good = store_epochset(store, strong_errp_cohort(), 64.0, FRONTAL_8)
    code, out, err = cli("pretrain-decoder", "--store", tmp_path / "s", "--max-epochs", "2", "--subjects", "2,3", "--threads", "1")
    assert code == 0 and len(out.splitlines()) == 1 and len(out.strip()) == 64, err
    assert "held-out" in err and "using epoch set" in err
    assert Decoder.resolve(store).folds == ["02", "03"]

    alone = store_epochset(store, {"01": strong_errp_cohort()["01"]}, 64.0, FRONTAL_8, "alone")
    before = len(store.manifests("decoder"))
    assert_refused(cli("pretrain-decoder", "--epochs", alone.key[:10], "--store", tmp_path / "s"), alone.key[:12], "at least two")
    X, y = strong_errp_cohort()["02"]
    one_class = store_epochset(store, {"01": strong_errp_cohort()["01"], "02": (X, np.zeros_like(y))}, 64.0, FRONTAL_8, "one-class")
    assert_refused(cli("pretrain-decoder", "--epochs", one_class.key[:10], "--store", tmp_path / "s"), "subject 02", "no error")
    assert_refused(cli("pretrain-decoder", "--epochs", good.key, "--subjects", "9", "--store", tmp_path / "s"), "'9'")
    assert_refused(cli("pretrain-decoder", "--epochs", good.key, "--dropout", "1.5", "--store", tmp_path / "s"), "--dropout")
    assert len(store.manifests("decoder")) == before


def test_parallel_folds_match_sequential(tmp_path):
    cohort = strong_errp_cohort()
    config = DecoderConfig(max_epochs=2, patience=2, batch_size=32, subjects=("1", "2"))
    results = []
    for name, threads, parallel in (("seq", 1, 1), ("par", 2, 2)):
        store = Store(tmp_path / name)
        decoder = stage.run(config, store_epochset(store, cohort, 64.0, FRONTAL_8), store, threads=threads, folds_parallel=parallel)
        results.append((decoder.directory / Decoder.METRICS).read_bytes())
    assert results[0] == results[1]


@pytest.mark.parametrize("n_channels, n_times, kernel", [(32, 512, 128), (8, 64, 32), (5, 96, 15)])
def test_spatial_first_evaluation_equals_the_forward_pass(n_channels, n_times, kernel):
    """eval_logits reorders the linear first block; it must give the same logits as forward."""
    torch.manual_seed(0)
    model = EEGNet(EEGNetShape(n_channels=n_channels, n_times=n_times, kernel_length=kernel))
    with torch.no_grad():  # non-trivial batch-norm statistics and affine parameters
        for bn in (model.bn1, model.bn2, model.bn3):
            bn.running_mean.uniform_(-0.5, 0.5)
            bn.running_var.uniform_(0.5, 2.0)
            bn.weight.uniform_(0.5, 1.5)
            bn.bias.uniform_(-0.3, 0.3)
    model.eval()
    x = torch.randn(4, n_channels, n_times) * 10
    with torch.no_grad():
        reference = model(x)
    fast = model.eval_logits(x)
    assert torch.allclose(fast, reference, rtol=1e-4, atol=1e-4)
    assert not torch.allclose(reference[0], reference[1])  # the logits depend on the input
    model.train()
    with pytest.raises(RuntimeError, match="eval mode"):
        model.eval_logits(x)
