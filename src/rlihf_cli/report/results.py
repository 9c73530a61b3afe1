"""Gather what the store holds into runs and conditions, and build the phase table and comparisons.

A *run* is one evaluated policy; its *condition* is what the thesis compares: RL sparse,
RL dense, RLIHF at a feedback weight, or a reference (expert, random). Missing conditions
are reported as missing, so the report can be built while a sweep is still running. What
is pooled must be comparable: the runs of a condition may differ only in seed and subject
(settings, input artefacts and evaluation settings alike), every policy was trained in one
task, and the references are those evaluated in that task.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from rlihf_cli.artefacts import Evaluation, Policy
from rlihf_cli.errors import BadInput
from rlihf_cli.migrate import migrate_training
from rlihf_cli.report.robust import Estimate, Improvement, improvement_interval, iqm_interval
from rlihf_cli.report.stats import PHASES, Comparison, compare, mean_std, run_phase_values
from rlihf_cli.sim.env import evaluation_task
from rlihf_cli.sim.rewards import without_shaping
from rlihf_cli.store import Store

TABLE_METRICS = (("success", "success rate"), ("return_unified", "return"), ("path_efficiency", "path efficiency"),
                 ("path_deviation", "path deviation (m)"))
HIGHER_IS_BETTER = {"success": True, "return_unified": True, "path_efficiency": True, "path_deviation": False}
"""Which way each metric improves (the thesis's arrows): a lower path deviation is better."""
MAIN_W_HF = 0.1
"""The thesis's default RLIHF condition (its phase table's), listed as missing when no RLIHF run is present."""
BASELINES = ("RL sparse", "RL dense")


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

    @property
    def inputs(self) -> dict[str, str]:
        """The artefacts the policy was made from (RLIHF: its epoch set and decoder)."""
        return dict(self.policy.manifest["inputs"]) if self.policy is not None else {}

    @property
    def task(self) -> dict:
        """The task the run was evaluated in, in :func:`evaluation_task`'s canonical form."""
        recorded = self.evaluation.config["task"] if self.policy is None else self.policy.config["task"]
        return evaluation_task(recorded).to_dict()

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
    recorded = migrate_training(config)
    rewards = {k: list(v) if isinstance(v, tuple) else v for k, v in recorded["task"]["rewards"].items()}
    if config.get("reward") != "dense":
        rewards = without_shaping(config.get("task", {}).get("rewards", {}))
    recorded["task"] = dict(recorded["task"], rewards=rewards)
    return {k: v for k, v in _flat(recorded).items() if k not in REPLICATE_FIELDS}


def _differing(a: dict, b: dict) -> list[str]:
    return sorted(k for k in a.keys() | b.keys() if a.get(k) != b.get(k))


def check_one_task(runs: list[Run]) -> None:
    """Refuse policies trained in different tasks: their curves and the references beside them
    would not measure the same thing."""
    trained = [r for r in runs if not r.is_reference]
    for r in trained[1:]:
        differing = _differing(_flat(r.task), _flat(trained[0].task))
        if differing:
            raise BadInput(
                f"the policies were trained in different tasks ({trained[0].policy.key[:8]} and {r.policy.key[:8]} differ in "
                f"{', '.join(differing)}); choose the evaluations of one task with --evaluations."
            )


def match_references(runs: list[Run]) -> tuple[list[Run], list[Run]]:
    """(runs to report, references left out): the expert and random evaluations in the policies'
    task stay, those in other tasks are left out; refused when a reference was evaluated, but
    never in that task."""
    trained = [r for r in runs if not r.is_reference]
    if not trained or any(r.task != trained[0].task for r in trained):
        return runs, []  # no policies' task to match (check_comparable refuses policies of several)
    task = trained[0].task
    left_out = [r for r in runs if r.is_reference and r.task != task]
    for name in sorted({r.reward for r in left_out}):
        if not any(r.reward == name and r.task == task for r in runs if r.is_reference):
            keys = ", ".join(r.evaluation.key[:8] for r in left_out if r.reward == name)
            raise BadInput(
                f"the {name} reference was evaluated only in other tasks than the policies' (evaluation {keys}); "
                f"run `rlihf evaluate --policy {name} --task-of {trained[0].policy.key[:12]}` first."
            )
    return [r for r in runs if all(r is not x for x in left_out)], left_out


def _inputs_text(name: str, a: dict, b: dict) -> str:
    return f"input {name} ({(a.get(name) or 'none')[:8]} vs {(b.get(name) or 'none')[:8]})"


def check_comparable(runs: list[Run]) -> None:
    """Refuse to pool what is not one condition: a policy evaluated twice, policies trained in
    different tasks, or runs of one condition that differ in more than seed and subject -- in
    training settings (say, two dense-reward variants), in the artefacts they were made from (an
    RLIHF condition whose runs replayed different epoch sets or used different decoders) or in
    how they were evaluated."""
    _check_evaluated_once([r for r in runs if not r.is_reference])
    first_of: dict[str, tuple[Run, dict]] = {}  # condition -> its first run and that run's settings
    for r in runs:
        if r.policy is None:
            continue
        flat = training_settings(r.policy.config) | {f"evaluation.{k}": v for k, v in r.evaluation.config.items()}
        first, first_flat = first_of.setdefault(r.condition, (r, flat))
        differing = _differing(flat, first_flat)
        inputs = [_inputs_text(name, first.inputs, r.inputs) for name in _differing(r.inputs, first.inputs)]
        if differing or inputs:
            raise BadInput(
                f"{r.condition} pools policies trained with different settings or inputs ({first.policy.key[:8]} and "
                f"{r.policy.key[:8]} differ in {', '.join(inputs + differing)}); choose the evaluations of one with --evaluations."
            )
    check_one_task(runs)
    _check_evaluated_once(runs)  # the references too, once they are known to stand beside one task's policies


def _check_evaluated_once(runs: list[Run]) -> None:
    evaluations_of: dict[str, list[str]] = {}
    for r in runs:
        evaluations_of.setdefault(r.evaluation.summary["policy"], []).append(r.evaluation.key[:8])
    for policy, keys in evaluations_of.items():
        if len(keys) > 1:
            raise BadInput(f"policy {policy[:8]} has {len(keys)} evaluations ({', '.join(keys)}); choose one with --evaluations.")


DECODER_ACCURACY_COLUMNS = ("decoder", "epochs", "subject", "held_out_accuracy", "held_out_balanced_accuracy", "lda_accuracy", "online_accuracy",
                            "online_balanced_accuracy", "online_runs")


def rlihf_conditions(runs: list[Run]) -> list[str]:
    """The RLIHF conditions present, by feedback weight."""
    return [condition_name("rlihf", w) for w in sorted({r.w_hf for r in runs if r.reward == "rlihf"})]


def table_conditions(runs: list[Run]) -> list[str]:
    """The rows of the phase table: the baselines and every RLIHF weight present (the thesis's default if none)."""
    return [*BASELINES, *(rlihf_conditions(runs) or [condition_name("rlihf", MAIN_W_HF)])]


def phase_samples(runs: list[Run], condition: str, metric: str, phase: str, phases=PHASES,
                  subjects: set | None = None) -> tuple[list[float], list[str | None]]:
    """The phase values of a condition's runs (only those of ``subjects`` if given) and each run's subject,
    the stratum of the bootstrap."""
    values, strata = [], []
    for r in runs:
        if r.condition != condition or (subjects is not None and r.subject not in subjects):
            continue
        v = run_phase_values(r.rows, metric, phases)
        if phase in v:
            values.append(v[phase])
            strata.append(r.subject)
    return values, strata


def feedback_sources(runs: list[Run]) -> list[tuple[str, str]]:
    """Every (decoder key, epoch set key) an RLIHF run of the report took its feedback from."""
    return sorted({(r.inputs["decoder"], r.inputs["epochs"]) for r in runs if r.reward == "rlihf" and "decoder" in r.inputs})


def decoder_accuracy_rows(runs: list[Run], metrics_of: dict[str, list[dict]]) -> list[dict]:
    """Fig. 5's numbers, per feedback source (decoder and replayed epoch set) and subject: the
    held-out accuracy of the subject's fold and of the LDA baseline (from the decoder's metrics),
    and the online accuracy of the RLIHF runs that used that source for that subject (mean over
    runs of each run's agreement between the fold's judgement and the observer's labels)."""
    rows = []
    for decoder, epochs in feedback_sources(runs):
        metrics = metrics_of[decoder]
        held_out = {m["subject"]: float(m["accuracy"]) for m in metrics if m["model"] == "eegnet"}
        balanced = {m["subject"]: float(m["balanced_accuracy"]) for m in metrics if m["model"] == "eegnet" and "balanced_accuracy" in m}
        lda = {m["subject"]: float(m["accuracy"]) for m in metrics if m["model"] == "lda"}
        online: dict[str, list[dict]] = {}
        for r in runs:
            if r.reward == "rlihf" and r.inputs.get("decoder") == decoder and r.inputs.get("epochs") == epochs:
                feedback = r.policy.feedback or {}
                if feedback.get("online_accuracy") is not None:
                    online.setdefault(r.subject, []).append(feedback)

        def mean(subject: str, name: str) -> float | None:
            values = [f[name] for f in online.get(subject, []) if f.get(name) is not None]
            return float(np.mean(values)) if values else None

        for subject in sorted(set(held_out) | set(online)):
            rows.append({"decoder": decoder, "epochs": epochs, "subject": subject, "held_out_accuracy": held_out.get(subject),
                         "held_out_balanced_accuracy": balanced.get(subject),
                         "lda_accuracy": lda.get(subject), "online_accuracy": mean(subject, "online_accuracy"),
                         "online_balanced_accuracy": mean(subject, "online_balanced_accuracy"), "online_runs": len(online.get(subject, []))})
    return rows


DECODER_SUCCESS_COLUMNS = ("condition", "subject", "seed", "policy", "held_out_balanced_accuracy", "late_success")


def decoder_success_points(runs: list[Run], accuracy_rows: list[dict], phase: str = "Late", phases=PHASES) -> list[dict]:
    """One row per RLIHF run: the held-out balanced accuracy of the fold that gave its feedback
    (:func:`decoder_accuracy_rows`) beside the run's success in ``phase``; runs without either are left out."""
    balanced = {(a["decoder"], a["epochs"], a["subject"]): a.get("held_out_balanced_accuracy") for a in accuracy_rows}
    points = []
    for r in runs:
        if r.reward != "rlihf":
            continue
        accuracy = balanced.get((r.inputs.get("decoder"), r.inputs.get("epochs"), r.subject))
        success = run_phase_values(r.rows, "success", phases).get(phase)
        if accuracy is not None and success is not None:
            points.append({"condition": r.condition, "subject": r.subject, "seed": r.seed, "policy": r.policy.key,
                           "held_out_balanced_accuracy": accuracy, "late_success": success})
    return sorted(points, key=lambda p: (p["condition"], p["subject"], p["seed"] or 0))


def weight_comparison_subject(runs: list[Run]) -> str | None:
    """The subject for the w_hf comparison: the one run at the most feedback weights (then with the most runs)."""
    by_subject: dict[str, list[Run]] = {}
    for r in runs:
        if r.reward == "rlihf" and r.subject is not None:
            by_subject.setdefault(r.subject, []).append(r)
    if not by_subject:
        return None
    return min(by_subject, key=lambda s: (-len({r.w_hf for r in by_subject[s]}), -len(by_subject[s]), s))


@dataclass(frozen=True)
class TableCell:
    mean: float
    std: float
    n: int
    iqm: Estimate
    """The interquartile mean with its stratified bootstrap interval (strata: the runs' subjects)."""


def phase_table(runs: list[Run], conditions: list[str], phases=PHASES) -> dict[tuple[str, str, str], TableCell | None]:
    """(phase, condition, metric) -> mean ± std and IQM [95 % CI] over runs of the runs' phase values; None if missing."""
    table = {}
    for phase, _, _ in phases:
        for condition in conditions:
            for metric, _ in TABLE_METRICS:
                values, strata = phase_samples(runs, condition, metric, phase, phases)
                table[(phase, condition, metric)] = TableCell(*mean_std(values), iqm_interval(values, strata)) if values else None
    return table


def improvement(runs: list[Run], x: str, y: str, metric: str, phase: str, phases=PHASES,
                x_subjects: set | None = None, y_subjects: set | None = None) -> Improvement | None:
    """P(a run of condition x does better than a run of y) on ``metric`` in ``phase`` ("better" as
    :data:`HIGHER_IS_BETTER` says), each side resampled within its subjects and limited to the given
    ones; None if a side has no run."""
    xs, x_strata = phase_samples(runs, x, metric, phase, phases, x_subjects)
    ys, y_strata = phase_samples(runs, y, metric, phase, phases, y_subjects)
    sign = 1.0 if HIGHER_IS_BETTER[metric] else -1.0
    return improvement_interval(sign * np.asarray(xs), sign * np.asarray(ys), x_strata, y_strata)


def improvements(runs: list[Run], phases=PHASES) -> dict[tuple[str, str, str, str], Improvement | None]:
    """(phase, metric, RLIHF condition, baseline) -> P(RLIHF better than the baseline), for every RLIHF weight present."""
    return {(phase, metric, rlihf, other): improvement(runs, rlihf, other, metric, phase, phases)
            for phase, _, _ in phases for metric, _ in TABLE_METRICS for rlihf in rlihf_conditions(runs) for other in BASELINES}


def comparisons(runs: list[Run], against: list[str], rlihf: str, phases=PHASES, seed: int = 0) -> dict[tuple[str, str, str], Comparison | None]:
    """(phase, metric, other condition) -> RLIHF vs that condition on the runs' phase values; None if either side is missing."""
    result = {}
    for phase, _, _ in phases:
        for metric, _ in TABLE_METRICS:
            ours = phase_samples(runs, rlihf, metric, phase, phases)[0]
            for other in against:
                theirs = phase_samples(runs, other, metric, phase, phases)[0]
                result[(phase, metric, other)] = compare(ours, theirs, seed) if ours and theirs else None
    return result
