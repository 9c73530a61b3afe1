"""Tables with declared column types, written and read through pandas.

Each table the tool keeps as CSV (episode logs, rollouts, metrics) has one
:class:`TableSpec`: its columns in order, each with a pandas dtype. Reading a file
applies those dtypes, so a value has one type wherever it is read; a column that an
older file lacks comes back empty (missing values) instead of failing.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable

import pandas as pd

from rlihf_cli.durable import replace_atomically


@dataclass(frozen=True)
class TableSpec:
    name: str
    columns: tuple[tuple[str, str], ...]
    """(column, pandas dtype) in file order; nullable dtypes (Int64, boolean) for columns older files lack."""

    @property
    def names(self) -> list[str]:
        return [name for name, _ in self.columns]

    @property
    def dtypes(self) -> dict[str, str]:
        return dict(self.columns)

    def frame(self, rows: Iterable[dict[str, Any]] | pd.DataFrame) -> pd.DataFrame:
        """Rows (dicts or a frame) as a frame with exactly this table's columns and types."""
        frame = rows.copy() if isinstance(rows, pd.DataFrame) else pd.DataFrame(list(rows))
        unknown = set(frame.columns) - set(self.names)
        if unknown:
            raise ValueError(f"{self.name}: columns {sorted(unknown)} are not in the table's schema")
        for name, dtype in self.columns:
            if name not in frame.columns:
                frame[name] = pd.Series([None] * len(frame), index=frame.index, dtype="float64" if dtype == "float64" else dtype)
        return frame[self.names].astype(self.dtypes)

    def write(self, path: Path, rows: Iterable[dict[str, Any]] | pd.DataFrame) -> None:
        """Write the table as CSV, atomically (a reader sees the old file or the whole new one)."""
        frame = self.frame(rows)
        with replace_atomically(Path(path)) as tmp:
            frame.to_csv(tmp, index=False)

    def read(self, path: Path) -> pd.DataFrame:
        """The table in ``path`` with the declared types; floats read back exactly as written."""
        header = pd.read_csv(path, nrows=0).columns
        present = {name: dtype for name, dtype in self.columns if name in header}
        frame = pd.read_csv(path, dtype=present, float_precision="round_trip")
        return self.frame(frame)

    def records(self, frame: pd.DataFrame) -> list[dict[str, Any]]:
        """Rows as dicts of plain Python values (missing values as None)."""
        out = []
        for row in frame.astype(object).where(frame.notna(), None).to_dict("records"):
            out.append({k: (v.item() if hasattr(v, "item") else v) for k, v in row.items()})
        return out
