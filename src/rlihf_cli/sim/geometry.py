"""Axis-aligned boxes, distances to them, and the shortest way around them in the plane.

Obstacles are represented by the axis-aligned bounding boxes of their collision geoms:
clearance is the distance from the gripper or the carried can to those boxes, and the
ideal path goes around the boxes grown by the clearance the person wants.
"""

from __future__ import annotations

import heapq
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Box:
    """An axis-aligned box from corner ``lo`` to corner ``hi`` (metres, world frame)."""

    name: str
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]

    @property
    def centre(self) -> np.ndarray:
        return (np.asarray(self.lo) + np.asarray(self.hi)) / 2


def distance_to_box(points: np.ndarray, box: Box) -> np.ndarray:
    """Euclidean distance from each point (``[n, 3]`` or ``[3]``) to the box; 0 inside it."""
    points = np.asarray(points, dtype=float)
    outside = np.maximum(np.asarray(box.lo) - points, 0.0) + np.maximum(points - np.asarray(box.hi), 0.0)
    return np.linalg.norm(outside, axis=-1)


def _segment_enters_rectangle(p: np.ndarray, q: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
    """Whether the segment p-q passes through the open interior of the rectangle (Liang-Barsky clipping)."""
    t0, t1 = 0.0, 1.0
    d = q - p
    for axis in range(2):
        if abs(d[axis]) < 1e-12:
            if not lo[axis] < p[axis] < hi[axis]:
                return False
            continue
        ta, tb = (lo[axis] - p[axis]) / d[axis], (hi[axis] - p[axis]) / d[axis]
        t0, t1 = max(t0, min(ta, tb)), min(t1, max(ta, tb))
        if t0 >= t1:
            return False
    # the clipped part must have positive length and lie strictly inside (not just along an edge)
    mid = p + d * (t0 + t1) / 2
    return t1 - t0 > 1e-9 and bool(np.all(mid > lo + 1e-9) and np.all(mid < hi - 1e-9))


def shortest_path_around(start, goal, rectangles: list[tuple[np.ndarray, np.ndarray]]) -> np.ndarray:
    """Shortest 2-D polyline from ``start`` to ``goal`` that stays out of the rectangles' interiors.

    Visibility graph over the rectangles' corners and Dijkstra: the shortest path among
    convex polygonal obstacles bends only at their corners. A rectangle that contains the
    start or the goal cannot be avoided and is ignored. Returns ``[k, 2]`` points, start
    and goal included. Raises ``ValueError`` when the rectangles wall off the goal.
    """
    start, goal = np.asarray(start, dtype=float), np.asarray(goal, dtype=float)

    def contains(lo, hi, point) -> bool:
        return bool(np.all(point > lo + 1e-9) and np.all(point < hi - 1e-9))

    rects = [(np.asarray(lo, dtype=float), np.asarray(hi, dtype=float)) for lo, hi in rectangles]
    rects = [(lo, hi) for lo, hi in rects if not contains(lo, hi, start) and not contains(lo, hi, goal)]
    corners = [np.array([x, y]) for lo, hi in rects for x in (lo[0], hi[0]) for y in (lo[1], hi[1])]
    inside_any = [any(contains(lo, hi, c) for lo, hi in rects) for c in corners]
    nodes = [start, goal] + [c for c, inside in zip(corners, inside_any) if not inside]

    def visible(i: int, j: int) -> bool:
        return not any(_segment_enters_rectangle(nodes[i], nodes[j], lo, hi) for lo, hi in rects)

    best = {0: 0.0}
    previous: dict[int, int] = {}
    queue = [(0.0, 0)]
    done: set[int] = set()
    while queue:
        cost, i = heapq.heappop(queue)
        if i in done:
            continue
        done.add(i)
        if i == 1:
            break
        for j in range(len(nodes)):
            if j in done or not visible(i, j):
                continue
            new_cost = cost + float(np.linalg.norm(nodes[j] - nodes[i]))
            if new_cost < best.get(j, np.inf) - 1e-12:
                best[j], previous[j] = new_cost, i
                heapq.heappush(queue, (new_cost, j))
    if 1 not in done:
        raise ValueError("the obstacles, grown by the clearance margin, leave no way from the can to the goal")
    order = [1]
    while order[-1] != 0:
        order.append(previous[order[-1]])
    return np.array([nodes[i] for i in reversed(order)])
