"""A writer for the BrainVision Core Data Format (.vhdr/.vmrk/.eeg), as actiChamp labs record it.

Unlike pybv it writes electrode coordinates (the ``[Coordinates]`` section MNE reads
into a montage) and the ``New Segment`` marker with a recording date.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class Marker:
    """One .vmrk entry; ``sample`` is zero-based."""

    type: str  # "Stimulus", "Response", "Comment", ...
    description: str  # e.g. "S 10" (padded to BrainVision's "S 10" / "S  1" form by stimulus_code)
    sample: int


def stimulus_code(code: int, prefix: str = "S") -> str:
    """BrainVision's fixed-width description of a trigger code: 1 -> 'S  1', 20 -> 'S 20'."""
    return f"{prefix}{code:>3d}"


def _spherical_degrees(xyz_m: np.ndarray) -> tuple[float, float, float]:
    """Cartesian head-frame metres -> (radius mm, polar deg, azimuth deg), MNE's convention."""
    x, y, z = (float(v) for v in xyz_m)
    radius = float(np.sqrt(x * x + y * y + z * z))
    return radius * 1000.0, float(np.degrees(np.arccos(z / radius))), float(np.degrees(np.arctan2(y, x)))


def write_brainvision(
    vhdr_path: Path,
    data_uv: np.ndarray,
    sfreq: float,
    ch_names: list[str] | tuple[str, ...],
    markers: list[Marker],
    positions_m: np.ndarray | None = None,
    meas_date: datetime | None = None,
    comment: str = "",
) -> list[Path]:
    """Write ``data_uv`` (``[n_channels, n_samples]``, microvolts) as float32; return the three paths."""
    vhdr_path = Path(vhdr_path)
    base = vhdr_path.with_suffix("")
    eeg_path, vmrk_path = base.with_suffix(".eeg"), base.with_suffix(".vmrk")
    n_channels = len(ch_names)
    if data_uv.shape[0] != n_channels:
        raise ValueError(f"data has {data_uv.shape[0]} rows but {n_channels} channel names were given")

    # multiplexed: all channels of sample 0, then all of sample 1, ...
    np.ascontiguousarray(data_uv.T, dtype="<f4").tofile(eeg_path)

    lines = [
        "Brain Vision Data Exchange Header File Version 1.0",
        f"; {comment}" if comment else "; written by rlihf",
        "",
        "[Common Infos]",
        "Codepage=UTF-8",
        f"DataFile={eeg_path.name}",
        f"MarkerFile={vmrk_path.name}",
        "DataFormat=BINARY",
        "; Data orientation: MULTIPLEXED=ch1,pt1, ch2,pt1 ...",
        "DataOrientation=MULTIPLEXED",
        f"NumberOfChannels={n_channels}",
        "; Sampling interval in microseconds",
        f"SamplingInterval={1e6 / sfreq:g}",
        "",
        "[Binary Infos]",
        "BinaryFormat=IEEE_FLOAT_32",
        "",
        "[Channel Infos]",
        '; Each entry: Ch<Channel number>=<Name>,<Reference channel name>,<Resolution in "Unit">,<Unit>',
    ]
    lines += [f"Ch{i}={name},,1,µV" for i, name in enumerate(ch_names, start=1)]
    if positions_m is not None:
        lines += ["", "[Coordinates]", "; Each entry: Ch<Channel number>=<Radius mm>,<Theta deg>,<Phi deg>"]
        for i, xyz in enumerate(positions_m, start=1):
            radius, theta, phi = _spherical_degrees(xyz)
            lines.append(f"Ch{i}={radius:.4f},{theta:.4f},{phi:.4f}")
    vhdr_path.write_text("\n".join(lines) + "\n", encoding="utf-8")

    segment_date = meas_date.strftime("%Y%m%d%H%M%S%f") if meas_date else ""
    mk = [
        "Brain Vision Data Exchange Marker File, Version 1.0",
        "",
        "[Common Infos]",
        "Codepage=UTF-8",
        f"DataFile={eeg_path.name}",
        "",
        "[Marker Infos]",
        "; Each entry: Mk<Marker number>=<Type>,<Description>,<Position in data points>,",
        "; <Size in data points>, <Channel number (0 = marker is related to all channels)>",
        f"Mk1=New Segment,,1,1,0,{segment_date}".rstrip(","),
    ]
    for number, marker in enumerate(sorted(markers, key=lambda m: m.sample), start=2):
        mk.append(f"Mk{number}={marker.type},{marker.description},{marker.sample + 1},1,0")
    vmrk_path.write_text("\n".join(mk) + "\n", encoding="utf-8")
    return [vhdr_path, vmrk_path, eeg_path]
