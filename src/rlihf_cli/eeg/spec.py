"""Dataset specs: how a lab's recordings map to error/correct epochs, without code changes.

A spec names the reader, which files are recordings, how to find the subject in a file
name, the marker codes of error and correct feedback, and optionally the channels to
keep. The built-in spec describes the synthetic cohort; ``--spec FILE`` reads a TOML
file with the same fields::

    name = "my-lab-errp"
    reader = "brainvision"          # brainvision | edf | bdf | fif | eeglab
    pattern = "**/*.vhdr"           # optional; default: every file of the reader's type
    subject_regex = "sub-([A-Za-z0-9]+)"
    error_codes = ["S 20", 21]      # an int matches "S 21", "Stimulus/S 21" and "21"
    correct_codes = ["S 10"]
    channels = ["Fz", "FCz", "Cz"]  # optional; default: every EEG channel
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import asdict, dataclass, fields
from pathlib import Path
from typing import Any

from rlihf_cli.eeg.synth import CORRECT_CODE, ERROR_CODE
from rlihf_cli.errors import BadInput

READER_EXTENSIONS = {"brainvision": ".vhdr", "edf": ".edf", "bdf": ".bdf", "fif": ".fif", "eeglab": ".set"}

Code = str | int


@dataclass(frozen=True)
class DatasetSpec:
    """Where the recordings are and what their markers mean."""

    name: str
    error_codes: tuple[Code, ...]
    correct_codes: tuple[Code, ...]
    reader: str = "brainvision"
    pattern: str | None = None
    subject_regex: str = r"sub-([A-Za-z0-9]+)"
    channels: tuple[str, ...] | None = None

    @property
    def glob(self) -> str:
        return self.pattern or f"**/*{READER_EXTENSIONS[self.reader]}"

    def to_config(self) -> dict[str, Any]:
        config = asdict(self)
        for name in ("error_codes", "correct_codes", "channels"):
            if config[name] is not None:
                config[name] = list(config[name])
        return config

    def label(self, description: str) -> int | None:
        """1 for an error marker, 0 for a correct one, None for any other marker."""
        if any(code_matches(code, description) for code in self.error_codes):
            return 1
        if any(code_matches(code, description) for code in self.correct_codes):
            return 0
        return None

    def subject_of(self, path: Path) -> str:
        match = re.search(self.subject_regex, path.name)
        return match.group(1) if match else path.stem


def _normalise(text: str) -> str:
    return " ".join(str(text).split()).lower()


def code_matches(code: Code, description: str) -> bool:
    """Whether a spec code names a marker description (as MNE reports it, e.g. 'Stimulus/S 20')."""
    description = _normalise(description)
    bare = description.split("/", 1)[1] if "/" in description else description
    if isinstance(code, int):
        return bare in (str(code), f"s {code}") and (description == bare or description.startswith("stimulus/"))
    code = _normalise(code)
    return code in (description, bare)


SYNTHETIC_SPEC = DatasetSpec(
    name="rlihf-synthetic",
    reader="brainvision",
    error_codes=(f"S {ERROR_CODE}",),
    correct_codes=(f"S {CORRECT_CODE}",),
)


def _codes(value: Any, field_name: str, path: Path) -> tuple[Code, ...]:
    if not isinstance(value, list) or not value or not all(isinstance(v, (str, int)) and not isinstance(v, bool) for v in value):
        raise BadInput(f"spec {path}: '{field_name}' must be a non-empty list of marker codes (strings or integers).")
    return tuple(value)


def load_spec(path: Path) -> DatasetSpec:
    """Read and check a TOML dataset spec."""
    path = Path(path)
    if not path.is_file():
        raise BadInput(f"spec file {path} does not exist.")
    try:
        raw = tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise BadInput(f"spec {path} is not valid TOML: {exc}.") from None
    known = {f.name for f in fields(DatasetSpec)}
    unknown = sorted(set(raw) - known)
    if unknown:
        raise BadInput(f"spec {path} has unknown field(s) {', '.join(unknown)}; known fields are {', '.join(sorted(known))}.")
    for required in ("name", "error_codes", "correct_codes"):
        if required not in raw:
            raise BadInput(f"spec {path} lacks the required field '{required}'.")
    if not isinstance(raw["name"], str) or not raw["name"]:
        raise BadInput(f"spec {path}: 'name' must be a non-empty string.")
    reader = raw.get("reader", "brainvision")
    if reader not in READER_EXTENSIONS:
        raise BadInput(f"spec {path}: reader '{reader}' is not one of {', '.join(READER_EXTENSIONS)}.")
    error_codes = _codes(raw["error_codes"], "error_codes", path)
    correct_codes = _codes(raw["correct_codes"], "correct_codes", path)
    overlap = set(map(str, error_codes)) & set(map(str, correct_codes))
    if overlap:
        raise BadInput(f"spec {path}: code(s) {', '.join(sorted(overlap))} are both error and correct codes.")
    pattern = raw.get("pattern")
    if pattern is not None and (not isinstance(pattern, str) or not pattern):
        raise BadInput(f"spec {path}: 'pattern' must be a non-empty glob string.")
    subject_regex = raw.get("subject_regex", DatasetSpec.subject_regex)
    try:
        compiled = re.compile(subject_regex)
    except (re.error, TypeError) as exc:
        raise BadInput(f"spec {path}: 'subject_regex' is not a valid regular expression ({exc}).") from None
    if compiled.groups != 1:
        raise BadInput(f"spec {path}: 'subject_regex' must have exactly one capture group, the subject id.")
    channels = raw.get("channels")
    if channels is not None:
        if not isinstance(channels, list) or not channels or not all(isinstance(c, str) for c in channels):
            raise BadInput(f"spec {path}: 'channels' must be a non-empty list of channel names.")
        if len(set(channels)) != len(channels):
            raise BadInput(f"spec {path}: 'channels' lists a channel twice.")
        channels = tuple(channels)
    return DatasetSpec(
        name=raw["name"],
        reader=reader,
        pattern=pattern,
        subject_regex=subject_regex,
        error_codes=error_codes,
        correct_codes=correct_codes,
        channels=channels,
    )
