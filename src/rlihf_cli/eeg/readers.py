"""Finding and opening recordings through MNE's readers, with errors that name the file."""

from __future__ import annotations

import hashlib
import re
from dataclasses import dataclass
from pathlib import Path

import mne
import numpy as np

from rlihf_cli.eeg.spec import DatasetSpec
from rlihf_cli.errors import BadInput
from rlihf_cli.store import canonical_json, sha256_file

_BRAINVISION_BYTES = {"INT_16": 2, "INT_32": 4, "IEEE_FLOAT_32": 4}


@dataclass(frozen=True)
class Recording:
    """One recording file (and its companion files) of one subject."""

    path: Path  # the file the reader opens
    subject: str
    files: tuple[Path, ...]  # every file whose bytes make up the recording


def _header_fields(vhdr: Path) -> dict[str, str]:
    fields = {}
    for line in vhdr.read_text(encoding="utf-8", errors="replace").splitlines():
        if "=" in line and not line.lstrip().startswith(";"):
            name, _, value = line.partition("=")
            fields.setdefault(name.strip(), value.split(";")[0].strip())
    return fields


def _brainvision_files(vhdr: Path) -> tuple[Path, ...]:
    header = _header_fields(vhdr)
    files = [vhdr]
    for field in ("DataFile", "MarkerFile"):
        if field not in header:
            raise BadInput(f"{vhdr}: the header names no {field}; it is not a BrainVision header.")
        companion = vhdr.parent / header[field]
        if not companion.is_file():
            raise BadInput(f"{vhdr}: its {field.replace('File', '').lower()} file {companion.name} is missing.")
        files.append(companion)
    return tuple(files)


def _companions(path: Path, reader: str) -> tuple[Path, ...]:
    if reader == "brainvision":
        return _brainvision_files(path)
    if reader == "eeglab" and path.with_suffix(".fdt").is_file():
        return (path, path.with_suffix(".fdt"))
    return (path,)


def find_recordings(raw_dir: Path, spec: DatasetSpec) -> list[Recording]:
    """Every recording in ``raw_dir`` that the spec's pattern matches, sorted by path."""
    raw_dir = Path(raw_dir)
    if not raw_dir.is_dir():
        raise BadInput(f"raw directory {raw_dir} does not exist or is not a directory.")
    paths = sorted(p for p in raw_dir.glob(spec.glob) if p.is_file())
    if not paths:
        raise BadInput(f"raw directory {raw_dir} has no recordings matching '{spec.glob}' (reader '{spec.reader}').")
    return [Recording(path=p, subject=_safe_subject(spec.subject_of(p)), files=_companions(p, spec.reader)) for p in paths]


def _safe_subject(subject: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]", "_", subject)


def hash_recordings(recordings: list[Recording], raw_dir: Path) -> dict[Path, str]:
    """sha256 over each recording's files (relative names and bytes)."""
    hashes = {}
    for rec in recordings:
        parts = [{"file": f.relative_to(raw_dir).as_posix(), "sha256": sha256_file(f)} for f in rec.files]
        hashes[rec.path] = hashlib.sha256(canonical_json(parts).encode()).hexdigest()
    return hashes


def combined_hash(hashes: dict[Path, str], raw_dir: Path) -> str:
    listing = sorted((p.relative_to(raw_dir).as_posix(), h) for p, h in hashes.items())
    return hashlib.sha256(canonical_json(listing).encode()).hexdigest()


def _check_brainvision_complete(vhdr: Path) -> None:
    """A truncated .eeg shows as a partial sample frame or as markers past the end of data."""
    header = _header_fields(vhdr)
    n_channels = int(header.get("NumberOfChannels", "0") or 0)
    width = _BRAINVISION_BYTES.get(header.get("BinaryFormat", ""), 0)
    if header.get("DataFormat", "BINARY") != "BINARY" or not n_channels or not width:
        return
    eeg = vhdr.parent / header["DataFile"]
    size = eeg.stat().st_size
    frame = n_channels * width
    if size == 0 or size % frame:
        raise BadInput(f"{eeg}: {size} bytes is not a whole number of {n_channels}-channel samples; the file is truncated.")
    n_samples = size // frame
    last = 0
    for line in (vhdr.parent / header["MarkerFile"]).read_text(encoding="utf-8", errors="replace").splitlines():
        match = re.match(r"Mk\d+=[^,]*,[^,]*,(\d+)", line.strip())
        if match:
            last = max(last, int(match.group(1)))
    if last > n_samples:
        raise BadInput(f"{eeg}: markers run to sample {last} but the data end at sample {n_samples}; the file is truncated.")


def read_raw(recording: Recording, reader: str, preload: bool) -> mne.io.BaseRaw:
    """Open a recording with MNE; any reader failure becomes one sentence naming the file."""
    path = recording.path
    if reader == "brainvision":
        _check_brainvision_complete(path)
    open_raw = {
        "brainvision": mne.io.read_raw_brainvision,
        "edf": mne.io.read_raw_edf,
        "bdf": mne.io.read_raw_bdf,
        "fif": mne.io.read_raw_fif,
        "eeglab": mne.io.read_raw_eeglab,
    }[reader]
    try:
        raw = open_raw(path, preload=preload, verbose="error")
    except BadInput:
        raise
    except Exception as exc:  # MNE raises many types; the user needs the file and the reason
        reason = " ".join(str(exc).split()) or type(exc).__name__
        raise BadInput(f"{path}: MNE's {reader} reader could not read it ({reason.rstrip('.')}).") from None
    _annotate_stim_events(raw)
    return raw


def _annotate_stim_events(raw: mne.io.BaseRaw) -> None:
    """FIF files often carry triggers on a stim channel: turn those into annotations."""
    if len(raw.annotations) or not any(t == "stim" for t in raw.get_channel_types()):
        return
    events = mne.find_events(raw, shortest_event=1, verbose="error")
    if len(events):
        raw.set_annotations(
            mne.annotations_from_events(events, raw.info["sfreq"], first_samp=raw.first_samp, orig_time=raw.annotations.orig_time, verbose="error")
        )


def label_counts(raw: mne.io.BaseRaw, spec: DatasetSpec) -> tuple[int, int, list[str]]:
    """(error markers, correct markers, distinct marker descriptions) of a recording."""
    labels = [spec.label(d) for d in raw.annotations.description]
    return labels.count(1), labels.count(0), sorted(set(raw.annotations.description))


def labelled_events(raw: mne.io.BaseRaw, spec: DatasetSpec) -> np.ndarray:
    """MNE events ``[sample, 0, id]`` with id 2 = error, 1 = correct, at the raw's current rate."""
    event_id = {}
    for description in set(raw.annotations.description):
        label = spec.label(description)
        if label is not None:
            event_id[description] = 2 if label else 1
    events, _ = mne.events_from_annotations(raw, event_id=event_id, verbose="error")
    return events
