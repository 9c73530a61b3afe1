"""A protocol expanded into a graph of stage calls, each with its artefact key, before anything runs.

decoder -> training runs -> one evaluation per policy (and the reference policies) -> report.
Every key is computed with the stages' own config code (``TrainConfig.as_key_config``,
``decoder_config.identity``, ``evaluate.policy_identity`` / ``reference_identity``,
``report.build.identity``) and the store's ``artefact_key``, so a node whose artefact is in the
store is cached and is not run again. When the subjects are chosen by decoder accuracy and the
decoder is not in the store yet, the RLIHF runs (and what follows them) are placeholders
without keys: the plan is made again once the decoder exists.
"""

from __future__ import annotations

import json
import math
import statistics
from dataclasses import dataclass, field
from typing import Union

from rlihf_cli.artefacts import Decoder, EpochSet, Evaluation, Policy, Report, match_subject
from rlihf_cli.eeg import decoder_config as decoder_stage
from rlihf_cli.eeg.decoder_config import DecoderConfig
from rlihf_cli.errors import BadInput
from rlihf_cli.report import build as report_stage
from rlihf_cli.rl import evaluate as evaluate_stage
from rlihf_cli.rl.evaluate_config import EvaluationConfig
from rlihf_cli.rl.train_config import TrainConfig
from rlihf_cli.sim.env import TaskConfig
from rlihf_cli.store import MANIFEST, Store, artefact_key
from rlihf_cli.sweep.protocol import Protocol

# Single-core speeds for the CPU-hour estimate where the store has no measured run of the kind.
DEFAULT_TRAIN_STEPS_PER_S = {"sparse": 33.0, "dense": 33.0, "rlihf": 30.0}
"""SAC with 256-256 layers on one core: a 150k-step run in about 75 min (rlihf: the decoder on every step)."""
DEFAULT_EVALUATION_STEPS_PER_S = 150.0
"""Rollout steps of a deterministic policy per second, one core."""
DEFAULT_EXPERT_STEPS_PER_S = 150.0
"""Scripted-expert steps per second (the demos before learning)."""
DEFAULT_DECODER_EPOCHS_PER_S = 150.0
"""EEG epochs (32 channels x 2 s) through one EEGNet training pass per second, one core."""
REPORT_CPU_S = 60.0


@dataclass(frozen=True)
class DecoderWork:
    config: DecoderConfig
    epochs: str


@dataclass(frozen=True)
class TrainWork:
    config: TrainConfig
    epochs: str | None
    decoder: str | None
    feedback: str


@dataclass(frozen=True)
class EvaluationWork:
    config: EvaluationConfig
    policy: str | None = None
    """The policy's key; None for a reference policy."""
    reference: str | None = None
    task: TaskConfig | None = None


@dataclass(frozen=True)
class ReportWork:
    evaluations: tuple[str, ...]


Work = Union[DecoderWork, TrainWork, EvaluationWork, ReportWork]


@dataclass(frozen=True)
class Node:
    id: str
    kind: str
    """The artefact kind it produces: decoder, policy, evaluation or report."""
    condition: str
    subject: str | None
    seed: int | None
    key: str | None
    """None while it depends on a node that is not in the store yet (a placeholder)."""
    cached: bool
    needs: tuple[str, ...]
    cpu_s: float
    """Estimated single-core seconds to compute it."""
    work: Work | None
    """The stage call; None for a placeholder."""
    total_steps: int | None = None
    """Steps the progress counts (training steps), where there are any."""
    evaluates: str | None = None
    """For a policy's evaluation: the policy node's id."""

    @property
    def pending(self) -> bool:
        return not self.cached


@dataclass
class Plan:
    protocol: Protocol
    epochs: str | None
    """The epoch set's key; None for a protocol without RLIHF runs."""
    nodes: list[Node]
    unresolved: str | None = None
    """Why some nodes are placeholders (and what resolves them), or None."""
    rates: "Rates | None" = None

    def node(self, node_id: str) -> Node:
        return next(n for n in self.nodes if n.id == node_id)

    @property
    def pending(self) -> list[Node]:
        return [n for n in self.nodes if n.pending]

    @property
    def pending_cpu_hours(self) -> float:
        return sum(n.cpu_s for n in self.pending) / 3600

    @property
    def report(self) -> Node | None:
        return next((n for n in self.nodes if n.kind == Report.kind), None)


def _in_store(store: Store, kind: str, key: str | None) -> bool:
    return key is not None and (store.artefact_dir(kind, key) / MANIFEST).is_file()


def rank_subjects(decoder: Decoder, ranks: tuple[str, ...]) -> list[tuple[str, str]]:
    """(rank, subject) by EEGNet's held-out balanced accuracy: best, median, worst.

    Sorted from worst to best (ties by subject id), the median is the lower middle one, the
    ((n + 1) // 2)-th worst. A subject that holds two ranks (fewer than three subjects) runs once.
    """
    rows = sorted((r["balanced_accuracy"], r["subject"]) for r in decoder.metrics() if r["model"] == "eegnet")
    subjects = [s for _, s in rows]
    position = {"worst": 0, "median": (len(subjects) - 1) // 2, "best": len(subjects) - 1}
    picked: dict[str, str] = {}
    for rank in ranks:
        picked.setdefault(subjects[position[rank]], rank)
    return [(rank, subject) for subject, rank in picked.items()]


@dataclass
class Rates:
    """Single-core speeds for the estimate: measured on this store's finished runs where it has some."""

    train: dict[str, float]
    evaluation: float
    measured: list[str] = field(default_factory=list)

    @classmethod
    def from_store(cls, store: Store, protocol: Protocol) -> "Rates":
        train, measured = dict(DEFAULT_TRAIN_STEPS_PER_S), []
        samples: dict[str, list[float]] = {}
        for m in store.manifests(Policy.kind):
            sac, summary = m["config"]["sac"], m["summary"]
            if (tuple(sac["net_arch"]), sac["batch_size"]) != (protocol.sac.net_arch, protocol.sac.batch_size):
                continue
            if summary.get("threads") == 1 and summary.get("steps_per_s") and summary.get("feedback_mode") in (None, protocol.feedback):
                samples.setdefault(m["config"]["reward"], []).append(float(summary["steps_per_s"]))
        for reward, values in samples.items():
            train[reward] = statistics.median(values)
            measured.append(f"{reward} training ({len(values)} run{'s' * (len(values) > 1)})")
        evaluation, eval_samples = DEFAULT_EVALUATION_STEPS_PER_S, []
        for m in store.manifests(Evaluation.kind):
            policy_manifest = store.artefact_dir(Policy.kind, m["inputs"].get("policy", "")) / MANIFEST
            if not (m["inputs"].get("policy") and policy_manifest.is_file() and m["wall_time_s"] > 0):
                continue
            policy_config = json.loads(policy_manifest.read_text())["config"]
            horizon = policy_config["task"]["scene"]["horizon"]
            if (horizon, tuple(policy_config["sac"]["net_arch"])) == (protocol.scene.horizon, protocol.sac.net_arch):
                eval_samples.append(m["summary"]["rollouts"] * horizon / m["wall_time_s"])
        if eval_samples:
            evaluation = statistics.median(eval_samples)
            measured.append(f"evaluation ({len(eval_samples)})")
        return cls(train, evaluation, measured)

    def train_s(self, config: TrainConfig) -> float:
        return config.steps / self.train[config.reward] + config.sac.demos * config.task.scene.horizon / DEFAULT_EXPERT_STEPS_PER_S

    def evaluation_s(self, checkpoints: int, config: EvaluationConfig, horizon: int) -> float:
        return checkpoints * config.rollouts * horizon / self.evaluation

    @staticmethod
    def decoder_s(config: DecoderConfig, epochs: EpochSet) -> float:
        folds, total = epochs.summary["subjects"], epochs.summary["epochs"]
        return folds * config.max_epochs * total * (folds - 1) / folds / DEFAULT_DECODER_EPOCHS_PER_S


def make_plan(protocol: Protocol, store: Store, epochs: EpochSet | None, rates: Rates | None = None) -> Plan:
    """Every node of the protocol with its key and whether the store holds it already."""
    if protocol.needs_decoder and epochs is None:
        raise BadInput(f"protocol {protocol.source} has RLIHF conditions and needs an epoch set: run `rlihf preprocess` or pass --epochs KEY.")
    rates = rates or Rates.from_store(store, protocol)
    nodes: list[Node] = []
    unresolved = None

    def add(kind: str, node_id: str, condition: str, key: str | None, needs: tuple[str, ...], cpu_s: float, work: Work | None,
            subject: str | None = None, seed: int | None = None, **extra) -> Node:
        node = Node(node_id, kind, condition, subject, seed, key, _in_store(store, kind, key), needs, cpu_s, work, **extra)
        nodes.append(node)
        return node

    decoder_key = None
    subjects: list[tuple[str, str | None]] = []  # (label, subject id or None while unknown)
    if protocol.needs_decoder:
        decoder_key = artefact_key(Decoder.kind, Decoder.schema_version, *decoder_stage.identity(protocol.decoder, epochs.key))
        add(Decoder.kind, "decoder", "decoder", decoder_key, (), rates.decoder_s(protocol.decoder, epochs), DecoderWork(protocol.decoder, epochs.key))
        choice = protocol.subjects
        if choice.select == "all":
            subjects = [(s, s) for s in epochs.subjects]
        elif choice.select == "listed":
            what = f"protocol {protocol.source}: field 'subjects.ids' (epoch set {epochs.key[:12]})"
            subjects = [(s, s) for s in dict.fromkeys(match_subject(i, epochs.subjects, what) for i in choice.ids)]
        elif _in_store(store, Decoder.kind, decoder_key):
            decoder = Decoder.load(store.artefact_dir(Decoder.kind, decoder_key))
            subjects = [(f"{s} ({rank})", s) for rank, s in rank_subjects(decoder, choice.ranks)]
        else:
            subjects = [(f"<{rank}>", None) for rank in choice.ranks]
            unresolved = (f"the RLIHF subjects ({', '.join(choice.ranks)} by decoder accuracy) are chosen once decoder "
                          f"{decoder_key[:12]} is in the store; until then their runs have no keys")

    horizon = protocol.scene.horizon
    checkpoints = math.ceil(protocol.steps / protocol.eval_every)
    evaluation_nodes: list[Node] = []
    for seed in protocol.seeds:
        for condition in protocol.conditions:
            for label, subject in (subjects if condition.reward == "rlihf" else [(None, None)]):
                placeholder = condition.reward == "rlihf" and subject is None
                config = protocol.train_config(condition, "placeholder" if placeholder else subject, seed)
                key = work = None
                inputs = {"epochs": epochs.key, "decoder": decoder_key} if condition.reward == "rlihf" and epochs else {}
                if not placeholder:
                    key = artefact_key(Policy.kind, Policy.schema_version, config.as_key_config(), inputs)
                    work = TrainWork(config, inputs.get("epochs"), inputs.get("decoder"), protocol.feedback)
                needs = ("decoder",) if condition.reward == "rlihf" else ()
                policy_id = f"policy {condition.name}" + (f" subject {label}" if label else "") + f" seed {seed}"
                policy = add(Policy.kind, policy_id, condition.name, key, needs, rates.train_s(config), work,
                             subject=label, seed=seed, total_steps=protocol.steps)
                eval_key = eval_work = None
                if key is not None:
                    eval_key = artefact_key(Evaluation.kind, Evaluation.schema_version, *evaluate_stage.policy_identity(protocol.evaluation, key))
                    eval_work = EvaluationWork(protocol.evaluation, policy=key)
                evaluation_nodes.append(add(
                    Evaluation.kind, f"evaluation of {policy_id}", condition.name, eval_key, (policy.id,),
                    rates.evaluation_s(checkpoints, protocol.evaluation, horizon), eval_work, subject=label, seed=seed, evaluates=policy.id,
                ))
    for name in protocol.references:
        config, inputs = evaluate_stage.reference_identity(protocol.evaluation, name, protocol.reference_task)
        evaluation_nodes.append(add(
            Evaluation.kind, f"evaluation of {name}", name, artefact_key(Evaluation.kind, Evaluation.schema_version, config, inputs), (),
            rates.evaluation_s(1, protocol.evaluation, horizon), EvaluationWork(protocol.evaluation, reference=name, task=protocol.reference_task),
        ))
    keys = [n.key for n in evaluation_nodes]
    report_key = report_work = None
    if evaluation_nodes and all(keys):
        report_key = artefact_key(Report.kind, Report.schema_version, *report_stage.identity(keys))
        report_work = ReportWork(tuple(sorted(keys)))
    add(Report.kind, "report", "report", report_key, tuple(n.id for n in evaluation_nodes), REPORT_CPU_S, report_work)
    return Plan(protocol, epochs.key if epochs else None, nodes, unresolved, rates)


def resolve_epochs(store: Store, key: str | None, protocol: Protocol) -> EpochSet | None:
    """The epoch set the sweep uses: ``--epochs KEY`` or the newest in the store (none without RLIHF runs)."""
    if not protocol.needs_decoder and key is None:
        return None
    try:
        return EpochSet.resolve(store, key)
    except BadInput as error:
        raise BadInput(f"--epochs: {error}") from None
