"""The thesis's "predefined expert path": end-effector waypoints computed from the layout.

reach: start -> (around tall obstacles) -> above the can -> down to the grasp;
carry: grasp -> up -> (around tall obstacles) -> above the goal -> down to the place point.

Between the can and the goal the gripper travels at a fixed transit height: low obstacles
are passed over, tall ones around, in the plane, along the shortest way that keeps the
clearance margin (plus a small buffer, so that a controller tracking the path with a
little error still keeps the margin). The path is also the reference for progress and
deviation used by the dense and unified rewards and by the simulated observer.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from rlihf_cli.sim.geometry import Box, distance_to_box, shortest_path_around
from rlihf_cli.sim.metrics import path_length, project_onto_polyline
from rlihf_cli.sim.scene import TABLE_TOP


@dataclass(frozen=True)
class PathConfig:
    """The implicit preference (clearance) and the shape of the ideal path (metres)."""

    margin: float = 0.05
    """Clearance the person wants between the gripper (or the carried can) and any obstacle."""
    buffer: float = 0.015
    """Extra room the ideal path keeps beyond the margin."""
    transit_height: float = 0.17
    """End-effector height above the table while travelling between start, can and goal."""
    grasp_height: float = 0.025
    """End-effector height above the table when grasping or placing the can (just below its centre)."""
    tool_radius: float = 0.03
    """The gripper and carried can are modelled as a vertical rod of this radius ..."""
    tool_depth: float = 0.04
    """... reaching this far below the end-effector."""


def tool_points(eef: np.ndarray, config: PathConfig) -> np.ndarray:
    """Points on the axis of the tool rod: the end effector, halfway down, and the bottom."""
    eef = np.asarray(eef, dtype=float)
    return eef + np.outer([0.0, 0.5, 1.0], [0.0, 0.0, -config.tool_depth])


def clearances(
    eef: np.ndarray,
    boxes: list[Box],
    config: PathConfig,
    held_can: np.ndarray | None = None,
    can_radius: float = 0.0,
    can_half_height: float = 0.0,
) -> np.ndarray:
    """Distance from the tool rod (and the can it holds, if any) to each obstacle box; negative on overlap.

    A held can is an upright cylinder at its actual position: it may sit a little off the
    gripper's axis, and the person watching sees the can, not the model of the gripper.
    """
    points = tool_points(eef, config)
    gaps = np.array([distance_to_box(points, box).min() - config.tool_radius for box in boxes])
    if held_can is not None:
        axis = np.asarray(held_can, dtype=float) + np.outer([-1.0, 0.0, 1.0], [0.0, 0.0, can_half_height])
        can_gaps = np.array([distance_to_box(axis, box).min() - can_radius for box in boxes])
        gaps = np.minimum(gaps, can_gaps)
    return gaps


@dataclass(frozen=True)
class IdealPath:
    """Waypoints ``[n, 3]``; ``waypoints[grasp_index]`` is the grasp point."""

    waypoints: np.ndarray
    grasp_index: int

    @property
    def reach(self) -> np.ndarray:
        return self.waypoints[: self.grasp_index + 1]

    @property
    def carry(self) -> np.ndarray:
        return self.waypoints[self.grasp_index :]

    @cached_property
    def length(self) -> float:
        return path_length(self.waypoints)

    @cached_property
    def reach_length(self) -> float:
        return path_length(self.reach)

    @cached_property
    def lift_length(self) -> float:
        """Length of the carry part's first segment: the lift from the grasp point."""
        return path_length(self.waypoints[self.grasp_index : self.grasp_index + 2])

    def locate(self, eef: np.ndarray, grasped: bool) -> tuple[float, float, np.ndarray]:
        """Progress (arc length from the start), distance to the path, and the next waypoint.

        Before the grasp only the reach part counts, after it only the carry part, so that
        the down-and-up at the can never confuses where along the path the gripper is.
        """
        part, offset = (self.carry, self.reach_length) if grasped else (self.reach, 0.0)
        distance, along = project_onto_polyline(np.asarray(eef, dtype=float)[None], part)
        local = float(along[0])
        cumulative = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(part, axis=0), axis=1))])
        ahead = np.flatnonzero(cumulative > local + 1e-6)
        next_waypoint = part[ahead[0]] if len(ahead) else part[-1]
        return offset + local, float(distance[0]), next_waypoint


def _transit(start_xy, end_xy, height: float, boxes: list[Box], config: PathConfig) -> np.ndarray:
    """The shortest planar way at ``height`` between two points, around the obstacles it must avoid."""
    grow = config.margin + config.buffer + config.tool_radius
    bottom = height - config.tool_depth
    rectangles = [
        (np.asarray(b.lo[:2]) - grow, np.asarray(b.hi[:2]) + grow)
        for b in boxes
        if b.hi[2] + config.margin + config.buffer > bottom
    ]
    planar = shortest_path_around(start_xy, end_xy, rectangles)
    return np.column_stack([planar, np.full(len(planar), height)])


def ideal_path(eef_start, can_xy, goal_xy, boxes: list[Box], config: PathConfig = PathConfig()) -> IdealPath:
    """The ideal end-effector path from the robot's start through grasp to the place point."""
    transit = TABLE_TOP + config.transit_height
    grasp = np.array([*can_xy, TABLE_TOP + config.grasp_height])
    place = np.array([*goal_xy, TABLE_TOP + config.grasp_height])
    eef_start = np.asarray(eef_start, dtype=float)
    to_can = _transit(eef_start[:2], can_xy, transit, boxes, config)
    to_goal = _transit(can_xy, goal_xy, transit, boxes, config)
    # The first leg also changes height from the start to the transit height, linearly along the way.
    along = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(to_can[:, :2], axis=0), axis=1))])
    fraction = along / along[-1] if along[-1] > 0 else np.ones_like(along)
    to_can[:, 2] = eef_start[2] + fraction * (transit - eef_start[2])
    to_can[0] = eef_start
    waypoints = np.vstack([to_can, grasp, to_goal, place])
    return IdealPath(waypoints=waypoints, grasp_index=len(to_can))
