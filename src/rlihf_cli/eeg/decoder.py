"""The pretrain-decoder stage: EEGNet error decoders, leave-one-subject-out, beside an LDA baseline.

For each held-out subject, EEGNet is trained on every other subject (a stratified
validation split of those epochs drives early stopping) and tested on the held-out one.
That fold's network is the subject's decoder everywhere later: it has never seen this
person, as a decoder pretrained on a pool would not have online. Shrinkage LDA on the
same folds is the classic baseline. Finished folds are kept in the work directory, so an
interrupted run resumes; ``folds_parallel`` trains folds in separate processes.
"""

from __future__ import annotations

import copy
import ctypes
import csv
import json
import multiprocessing
import shutil
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from torch import nn

from rlihf_cli.artefacts import Decoder, EpochSet, match_subject
from rlihf_cli.eeg.decoder_config import DecoderConfig, identity
from rlihf_cli.eeg.eegnet import EEGNet, EEGNetShape
from rlihf_cli.eeg.lda import fit_lda, lda_channels, window_means
from rlihf_cli.eeg.metrics import classification_metrics
from rlihf_cli.errors import BadInput
from rlihf_cli.faults import crash_point
from rlihf_cli.progress import Progress, Silent
from rlihf_cli.durable import replace_atomically
from rlihf_cli.store import Store


@dataclass
class Cohort:
    """All epochs of an EpochSet in memory, with each epoch's subject."""

    X: np.ndarray  # float32 [n, channels, times], volts
    y: np.ndarray  # int64 [n]
    subject: np.ndarray  # str [n]
    subjects: list[str]
    ch_names: list[str]
    sfreq: float


def load_cohort(epochs: EpochSet) -> Cohort:
    parts = [epochs.subject(s) for s in epochs.subjects]
    attrs = epochs.attrs
    return Cohort(
        X=np.concatenate([p.X for p in parts]),
        y=np.concatenate([p.y for p in parts]).astype(np.int64),
        subject=np.concatenate([np.full(len(p.y), p.subject) for p in parts]),
        subjects=[p.subject for p in parts],
        ch_names=list(attrs["ch_names"]),
        sfreq=float(attrs["sfreq"]),
    )


def fold_indices(cohort_subjects: np.ndarray, y: np.ndarray, held_out: str, val_fraction: float, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(train, validation, test) epoch indices of one fold; validation is stratified by class."""
    test = np.flatnonzero(cohort_subjects == held_out)
    pool = np.flatnonzero(cohort_subjects != held_out)
    rng = np.random.default_rng([seed, *held_out.encode()])
    val = []
    for label in (0, 1):
        members = pool[y[pool] == label]
        n_val = max(1, int(round(val_fraction * members.size)))
        val.append(rng.choice(members, size=n_val, replace=False))
    val_idx = np.sort(np.concatenate(val))
    train_idx = np.setdiff1d(pool, val_idx)
    return train_idx, val_idx, test


def class_weights(y: np.ndarray) -> torch.Tensor:
    """Inverse class frequency, normalised so that a balanced set has weights 1."""
    counts = np.bincount(y, minlength=2).astype(np.float64)
    return torch.tensor(y.size / (2.0 * counts), dtype=torch.float32)


@torch.no_grad()
def logits(model: EEGNet, X: np.ndarray, scale: float, batch_size: int = 256) -> torch.Tensor:
    """Class logits for epochs ``X`` (volts), in eval mode, in batches."""
    model.eval()
    with torch.inference_mode():
        out = [
            model(torch.from_numpy(np.ascontiguousarray(X[start : start + batch_size], dtype=np.float32) * np.float32(scale)))
            for start in range(0, len(X), batch_size)
        ]
    return torch.cat(out) if out else torch.zeros((0, model.shape.n_classes))


def predict_proba(model: EEGNet, X: np.ndarray, scale: float) -> np.ndarray:
    """p(error) for epochs ``X`` (volts)."""
    return torch.softmax(logits(model, X, scale), dim=1)[:, 1].numpy()


def train_eegnet(
    X_train: np.ndarray, y_train: np.ndarray, X_val: np.ndarray, y_val: np.ndarray,
    shape: EEGNetShape, config: DecoderConfig, seed: int, on_epoch: Callable[[], None] | None = None,
) -> tuple[EEGNet, list[dict[str, float]], int]:
    """Adam on class-weighted cross-entropy with early stopping on validation loss.

    Returns the network with its best weights, the per-epoch history and the best epoch.
    """
    torch.manual_seed(seed)
    generator = torch.Generator().manual_seed(seed)
    model = EEGNet(shape)
    weights = class_weights(y_train)
    loss_fn = nn.CrossEntropyLoss(weight=weights)
    optimiser = torch.optim.Adam(model.parameters(), lr=config.lr)
    X_t = torch.from_numpy(np.ascontiguousarray(X_train, dtype=np.float32) * np.float32(config.scale))
    y_t = torch.from_numpy(y_train)
    best = (float("inf"), 0, copy.deepcopy(model.state_dict()))
    history = []
    for epoch in range(1, config.max_epochs + 1):
        model.train()
        order = torch.randperm(len(y_t), generator=generator)
        total, seen = 0.0, 0
        for start in range(0, len(order), config.batch_size):
            idx = order[start : start + config.batch_size]
            if len(idx) < 2:  # batch norm needs two samples
                continue
            optimiser.zero_grad()
            loss = loss_fn(model(X_t[idx]), y_t[idx])
            loss.backward()
            optimiser.step()
            model.apply_max_norm()
            total += loss.item() * len(idx)
            seen += len(idx)
        val_logits = logits(model, X_val, config.scale)
        val_loss = float(loss_fn(val_logits, torch.from_numpy(y_val)))
        val_acc = classification_metrics(torch.softmax(val_logits, 1)[:, 1].numpy(), y_val)["accuracy"]
        history.append({"epoch": epoch, "train_loss": total / max(seen, 1), "val_loss": val_loss, "val_accuracy": val_acc})
        if on_epoch is not None:
            on_epoch()
        if val_loss < best[0]:
            best = (val_loss, epoch, copy.deepcopy(model.state_dict()))
        elif epoch - best[1] >= config.patience:
            break
    model.load_state_dict(best[2])
    model.eval()
    return model, history, best[1]


@dataclass(frozen=True)
class FoldJob:
    """Everything one fold needs, picklable for a worker process."""

    held_out: str
    epochs_dir: str
    config: DecoderConfig
    work_dir: str
    threads: int


def _fold_files(work_dir: Path, subject: str) -> tuple[Path, Path]:
    return work_dir / f"sub-{subject}.pt", work_dir / f"sub-{subject}.json"


def keep_freed_memory() -> None:
    """Let glibc keep large freed blocks for reuse instead of unmapping them.

    Each training step allocates activation buffers of tens of MB; by default glibc maps
    and unmaps them every time, and zeroing fresh pages took a third of the CPU time
    (sys 12.1 s -> 0.7 s in the decoder benchmark's training loop). No-op off glibc.
    """
    try:
        libc = ctypes.CDLL("libc.so.6")
        libc.mallopt(-3, 1 << 30)  # M_MMAP_THRESHOLD: serve blocks below 1 GiB from the heap
        libc.mallopt(-1, (1 << 31) - 1)  # M_TRIM_THRESHOLD: do not give the heap top back eagerly
    except (OSError, AttributeError):
        pass


def train_fold(job: FoldJob, cohort: Cohort | None = None, on_epoch: Callable[[], None] | None = None) -> dict[str, Any]:
    """Train and test EEGNet and LDA for one held-out subject; results go to the work directory."""
    keep_freed_memory()
    torch.set_num_threads(job.threads)
    if cohort is None:
        cohort = load_cohort(EpochSet.load(Path(job.epochs_dir)))
    config = job.config
    train, val, test = fold_indices(cohort.subject, cohort.y, job.held_out, config.val_fraction, config.seed)
    shape = config.shape(cohort.X.shape[1], cohort.X.shape[2], cohort.sfreq)
    fold_seed = config.seed * 1000 + cohort.subjects.index(job.held_out)
    model, history, best_epoch = train_eegnet(cohort.X[train], cohort.y[train], cohort.X[val], cohort.y[val], shape, config, fold_seed, on_epoch)
    p_val = predict_proba(model, cohort.X[val], config.scale)
    p_test = predict_proba(model, cohort.X[test], config.scale)

    channels = lda_channels(cohort.ch_names)
    feats = lambda idx: window_means(cohort.X[idx] * config.scale, cohort.sfreq, config.lda_tmin, config.lda_tmax, config.lda_window, channels)  # noqa: E731
    lda = fit_lda(feats(train), cohort.y[train])
    lda_val = lda.predict_proba(feats(val))[:, 1]
    lda_test = lda.predict_proba(feats(test))[:, 1]

    def row(model: str, p_val: np.ndarray, p_test: np.ndarray, epochs_trained: int, best: int) -> dict[str, Any]:
        return {
            "subject": job.held_out, "model": model, "n_train": int(train.size), "n_val": int(val.size), "n_test": int(test.size),
            "pretrain_accuracy": classification_metrics(p_val, cohort.y[val])["accuracy"],
            **classification_metrics(p_test, cohort.y[test]), "epochs_trained": epochs_trained, "best_epoch": best,
        }

    rows = [row("eegnet", p_val, p_test, len(history), best_epoch), row("lda", lda_val, lda_test, 0, 0)]
    weights_path, result_path = _fold_files(Path(job.work_dir), job.held_out)
    with replace_atomically(weights_path) as tmp, open(tmp, "wb") as fh:  # a file object: torch names the archive
        torch.save(model.state_dict(), fh)  # after a path's stem (here with the pid), a stream's is fixed
    result = {"metrics": rows, "history": [{"subject": job.held_out, **h} for h in history], "indices": {"train": train.tolist(), "val": val.tolist(), "test": test.tolist()}}
    with replace_atomically(result_path) as tmp:  # the fold counts as done once this exists
        tmp.write_text(json.dumps(result))
    crash_point("decoder:fold-done")
    return result


def _check_cohort(epochs: EpochSet, cohort: Cohort) -> None:
    if len(cohort.subjects) < 2:
        raise BadInput(f"epoch set {epochs.key[:12]} has only subject {', '.join(cohort.subjects)}; leave-one-subject-out needs at least two.")
    for s in cohort.subjects:
        labels = cohort.y[cohort.subject == s]
        if labels.min() == labels.max():
            absent = "error" if labels.max() == 0 else "correct"
            raise BadInput(f"epoch set {epochs.key[:12]}: subject {s} has no {absent} epochs, so its fold cannot be scored.")


def write_csv(path: Path, rows: list[dict[str, Any]]) -> None:
    with open(path, "w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def run(config: DecoderConfig, epochs: EpochSet, store: Store, threads: int = 2, folds_parallel: int = 1, progress: Progress | None = None) -> Decoder:
    """Train every fold (or reuse the stored decoder) and store a Decoder artefact."""
    progress = progress or Silent()
    config.check()
    if threads < 1 or folds_parallel < 1:
        raise BadInput(f"--threads {threads} and --folds-parallel {folds_parallel} must be at least 1.")
    cohort = load_cohort(epochs)
    _check_cohort(epochs, cohort)
    folds = [match_subject(s, cohort.subjects, "--subjects") for s in config.subjects] if config.subjects else cohort.subjects
    config = DecoderConfig(**{**asdict(config), "subjects": tuple(folds) if config.subjects else None})
    shape = config.shape(cohort.X.shape[1], cohort.X.shape[2], cohort.sfreq)

    def build(staging: Path, work: Path) -> dict:
        work.mkdir(parents=True, exist_ok=True)
        todo = [s for s in folds if not _fold_files(work, s)[1].is_file()]
        if len(todo) < len(folds):
            progress.note(f"{len(folds) - len(todo)} fold(s) kept from an earlier, interrupted run")
        jobs = [FoldJob(s, str(epochs.directory), config, str(work), max(1, threads // folds_parallel)) for s in todo]
        if folds_parallel == 1:
            progress.start("LOSO folds (epochs)", len(jobs) * config.max_epochs, unit="epochs")
            for job in jobs:
                result = train_fold(job, cohort, on_epoch=progress.advance)
                progress.advance(config.max_epochs - len(result["history"]))  # early stopping skipped these
        else:
            progress.start("LOSO folds", len(jobs), unit="folds")
            context = multiprocessing.get_context("spawn")  # torch and fork do not mix
            with ProcessPoolExecutor(max_workers=folds_parallel, mp_context=context) as pool:
                for _ in pool.map(train_fold, jobs):
                    progress.advance()
        results = [json.loads(_fold_files(work, s)[1].read_text()) for s in folds]
        (staging / "folds").mkdir()
        for s in folds:
            shutil.copyfile(_fold_files(work, s)[0], staging / "folds" / f"sub-{s}.pt")
        np.savez_compressed(
            staging / Decoder.SPLITS,
            **{f"sub-{s}_{part}": np.asarray(r["indices"][part], dtype=np.int32) for s, r in zip(folds, results) for part in ("train", "val", "test")},
        )
        metrics = [row for r in results for row in r["metrics"]]
        write_csv(staging / Decoder.METRICS, metrics)
        write_csv(staging / Decoder.HISTORY, [h for r in results for h in r["history"]])
        (staging / Decoder.MODEL).write_text(json.dumps({"shape": asdict(shape), "scale": config.scale, "ch_names": cohort.ch_names, "sfreq": cohort.sfreq}, indent=2) + "\n")
        return Decoder.summarise(metrics) | {"threads": threads, "folds_parallel": folds_parallel}

    directory, reused = store.produce(
        Decoder.kind, Decoder.schema_version, *identity(config, epochs.key), build,
        on_wait=lambda: progress.note("another process is training this decoder; waiting for it"),
    )
    return Decoder.load(directory, reused)
