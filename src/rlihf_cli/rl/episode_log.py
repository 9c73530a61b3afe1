"""The training episode log: one typed row per finished training episode."""

from __future__ import annotations

import math

import numpy as np

from rlihf_cli.tables import TableSpec

EPISODE_LOG = TableSpec("episode log", (
    ("episode", "int64"), ("end_step", "int64"), ("steps", "int64"),
    ("return", "float64"), ("return_sparse", "float64"), ("return_dense", "float64"), ("return_unified", "float64"),
    ("success", "bool"), ("collisions", "int64"), ("min_clearance", "float64"),
    ("observer_error_fraction", "float64"), ("mean_p_error", "float64"), ("online_accuracy", "float64"), ("w_hf", "float64"),
    ("grasp_steps", "Int64"), ("max_can_lift", "float64"), ("expert_steps", "Int64"),
))
"""``grasp_steps``: steps with both finger groups on the can; ``max_can_lift``: the can's highest
point above where it was when the policy took over (metres); ``expert_steps``: steps the scripted
expert ran before the policy took over (``--expert-starts``). Logs written before these existed
leave them empty."""

EPISODE_COLUMNS = tuple(EPISODE_LOG.names)


def episode_row(episode: int, end_step: int, steps: list[dict]) -> dict:
    """The log row of one episode from its steps' ``{"reward", "info", "feedback"}`` records."""
    feedback = [s["feedback"] for s in steps]
    p = [f["p_error"] for f in feedback if "p_error" in f]
    correct = [(f["p_error"] >= 0.5) == f["error"] for f in feedback if "p_error" in f]
    last = steps[-1]["info"]
    return {
        "episode": episode,
        "end_step": end_step,
        "steps": len(steps),
        "return": sum(s["reward"] for s in steps),
        **{f"return_{m}": sum(s["info"]["rewards"][m] for s in steps) for m in ("sparse", "dense", "unified")},
        "success": bool(last["is_success"]),
        "collisions": sum(bool(s["info"]["in_contact"]) for s in steps),
        "min_clearance": min(s["info"]["min_clearance"] for s in steps),
        "observer_error_fraction": sum(f["error"] for f in feedback) / len(feedback),
        "mean_p_error": float(np.mean(p)) if p else math.nan,
        "online_accuracy": float(np.mean(correct)) if correct else math.nan,
        "w_hf": feedback[-1].get("w_hf", math.nan),
        "grasp_steps": sum(bool(s["info"]["grasped"]) for s in steps),
        "max_can_lift": max(s["info"]["can_pos"][2] for s in steps) - steps[0]["info"]["can_pos"][2],
        "expert_steps": steps[0]["info"].get("expert_steps", 0),
    }
