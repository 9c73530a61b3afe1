"""The preprocess stage: raw recordings -> filtered, re-referenced, resampled, labelled epochs.

Per the thesis: band-pass 1-20 Hz, re-reference (average), resample to 256 Hz, cut 2 s
epochs after each feedback onset and label them error or correct. Every recording is
checked (headers and markers only) before any is processed, so bad input fails fast;
subjects are processed one at a time, each kept in the work directory as soon as it is
done, so memory is bounded by one recording and an interrupted run resumes.
"""

from __future__ import annotations

import threading
from pathlib import Path
from typing import Any, Callable

import h5py
import mne
import numpy as np

from rlihf_cli.artefacts import EpochSet, SubjectEpochs
from rlihf_cli.eeg.readers import Recording, combined_hash, find_recordings, hash_recordings, label_counts, labelled_events, read_raw
from rlihf_cli.eeg.preprocess_config import PreprocessConfig
from rlihf_cli.eeg.spec import DatasetSpec
from rlihf_cli.errors import BadInput
from rlihf_cli.faults import crash_point
from rlihf_cli.progress import Progress, Silent
from rlihf_cli.durable import replace_atomically
from rlihf_cli.store import Store


def _channels_of(raw: mne.io.BaseRaw, spec: DatasetSpec, path: Path) -> list[str]:
    if spec.channels is None:
        return [raw.ch_names[i] for i in mne.pick_types(raw.info, eeg=True)]
    missing = [c for c in spec.channels if c not in raw.ch_names]
    if missing:
        raise BadInput(f"{path}: lacks channel(s) {', '.join(missing)} named in spec '{spec.name}'.")
    return list(spec.channels)


def check_recordings(recordings: list[Recording], config: PreprocessConfig) -> tuple[list[str], dict[Path, mne.io.BaseRaw]]:
    """Open every header and marker file; raise on the first problem.

    Returns the channel list and the opened (not yet loaded) recordings, so that
    processing does not parse the headers again.
    """
    spec = config.spec
    opened: dict[Path, mne.io.BaseRaw] = {}
    channels: list[str] | None = None
    first: Path | None = None
    per_subject: dict[str, list[int]] = {}
    for rec in recordings:
        raw = opened[rec.path] = read_raw(rec, spec.reader, preload=False)
        sfreq = raw.info["sfreq"]
        if sfreq < config.sfreq:
            raise BadInput(f"{rec.path}: sampling rate {sfreq:g} Hz is below the target --sfreq {config.sfreq:g} Hz.")
        picked = _channels_of(raw, spec, rec.path)
        if not picked:
            raise BadInput(f"{rec.path}: has no EEG channels.")
        if config.reference != "average":
            missing = [c for c in config.reference_channels if c not in picked]
            if missing:
                raise BadInput(f"{rec.path}: --reference channel(s) {', '.join(missing)} are not among its EEG channels.")
        if channels is None:
            channels, first = picked, rec.path
        elif picked != channels:
            raise BadInput(
                f"{rec.path}: its channels ({', '.join(picked[:4])}, ...; {len(picked)} in all) differ from those of {first} "
                f"({len(channels)}); list the channels to keep in a spec's 'channels'."
            )
        n_error, n_correct, descriptions = label_counts(raw, spec)
        if n_error + n_correct == 0:
            shown = ", ".join(descriptions[:8]) or "none"
            raise BadInput(
                f"{rec.path}: has no feedback markers (error codes {list(spec.error_codes)}, correct codes "
                f"{list(spec.correct_codes)} in spec '{spec.name}'); its markers are: {shown}."
            )
        counts = per_subject.setdefault(rec.subject, [0, 0])
        counts[0] += n_error
        counts[1] += n_correct
    for subject, (n_error, n_correct) in per_subject.items():
        if n_error == 0 or n_correct == 0:
            absent = "error" if n_error == 0 else "correct"
            files = ", ".join(str(r.path) for r in recordings if r.subject == subject)
            raise BadInput(f"{files}: has no {absent} feedback markers, so subject {subject} cannot be labelled both ways.")
    assert channels is not None
    return channels, opened


def preprocess_recording(raw: mne.io.BaseRaw, config: PreprocessConfig, channels: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """One opened recording through the MNE pipeline: (X float32, y, onset samples, rejected count)."""
    raw.load_data(verbose="error")
    if raw.ch_names != channels:  # picking copies the data, and MNE is slower on the copy: only when needed
        raw.pick(channels)
    raw.filter(config.l_freq, config.h_freq, n_jobs=1, verbose="error")
    raw.set_eeg_reference(config.reference_channels, projection=False, verbose="error")
    raw.resample(config.sfreq, method="polyphase", verbose="error")
    events = labelled_events(raw, config.spec)
    epochs = mne.Epochs(
        raw,
        events,
        event_id={k: v for k, v in {"correct": 1, "error": 2}.items() if v in events[:, 2]},
        tmin=config.tmin,
        tmax=config.tmin + (config.n_times - 1) / config.sfreq,
        baseline=None,
        reject=None if config.reject_uv is None else {"eeg": config.reject_uv * 1e-6},
        picks="all",
        preload=True,
        verbose="error",
    )
    rejected = sum(1 for log in epochs.drop_log if log and log[0] not in ("NO_DATA", "TOO_SHORT", "IGNORED"))
    if len(epochs):
        X = epochs.get_data(copy=False).astype(np.float32)
    else:  # every epoch rejected
        X = np.zeros((0, len(channels), config.n_times), np.float32)
    y = (epochs.events[:, 2] == 2).astype(np.int8)
    onset = epochs.events[:, 0] - raw.first_samp
    return X, y, onset, rejected


def preprocess_subject(
    subject: str,
    recordings: list[Recording],
    opened: dict[Path, mne.io.BaseRaw],
    config: PreprocessConfig,
    channels: list[str],
    hashes: dict[Path, str],
    raw_dir: Path,
) -> SubjectEpochs:
    """All runs of one subject; each opened recording is released once processed."""
    parts = [preprocess_recording(opened.pop(rec.path), config, channels) for rec in recordings]
    X = np.concatenate([p[0] for p in parts]) if parts else np.zeros((0, len(channels), config.n_times), np.float32)
    y = np.concatenate([p[1] for p in parts])
    if not (y == 1).any() or not (y == 0).any():
        absent = "error" if not (y == 1).any() else "correct"
        raise BadInput(
            f"subject {subject}: peak-to-peak rejection at --reject-uv {config.reject_uv} left no {absent} epochs; raise the threshold."
        )
    return SubjectEpochs(
        subject=subject,
        X=X,
        y=y,
        onset=np.concatenate([p[2] for p in parts]),
        run=np.concatenate([np.full(len(p[1]), i, np.int16) for i, p in enumerate(parts)]),
        sources=[{"file": rec.path.relative_to(raw_dir).as_posix(), "sha256": hashes[rec.path]} for rec in recordings],
        n_rejected=sum(p[3] for p in parts),
    )


def _save_part(path: Path, subject: SubjectEpochs) -> None:
    with replace_atomically(path) as tmp, h5py.File(tmp, "w") as h5:
        subject.write(h5.create_group("subject"))


def _load_part(path: Path) -> SubjectEpochs:
    with h5py.File(path, "r") as h5:
        return SubjectEpochs.read(h5["subject"])


def _hash_in_background(recordings: list[Recording], raw_dir: Path) -> Callable[[], dict[Path, str]]:
    """Hash the files on another core while the headers are checked; returns a waiter.

    A daemon thread, so a bad-input exit does not wait for it; sha256 releases the GIL.
    """
    result: dict[str, Any] = {}

    def work() -> None:
        try:
            result["hashes"] = hash_recordings(recordings, raw_dir)
        except BaseException as exc:  # handed to the waiting thread
            result["error"] = exc

    thread = threading.Thread(target=work, name="rlihf-hash", daemon=True)
    thread.start()

    def wait() -> dict[Path, str]:
        thread.join()
        if "error" in result:
            raise result["error"]
        return result["hashes"]

    return wait


def run(config: PreprocessConfig, raw_dir: Path, store: Store, progress: Progress | None = None) -> EpochSet:
    """Preprocess every recording in ``raw_dir`` into an EpochSet (reused if already stored)."""
    progress = progress or Silent()
    config.check()
    raw_dir = Path(raw_dir)
    recordings = find_recordings(raw_dir, config.spec)
    hashes_done = _hash_in_background(recordings, raw_dir)
    channels, opened = check_recordings(recordings, config)
    hashes = hashes_done()
    source_hash = combined_hash(hashes, raw_dir)
    subjects: dict[str, list[Recording]] = {}
    for rec in recordings:
        subjects.setdefault(rec.subject, []).append(rec)

    def build(staging: Path, work: Path) -> dict:
        work.mkdir(parents=True, exist_ok=True)
        progress.start("preprocess", len(subjects))
        for subject, recs in subjects.items():
            part = work / f"sub-{subject}.h5"
            if part.is_file():
                progress.note(f"sub-{subject}: resumed from an earlier, interrupted run")
            else:
                _save_part(part, preprocess_subject(subject, recs, opened, config, channels, hashes, raw_dir))
                crash_point("preprocess:subject-done")
            progress.advance()
        attrs = {
            "sfreq": config.sfreq,
            "ch_names": channels,
            "l_freq": config.l_freq,
            "h_freq": config.h_freq,
            "reference": config.reference,
            "tmin": config.tmin,
            "tmax": config.tmax,
            "n_times": config.n_times,
            "unit": "V",
            "labels": "1 = error, 0 = correct",
            "spec": config.spec.name,
            "source_sha256": source_hash,
        }
        summary = EpochSet.save(staging, attrs, (_load_part(work / f"sub-{s}.h5") for s in subjects))
        summary.update(channels=len(channels), n_times=config.n_times, sfreq=config.sfreq)
        return summary

    directory, reused = store.produce(
        EpochSet.kind, EpochSet.schema_version, config.to_config(), {"raw": source_hash}, build,
        on_wait=lambda: progress.note("another process is computing this epoch set; waiting for it"),
    )
    return EpochSet.load(directory, reused)
