"""What one control step of the scene leaves behind: the state the rewards, the observer and the metrics read."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class TaskState:
    """What one control step left behind: positions (metres, world frame) and judgements."""

    step: int
    eef: np.ndarray
    can: np.ndarray
    grasped: bool
    contacts: np.ndarray
    """Per obstacle: arm or gripper touching it."""
    clearances: np.ndarray
    """Per obstacle: distance from the gripper (and the can it holds) to the obstacle."""
    success: bool
    progress: float
    """Arc length along the ideal path reached so far (metres; the carry part counts only while grasped)."""
    deviation: float
    """Distance from the end effector to the active part of the ideal path (metres)."""
    next_waypoint: np.ndarray

    @property
    def stage(self) -> str:
        return "placed" if self.success else "carry" if self.grasped else "reach"

    @property
    def in_contact(self) -> bool:
        return bool(self.contacts.any())

    def info(self, obstacle_names: list[str]) -> dict:
        return {
            "eef_pos": self.eef.copy(),
            "can_pos": self.can.copy(),
            "grasped": self.grasped,
            "clearance": dict(zip(obstacle_names, map(float, self.clearances))),
            "contact": dict(zip(obstacle_names, map(bool, self.contacts))),
            "min_clearance": float(self.clearances.min()),
            "in_contact": self.in_contact,
            "is_success": self.success,
            "stage": self.stage,
            "progress": self.progress,
            "deviation": self.deviation,
        }
