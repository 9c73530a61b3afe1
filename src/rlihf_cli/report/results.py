"""Gather what the store holds into runs and conditions, and build the phase table and comparisons.

A *run* is one evaluated policy; its *condition* is what the thesis compares: RL sparse,
RL dense, RLIHF at a feedback weight, or a reference (expert, random). Missing conditions
are reported as missing, so the report can be built while a sweep is still running.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rlihf_cli.artefacts import Evaluation, Policy
from rlihf_cli.errors import BadInput
from rlihf_cli.rl.sac_settings import SAC_RECORDED_BEFORE
from rlihf_cli.report.stats import PHASES, Comparison, compare, mean_std, run_phase_values
from rlihf_cli.sim.rewards import RECORDED_BEFORE, without_shaping
from rlihf_cli.sim.scene import SCENE_RECORDED_BEFORE
from rlihf_cli.store import Store

TABLE_METRICS = (("success", "success rate"), ("path_efficiency", "path efficiency"), ("path_deviation", "path deviation (m)"))
MAIN_W_HF = 0.1
"""The thesis's RLIHF condition; other weights are the ablation (Fig. 6)."""


def condition_name(reward: str, w_hf: float | None) -> str:
    return {"sparse": "RL sparse", "dense": "RL dense", "expert": "expert", "random": "random"}.get(reward) or f"RLIHF (w_hf = {w_hf:g})"


@dataclass
class Run:
    evaluation: Evaluation
    policy: Policy | None
    """None for the reference policies."""
    rows: list[dict] = field(default_factory=list)

    @property
    def reward(self) -> str:
        return self.evaluation.summary["reward"]

    @property
    def w_hf(self) -> float | None:
        return self.evaluation.summary.get("w_hf") if self.reward == "rlihf" else None

    @property
    def condition(self) -> str:
        return condition_name(self.reward, self.w_hf)

    @property
    def subject(self) -> str | None:
        return self.evaluation.summary.get("subject")

    @property
    def seed(self) -> int | None:
        return self.evaluation.summary.get("seed")

    @property
    def is_reference(self) -> bool:
        return self.policy is None

    def curve(self, metric: str = "return_unified") -> tuple[np.ndarray, np.ndarray]:
        """Evaluation steps and the metric's mean over each checkpoint's rollouts."""
        steps = sorted({r["step"] for r in self.rows})
        return np.array(steps), np.array([np.mean([float(r[metric]) for r in self.rows if r["step"] == s]) for s in steps])


def find_evaluations(store: Store, evaluation_keys: list[str] | None = None) -> list[Evaluation]:
    """The named evaluations (key prefixes), or every evaluation in the store."""
    if evaluation_keys:
        return [Evaluation.resolve(store, k) for k in evaluation_keys]
    return [Evaluation.load(store.directory_of(m)) for m in store.manifests(Evaluation.kind)]


def collect_runs(store: Store, evaluation_keys: list[str] | None = None) -> list[Run]:
    """Every evaluation in the store (or the named ones), with its policy and rollout rows."""
    runs = []
    for e in find_evaluations(store, evaluation_keys):
        policy_key = e.manifest["inputs"].get("policy")
        policy = Policy.resolve(store, policy_key) if policy_key else None
        runs.append(Run(e, policy, e.rows()))
    return runs


REPLICATE_FIELDS = ("seed", "subject")
"""What may differ between the runs of one condition: they are its replicates."""


def _flat(config: dict, prefix: str = "") -> dict:
    flat = {}
    for name, value in config.items():
        if isinstance(value, dict):
            flat |= _flat(value, f"{prefix}{name}.")
        else:
            flat[f"{prefix}{name}"] = value
    return flat


def training_settings(config: dict) -> dict:
    """A policy's recorded config, flat, as the settings that shaped its training: the shaping
    only for dense runs, and fields recorded before they existed at what those runs used."""
    recorded = dict(config, sac=SAC_RECORDED_BEFORE | config.get("sac", {}))
    task = config.get("task", {})
    if config.get("reward") == "dense":
        rewards = {k: list(v) if isinstance(v, tuple) else v for k, v in RECORDED_BEFORE.items()} | task.get("rewards", {})
    else:
        rewards = without_shaping(task.get("rewards", {}))
    recorded["task"] = dict(task, rewards=rewards, scene=SCENE_RECORDED_BEFORE | task.get("scene", {}))
    return {k: v for k, v in _flat(recorded).items() if k not in REPLICATE_FIELDS}


def check_comparable(runs: list[Run]) -> None:
    """Refuse to pool what is not one condition: a policy evaluated twice, or runs of one
    condition trained with different settings (say, two dense-reward variants in one store)."""
    evaluations_of: dict[str, list[str]] = {}
    for r in runs:
        evaluations_of.setdefault(r.evaluation.summary["policy"], []).append(r.evaluation.key[:8])
    for policy, keys in evaluations_of.items():
        if len(keys) > 1:
            raise BadInput(f"policy {policy[:8]} has {len(keys)} evaluations ({', '.join(keys)}); choose one with --evaluations.")
    first_of: dict[str, tuple[Run, dict]] = {}  # condition -> its first run and that run's settings
    for r in runs:
        if r.policy is None:
            continue
        flat = training_settings(r.policy.config)
        first, first_flat = first_of.setdefault(r.condition, (r, flat))
        differing = sorted(k for k in flat.keys() | first_flat.keys() if flat.get(k) != first_flat.get(k))
        if differing:
            raise BadInput(
                f"{r.condition} pools policies trained with different settings ({first.policy.key[:8]} and "
                f"{r.policy.key[:8]} differ in {', '.join(differing)}); choose the evaluations of one with --evaluations."
            )


@dataclass(frozen=True)
class TableCell:
    mean: float
    std: float
    n: int


def phase_table(runs: list[Run], conditions: list[str], phases=PHASES) -> dict[tuple[str, str, str], TableCell | None]:
    """(phase, condition, metric) -> mean ± std over runs of the runs' phase values; None if missing."""
    table = {}
    for phase, _, _ in phases:
        for condition in conditions:
            members = [r for r in runs if r.condition == condition]
            for metric, _ in TABLE_METRICS:
                values = [v[phase] for v in (run_phase_values(r.rows, metric, phases) for r in members) if phase in v]
                table[(phase, condition, metric)] = TableCell(*mean_std(values)) if values else None
    return table


def comparisons(runs: list[Run], against: list[str], rlihf: str, phases=PHASES, seed: int = 0) -> dict[tuple[str, str, str], Comparison | None]:
    """(phase, metric, other condition) -> RLIHF vs that condition on the runs' phase values; None if either side is missing."""

    def values(condition: str, metric: str, phase: str) -> list[float]:
        return [v[phase] for r in runs if r.condition == condition for v in [run_phase_values(r.rows, metric, phases)] if phase in v]

    result = {}
    for phase, _, _ in phases:
        for metric, _ in (*TABLE_METRICS, ("return_unified", "unified return")):
            ours = values(rlihf, metric, phase)
            for other in against:
                theirs = values(other, metric, phase)
                result[(phase, metric, other)] = compare(ours, theirs, seed) if ours and theirs else None
    return result
