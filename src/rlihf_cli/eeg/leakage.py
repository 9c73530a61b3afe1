"""Whether a decoder fold could already have seen the EEG it is asked to judge.

Leave-one-subject-out keeps each fold's training data apart from its held-out subject by
subject id, inside the epoch set the decoder was trained on. An epoch set replayed through
the decoder later (``rlihf train --epochs KEY``) need not keep that promise: it may give one
person's recording to another subject id, or hold a recording under two ids. Only the
recordings' bytes tell, so the check compares the sha256 of a subject's source files with
those of the epochs the subject's fold was trained and validated on (the decoder's stored
split).
"""

from __future__ import annotations

import numpy as np

from rlihf_cli.artefacts import Decoder, EpochSet, SubjectEpochs, match_subject
from rlihf_cli.errors import BadInput
from rlihf_cli.store import MANIFEST, Store


def _epoch_sources(part: SubjectEpochs) -> list[dict | None]:
    """The source record (file, sha256) of each of a subject's epochs; None where none is recorded."""
    return [part.sources[r] if 0 <= r < len(part.sources) else None for r in part.run.tolist()]


def trained_on(decoder: Decoder, epochs: EpochSet) -> EpochSet:
    """The epoch set the decoder was trained on: ``epochs`` itself, or the one in the store both live in."""
    key = decoder.manifest["inputs"]["epochs"]
    if epochs.key == key:
        return epochs
    store = Store(decoder.directory.parent.parent)  # <root>/<kind>/<key>/
    if not (store.artefact_dir(EpochSet.kind, key) / MANIFEST).is_file():
        raise BadInput(
            f"decoder {decoder.key[:12]} was trained on epoch set {key[:12]}, which is no longer in store '{store.root}', so "
            f"whether its folds saw the recordings of epoch set {epochs.key[:12]} cannot be checked."
        )
    return EpochSet.load(store.artefact_dir(EpochSet.kind, key))


def fold_training_sources(decoder: Decoder, training: EpochSet, subject: str) -> list[tuple[str, dict | None]]:
    """(subject, source record) of every epoch the fold for ``subject`` was trained or validated on."""
    per_epoch = [(s, source) for s in training.subjects for source in _epoch_sources(training.subject(s))]
    split = decoder.split(subject)
    return [per_epoch[i] for i in np.concatenate([split["train"], split["val"]]).tolist()]


def check_no_leakage(decoder: Decoder, epochs: EpochSet, subject: str) -> None:
    """Refuse to replay ``subject``'s epochs from ``epochs`` through the decoder's fold for that subject
    when any of their source files (by sha256) is among the data that fold was trained or validated on.

    With the decoder's own epoch set, epochs without a recorded source are judged by subject id
    (leave-one-subject-out); with another epoch set, sources must be recorded on both sides, or
    the set is refused as unverifiable.
    """
    subject = match_subject(subject, decoder.folds, f"decoder {decoder.key[:12]} (its folds)")
    training = trained_on(decoder, epochs)
    seen = fold_training_sources(decoder, training, subject)
    replayed = match_subject(subject, epochs.subjects, f"epoch set {epochs.key[:12]}")
    sources = _epoch_sources(epochs.subject(replayed))
    own = training.key == epochs.key
    if own and any(owner == subject for owner, _ in seen):
        raise BadInput(f"decoder {decoder.key[:12]}'s fold for subject {subject} was trained on that subject's own epochs; retrain it with `rlihf pretrain-decoder`.")
    if not own and (None in sources or any(source is None for _, source in seen)):
        raise BadInput(
            f"epoch set {epochs.key[:12]} or decoder {decoder.key[:12]}'s epoch set {training.key[:12]} records no source files for "
            f"some epochs, so whether the fold for subject {subject} was trained on the replayed recordings cannot be checked; "
            "replay the decoder's own epoch set (leave out --epochs)."
        )
    seen_by_hash = {source["sha256"]: (owner, source["file"]) for owner, source in seen if source is not None}
    for source in sources:
        if source is not None and source["sha256"] in seen_by_hash:
            owner, file = seen_by_hash[source["sha256"]]
            raise BadInput(
                f"epoch set {epochs.key[:12]}'s subject {replayed} replays {source['file']} (sha256 {source['sha256'][:12]}), a recording "
                f"decoder {decoder.key[:12]}'s fold for subject {subject} was trained on (as subject {owner}'s {file}), so its feedback "
                "would leak; replay epochs the fold has not seen or pretrain a decoder on this epoch set."
            )
