"""Trajectory metrics of the thesis (pure functions on arrays of end-effector positions).

- path efficiency = length of the ideal path / length of the executed path (1 when the
  robot travels exactly as far as the ideal path; above 1 when it cuts corners; 0 when it
  never moves);
- path deviation = root mean square distance from each executed point to the ideal
  polyline, in metres;
- collisions = number of steps in contact with an obstacle; minimum clearance = smallest
  distance kept to any obstacle.
"""

from __future__ import annotations

import numpy as np


def path_length(points: np.ndarray) -> float:
    """Length of the polyline through ``points`` (``[n, d]``)."""
    points = np.asarray(points, dtype=float)
    if len(points) < 2:
        return 0.0
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def project_onto_polyline(points: np.ndarray, polyline: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each point: distance to the polyline and arc length (from its start) of the nearest point on it."""
    points = np.atleast_2d(np.asarray(points, dtype=float))
    polyline = np.asarray(polyline, dtype=float)
    if len(polyline) == 1:
        return np.linalg.norm(points - polyline[0], axis=1), np.zeros(len(points))
    a, b = polyline[:-1], polyline[1:]
    seg = b - a
    seg_len2 = np.maximum((seg**2).sum(axis=1), 1e-18)
    # t[i, j]: position along segment j of the foot of point i, clipped to the segment
    t = np.clip(np.einsum("ijk,jk->ij", points[:, None, :] - a[None], seg) / seg_len2, 0.0, 1.0)
    feet = a[None] + t[..., None] * seg[None]
    dist = np.linalg.norm(points[:, None, :] - feet, axis=2)
    nearest = np.argmin(dist, axis=1)
    rows = np.arange(len(points))
    cumulative = np.concatenate([[0.0], np.cumsum(np.sqrt(seg_len2))])
    arclength = cumulative[nearest] + t[rows, nearest] * np.sqrt(seg_len2[nearest])
    return dist[rows, nearest], arclength


def path_efficiency(executed: np.ndarray, ideal: np.ndarray) -> float:
    travelled = path_length(executed)
    return path_length(ideal) / travelled if travelled > 0 else 0.0


def path_deviation(executed: np.ndarray, ideal: np.ndarray) -> float:
    distances, _ = project_onto_polyline(executed, ideal)
    return float(np.sqrt(np.mean(distances**2)))


def collision_steps(in_contact: np.ndarray) -> int:
    return int(np.count_nonzero(in_contact))


def minimum_clearance(clearances: np.ndarray) -> float:
    """Smallest value of a ``[steps]`` or ``[steps, obstacles]`` array of clearances (metres)."""
    clearances = np.asarray(clearances, dtype=float)
    return float(clearances.min()) if clearances.size else float("inf")
