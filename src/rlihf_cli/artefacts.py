"""Typed artefacts: the objects stages hand each other instead of loose paths."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable, ClassVar, Iterable, TypeVar

import h5py
import numpy as np

from rlihf_cli.errors import BadInput
from rlihf_cli.store import MANIFEST, Store

A = TypeVar("A", bound="Artefact")


class Artefact:
    """A finished directory in the store, with its manifest."""

    kind: ClassVar[str]
    schema_version: ClassVar[int]
    made_by: ClassVar[str]  # the command that produces this kind, for hints

    def __init__(self, directory: Path, manifest: dict, reused: bool = False):
        self.directory = Path(directory)
        self.manifest = manifest
        self.reused = reused

    @property
    def key(self) -> str:
        return self.manifest["key"]

    @property
    def config(self) -> dict:
        return self.manifest["config"]

    @property
    def summary(self) -> dict:
        return self.manifest["summary"]

    @classmethod
    def load(cls: type[A], directory: Path, reused: bool = False) -> A:
        manifest = json.loads((Path(directory) / MANIFEST).read_text())
        if manifest["kind"] != cls.kind:
            raise BadInput(f"artefact {manifest['key'][:12]} is a {manifest['kind']} artefact, not {cls.kind}.")
        if manifest["schema_version"] != cls.schema_version:
            raise BadInput(
                f"artefact {manifest['key'][:12]} has {cls.kind} schema version {manifest['schema_version']}, "
                f"this rlihf reads version {cls.schema_version}; rerun `rlihf {cls.made_by}`."
            )
        return cls(directory, manifest, reused)

    @classmethod
    def resolve(cls: type[A], store: Store, key: str | None = None, where: Callable[[dict], bool] | None = None) -> A:
        """The artefact named by a key prefix, or else the newest one ``where`` accepts."""
        if key:
            manifest = store.find(key, cls.kind)
        else:
            manifest = store.newest(cls.kind, where)
            if manifest is None:
                raise BadInput(f"store '{store.root}' has no matching {cls.kind} artefact; run `rlihf {cls.made_by}` first.")
        return cls.load(store.directory_of(manifest))


@dataclass
class SubjectEpochs:
    """One subject's labelled epochs, as stored in an EpochSet."""

    subject: str
    X: np.ndarray  # float32 [n_epochs, n_channels, n_times], volts
    y: np.ndarray  # int8 [n_epochs], 1 = error, 0 = correct
    onset: np.ndarray  # int64 [n_epochs], onset sample at the epoch sampling rate, per source run
    run: np.ndarray  # int16 [n_epochs], index into ``sources``
    sources: list[dict[str, str]] = field(default_factory=list)  # [{"file": name, "sha256": hex}]
    n_rejected: int = 0

    @property
    def n_error(self) -> int:
        return int(np.sum(self.y == 1))

    @property
    def n_correct(self) -> int:
        return int(np.sum(self.y == 0))

    def write(self, group: h5py.Group) -> None:
        group.create_dataset("X", data=self.X.astype(np.float32, copy=False))
        group.create_dataset("y", data=self.y.astype(np.int8, copy=False))
        group.create_dataset("onset", data=self.onset.astype(np.int64, copy=False))
        group.create_dataset("run", data=self.run.astype(np.int16, copy=False))
        group.attrs["subject"] = self.subject
        group.attrs["source_files"] = [s["file"] for s in self.sources]
        group.attrs["source_sha256"] = [s["sha256"] for s in self.sources]
        group.attrs["n_rejected"] = self.n_rejected

    @classmethod
    def read(cls, group: h5py.Group) -> "SubjectEpochs":
        files = [str(f) for f in group.attrs["source_files"]]
        hashes = [str(h) for h in group.attrs["source_sha256"]]
        return cls(
            subject=str(group.attrs["subject"]),
            X=group["X"][()],
            y=group["y"][()],
            onset=group["onset"][()],
            run=group["run"][()],
            sources=[{"file": f, "sha256": h} for f, h in zip(files, hashes)],
            n_rejected=int(group.attrs["n_rejected"]),
        )


def match_subject(want: str, available: list[str], what: str = "subject") -> str:
    """Resolve a subject id as a user types it: '5' finds '05' (numeric ids compare as numbers)."""
    want = str(want).strip()
    for s in available:
        if s == want or (s.isdigit() and want.isdigit() and int(s) == int(want)):
            return s
    raise BadInput(f"{what}: there is no subject '{want}'; the subjects are {', '.join(available)}.")


def _h5_value(value: Any) -> Any:
    """HDF5 attributes as plain Python: strings, numbers and lists of them."""
    if isinstance(value, bytes):
        return value.decode()
    if isinstance(value, np.ndarray):
        return [_h5_value(v) for v in value.tolist()]
    if isinstance(value, np.generic):
        return value.item()
    return value


class EpochSet(Artefact):
    """Preprocessed, labelled EEG epochs of every subject, in one HDF5 file."""

    kind = "epochs"
    schema_version = 1
    made_by = "preprocess"
    FILE = "epochs.h5"

    @classmethod
    def save(cls, directory: Path, attrs: dict[str, Any], subjects: Iterable[SubjectEpochs]) -> dict:
        """Write ``epochs.h5``, one subject at a time; return the per-subject summary."""
        rows = []
        with h5py.File(Path(directory) / cls.FILE, "w") as h5:
            for name, value in attrs.items():
                h5.attrs[name] = value
            for subject in subjects:
                subject.write(h5.create_group(f"sub-{subject.subject}"))
                rows.append(
                    {"subject": subject.subject, "error": subject.n_error, "correct": subject.n_correct, "rejected": subject.n_rejected}
                )
        return {"subjects": len(rows), "epochs": sum(r["error"] + r["correct"] for r in rows), "per_subject": rows}

    @property
    def path(self) -> Path:
        return self.directory / self.FILE

    @property
    def attrs(self) -> dict[str, Any]:
        with h5py.File(self.path, "r") as h5:
            return {k: _h5_value(v) for k, v in h5.attrs.items()}

    @property
    def subjects(self) -> list[str]:
        with h5py.File(self.path, "r") as h5:
            return [str(h5[g].attrs["subject"]) for g in h5]

    def subject(self, subject: str) -> SubjectEpochs:
        subject = match_subject(subject, self.subjects, f"epoch set {self.key[:12]}")
        with h5py.File(self.path, "r") as h5:
            return SubjectEpochs.read(h5[f"sub-{subject}"])


class Decoder(Artefact):
    """Leave-one-subject-out EEGNet error decoders (one per held-out subject) and their metrics."""

    kind = "decoder"
    schema_version = 1
    made_by = "pretrain-decoder"
    METRICS = "metrics.csv"  # one row per fold and model (eegnet, lda)
    HISTORY = "history.csv"  # one row per fold and training epoch
    MODEL = "model.json"  # architecture, input scale, channels, sampling rate
    SPLITS = "splits.npz"  # per fold: indices (into the epoch set's concatenated subjects) of train, val, test
    _INTEGER_COLUMNS = ("n_train", "n_val", "n_test", "tn", "fp", "fn", "tp", "epochs_trained", "best_epoch")

    @staticmethod
    def summarise(metrics: list[dict[str, Any]]) -> dict[str, Any]:
        """Mean and range of held-out accuracy per model, for the manifest."""
        summary: dict[str, Any] = {"folds": len({r["subject"] for r in metrics})}
        for model in sorted({r["model"] for r in metrics}):
            acc = [float(r["accuracy"]) for r in metrics if r["model"] == model]
            bacc = [float(r["balanced_accuracy"]) for r in metrics if r["model"] == model]
            summary[f"{model}_accuracy_mean"] = round(float(np.mean(acc)), 4)
            summary[f"{model}_accuracy_range"] = [round(min(acc), 4), round(max(acc), 4)]
            summary[f"{model}_balanced_accuracy_mean"] = round(float(np.mean(bacc)), 4)
        return summary

    def metrics(self) -> list[dict[str, Any]]:
        import csv

        with open(self.directory / self.METRICS, newline="") as fh:
            rows = list(csv.DictReader(fh))
        for row in rows:
            for name, value in row.items():
                if name not in ("subject", "model"):
                    row[name] = int(value) if name in self._INTEGER_COLUMNS else float(value)
        return rows

    def split(self, subject: str) -> dict[str, np.ndarray]:
        """The fold's train / val / test epoch indices, in the epoch set's subject order."""
        subject = match_subject(subject, self.folds, f"decoder {self.key[:12]}")
        with np.load(self.directory / self.SPLITS) as npz:
            return {part: npz[f"sub-{subject}_{part}"] for part in ("train", "val", "test")}

    @property
    def model_info(self) -> dict[str, Any]:
        return json.loads((self.directory / self.MODEL).read_text())

    @property
    def folds(self) -> list[str]:
        return sorted(p.stem.removeprefix("sub-") for p in (self.directory / "folds").glob("sub-*.pt"))

    def check_compatible(self, epochs: "EpochSet") -> None:
        """Refuse an epoch set whose channels or epoch length differ from what the decoder was trained on."""
        info, attrs = self.model_info, epochs.attrs
        if list(attrs["ch_names"]) != info["ch_names"] or int(attrs["n_times"]) != info["shape"]["n_times"]:
            raise BadInput(
                f"epoch set {epochs.key[:12]} has {len(attrs['ch_names'])} channels x {attrs['n_times']} samples, but decoder "
                f"{self.key[:12]} expects {len(info['ch_names'])} channels ({', '.join(info['ch_names'][:3])}, ...) x {info['shape']['n_times']} samples."
            )

    def fold(self, subject: str):
        """The decoder for ``subject``: the fold in which that subject was held out."""
        import torch

        from rlihf_cli.eeg.fold_decoder import FoldDecoder
        from rlihf_cli.eeg.eegnet import EEGNet, EEGNetShape

        subject = match_subject(subject, self.folds, f"decoder {self.key[:12]}")
        info = self.model_info
        model = EEGNet(EEGNetShape(**info["shape"]))
        model.load_state_dict(torch.load(self.directory / "folds" / f"sub-{subject}.pt", weights_only=True))
        return FoldDecoder(subject, model, info["scale"], info["ch_names"])


class Policy(Artefact):
    """A finished SAC run: every checkpoint, the final model, the episode log and the feedback summary."""

    kind = "policy"
    schema_version = 1
    made_by = "train"
    CHECKPOINTS = "checkpoints"  # step_0010000.zip, ... (SB3 SAC.load opens each)
    FINAL = "final.zip"
    EPISODES = "episodes.csv"  # one row per training episode
    FEEDBACK = "feedback.json"  # decoder online accuracy and mean p(error) per observer label (rlihf), else null

    def checkpoints(self) -> list[tuple[int, Path]]:
        """(step, path) of every checkpoint, in training order."""
        paths = sorted((self.directory / self.CHECKPOINTS).glob("step_*.zip"))
        return [(int(p.stem.removeprefix("step_")), p) for p in paths]

    def load_model(self, path: Path | None = None, device: str = "cpu"):
        """The final model (or the checkpoint at ``path``) as an SB3 SAC."""
        from stable_baselines3 import SAC

        return SAC.load(path or self.directory / self.FINAL, device=device)

    def episode_table(self):
        """The training episode log as a typed pandas frame (``rl/episode_log.py``)."""
        from rlihf_cli.rl.episode_log import EPISODE_LOG

        return EPISODE_LOG.read(self.directory / self.EPISODES)

    def episodes(self) -> list[dict[str, Any]]:
        """The episode log as rows of plain values; columns an older log lacks are None."""
        from rlihf_cli.rl.episode_log import EPISODE_LOG

        return EPISODE_LOG.records(self.episode_table())

    @property
    def feedback(self) -> dict[str, Any] | None:
        return json.loads((self.directory / self.FEEDBACK).read_text())


class Evaluation(Artefact):
    """Rollouts of every checkpoint of one policy (or of a reference policy) with the thesis's metrics."""

    kind = "evaluation"
    schema_version = 1
    made_by = "evaluate"
    ROLLOUTS = "rollouts.csv"  # one row per checkpoint step and rollout
    TRAJECTORIES = "trajectories.npz"  # step_<N>_rollout_<i>_eef [steps + 1, 3] and ..._ideal [k, 3]
    _INTEGER_COLUMNS = ("step", "rollout", "seed", "steps", "collisions")

    @staticmethod
    def summarise(rows: list[dict[str, Any]]) -> dict[str, Any]:
        """Per checkpoint: success rate and mean +- std of the unified return (for the manifest)."""
        curve = []
        for step in sorted({int(r["step"]) for r in rows}):
            at = [r for r in rows if int(r["step"]) == step]
            returns = [float(r["return_unified"]) for r in at]
            curve.append({
                "step": step,
                "success_rate": round(float(np.mean([bool(r["success"]) for r in at])), 3),
                "return_mean": round(float(np.mean(returns)), 3),
                "return_std": round(float(np.std(returns)), 3),
            })
        return {"rollouts": len(rows), "checkpoints": len(curve), "curve": curve}

    def rows(self) -> list[dict[str, Any]]:
        import csv

        with open(self.directory / self.ROLLOUTS, newline="") as fh:
            rows = list(csv.DictReader(fh))
        for row in rows:
            for name, value in row.items():
                row[name] = value == "True" if name == "success" else int(value) if name in self._INTEGER_COLUMNS else float(value)
        return rows

    def trajectory(self, step: int, rollout: int) -> tuple[np.ndarray, np.ndarray]:
        """The executed end-effector path and the ideal path of one rollout."""
        with np.load(self.directory / self.TRAJECTORIES) as npz:
            return npz[f"step_{step}_rollout_{rollout}_eef"], npz[f"step_{step}_rollout_{rollout}_ideal"]


class Report(Artefact):
    """The thesis's table, statistics and figures for the evaluations it was built from."""

    kind = "report"
    schema_version = 2  # 2: the top-view trajectory figure
    made_by = "report"
    MARKDOWN = "report.md"
    HTML = "report.html"  # self-contained: figures embedded
    TABLE = "phase_table.csv"
    TESTS = "comparisons.csv"

    def files(self) -> list[str]:
        return sorted(self.manifest["files"])
