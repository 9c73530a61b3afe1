"""Older records read as today's: every field a config gained later, at the value older artefacts were made with.

One place for all of them, so that each reader of a recorded config (``TaskConfig.from_dict``,
the report's settings check, evaluation's observer) fills an old record in the same way.
"""

from __future__ import annotations

SCENE = {"impratio": 20.0}
"""robosuite's contact setting, before the scene set its own."""
REWARDS = {"reach_scales": (2.0,), "centring_scale": None, "lift_share": None, "grasp_distance": None}
"""The dense shaping before these terms existed."""
SAC = {"demos": 0, "expert_starts": 0.0}
"""No help from the scripted expert."""
OBSERVER = {"min_advance": None}
"""No stall rule: the observer judged each step by the two states around it alone."""


def migrate_task(task: dict) -> dict:
    """A recorded task config with every field present."""
    return dict(task, scene=SCENE | task.get("scene", {}), rewards=REWARDS | task.get("rewards", {}))


def migrate_training(config: dict) -> dict:
    """A recorded training config (a policy's) with every field present."""
    return dict(
        config,
        sac=SAC | config.get("sac", {}),
        task=migrate_task(config.get("task", {})),
        observer=OBSERVER | config.get("observer", {}),
    )
