"""Run a plan's pending nodes as Ray tasks: in dependency order, retried when a worker dies.

Each node is one Ray task that calls its stage function through the store, exactly as the
stage's command would: a training run with ``num_cpus=--cpus-per-run`` (torch threads to
match) and ``num_gpus=--gpus-per-run``, an evaluation, the decoder, the report. A node is
submitted once every node it needs is in the store; Ray places it, and Ray resubmits it
(up to ``MAX_RETRIES`` times) when its worker process or node is lost, whereupon the
training run resumes from its last checkpoint in the store's work directory. A node that
raises is not retried: it is reported with its error, what needs it is skipped, the rest go
on. Ctrl-C cancels the queued and running tasks; whatever finished stays in the store.

Workers report progress to a small actor (the board) that the driver polls for the live table.
"""

from __future__ import annotations

import json
import os
import socket
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

from rlihf_cli.artefacts import Decoder, EpochSet, Policy
from rlihf_cli.errors import BadInput
from rlihf_cli.store import MANIFEST, Store
from rlihf_cli.sweep.plan import DecoderWork, EvaluationWork, Node, Plan, ReportWork, TrainWork, Work

MAX_RETRIES = 3
"""Times Ray reruns a task whose worker or node died (not one that raised)."""
POLL_S = 0.5
CANCEL_WAIT_S = 20.0
"""How long cancelled tasks get to stop cleanly before they are killed."""
PUSH_EVERY_S = 1.0

FINISHED = ("done", "cached")


class StoreNotShared(BadInput):
    """A worker cannot see the store: on a cluster it must lie on a filesystem every node mounts."""


PROBES = ".sweep"
"""Where the driver leaves a file for its workers to find: a worker that does not see it is not on the same store."""


def check_store_visible(root: Path, probe_name: str) -> None:
    """Refuse to work on a store this worker does not see."""
    probe = root / PROBES / probe_name
    if not probe.is_file():
        raise StoreNotShared(
            f"the worker on {socket.gethostname()} cannot see the store {root} (no {probe.relative_to(root)} there): on a cluster "
            "the store must lie on a shared filesystem mounted at the same path on every node."
        )


# -- what runs in a worker --------------------------------------------------------------------


class BoardProgress:
    """The stages' Progress, forwarded to the board at most once a second (notes at once)."""

    def __init__(self, board, node_id: str):
        self.board, self.node_id = board, node_id
        self.fields: dict = {}
        self.pushed_at = 0.0

    def _push(self, force: bool = False) -> None:
        now = time.time()
        if force or now - self.pushed_at >= PUSH_EVERY_S:
            self.pushed_at = now
            self.board.update.remote(self.node_id, dict(self.fields, at=now))

    def start(self, description: str, total: float, unit: str | None = None, done: float = 0.0) -> None:
        now = time.time()
        self.fields.update(description=description, total=float(total), unit=unit or "", done=float(done), started_at=now, done_at_start=float(done))
        self._push(force=True)

    def advance(self, amount: float = 1.0) -> None:
        self.fields["done"] = self.fields.get("done", 0.0) + amount
        self._push()

    def describe(self, description: str) -> None:
        self.fields["description"] = description

    def note(self, message: str) -> None:
        self.board.note.remote(self.node_id, message)

    def flush(self) -> None:
        self._push(force=True)


def run_work(work: Work, store: Store, threads: int, progress) -> object:
    """Call the node's stage function, as its command does; returns the artefact."""
    import torch

    torch.set_num_threads(threads)
    if isinstance(work, DecoderWork):
        from rlihf_cli.eeg import decoder as stage

        epochs = EpochSet.load(store.artefact_dir(EpochSet.kind, work.epochs))
        return stage.run(work.config, epochs, store, threads=threads, folds_parallel=1, progress=progress)
    if isinstance(work, TrainWork):
        from rlihf_cli.rl import train as stage

        epochs = EpochSet.load(store.artefact_dir(EpochSet.kind, work.epochs)) if work.epochs else None
        decoder = Decoder.load(store.artefact_dir(Decoder.kind, work.decoder)) if work.decoder else None
        return stage.run(work.config, store, epochs, decoder, threads=threads, feedback_mode=work.feedback, progress=progress,
                         device="auto")  # a task with no GPU share sees none (CUDA_VISIBLE_DEVICES is empty), so trains on the CPU
    if isinstance(work, EvaluationWork):
        from rlihf_cli.rl import evaluate as stage

        if work.reference:
            return stage.evaluate_reference(work.reference, store, work.config, work.task, progress=progress)
        policy = Policy.load(store.artefact_dir(Policy.kind, work.policy))
        return stage.evaluate_policy(policy, store, work.config, progress=progress, jobs=threads)
    if isinstance(work, ReportWork):
        from rlihf_cli.report import build as stage

        return stage.run(store, list(work.evaluations))
    raise TypeError(f"no stage runs {type(work).__name__}")


def execute(node_id: str, work: Work, store_root: str, probe_name: str, threads: int, board) -> dict:
    """The body of every sweep task."""
    root = Path(store_root)
    check_store_visible(root, probe_name)
    board.begin.remote(node_id, os.getpid(), socket.gethostname())
    progress = BoardProgress(board, node_id)
    artefact = run_work(work, Store(root), threads, progress)
    progress.flush()
    return {"key": artefact.key, "reused": artefact.reused, "summary": artefact.summary}


class Board:
    """Where workers report progress (a Ray actor); the driver takes snapshots."""

    def __init__(self):
        self.nodes: dict[str, dict] = {}
        self.events: list[tuple[str, str, str]] = []

    def begin(self, node_id: str, pid: int, host: str) -> None:
        node = self.nodes.setdefault(node_id, {"attempt": 0})
        node.update(attempt=node["attempt"] + 1, pid=pid, host=host, done=0.0, total=0.0, started_at=None)
        self.events.append((node_id, "start", f"attempt {node['attempt']}, pid {pid} on {host}"))

    def update(self, node_id: str, fields: dict) -> None:
        self.nodes.setdefault(node_id, {"attempt": 1}).update(fields)

    def note(self, node_id: str, message: str) -> None:
        self.events.append((node_id, "note", message))

    def snapshot(self) -> tuple[dict, list]:
        events, self.events = self.events, []
        return self.nodes, events


# -- the driver -------------------------------------------------------------------------------


@dataclass
class Outcome:
    plan: Plan
    states: dict[str, str]
    errors: dict[str, str] = field(default_factory=dict)
    results: dict[str, dict] = field(default_factory=dict)

    @property
    def failed(self) -> list[str]:
        return [i for i, s in self.states.items() if s == "failed"]

    @property
    def skipped(self) -> list[str]:
        return [i for i, s in self.states.items() if s == "skipped"]


class Engine:
    """Submit ready nodes, collect finished ones, re-plan when the decoder resolves the subjects."""

    def __init__(self, store: Store, replan: Callable[[], Plan], view, cpus_per_run: int = 1, gpus_per_run: float = 0.0,
                 max_parallel: int | None = None):
        self.store, self.replan, self.view = store, replan, view
        self.cpus_per_run, self.gpus_per_run, self.max_parallel = cpus_per_run, gpus_per_run, max_parallel

    def _options(self, node: Node) -> dict:
        gpus = self.gpus_per_run if node.kind == Policy.kind else 0
        cpus = 1 if isinstance(node.work, ReportWork) else self.cpus_per_run
        return {"num_cpus": cpus, "num_gpus": gpus, "max_retries": MAX_RETRIES, "retry_exceptions": False, "name": node.id}

    def run(self, plan: Plan) -> Outcome:
        import ray

        task = ray.remote(execute)
        board = ray.remote(num_cpus=0, max_restarts=-1)(Board).remote()
        outcome = Outcome(plan, {n.id: "cached" if n.cached else "waiting" for n in plan.nodes})
        states, in_flight = outcome.states, {}
        root = self.store.root.resolve()
        probe = root / PROBES / f"{socket.gethostname()}-{os.getpid()}-{uuid.uuid4().hex[:8]}"
        probe.parent.mkdir(parents=True, exist_ok=True)
        probe.write_text("rlihf sweep: workers check that they see this file\n")
        self.view.begin(outcome)
        try:
            while True:
                self._skip_blocked(outcome)
                for node in self._ready(outcome):
                    if self.max_parallel and len(in_flight) >= self.max_parallel:
                        break
                    ref = task.options(**self._options(node)).remote(node.id, node.work, str(root), probe.name, self.cpus_per_run, board)
                    in_flight[ref] = node.id
                    states[node.id] = "queued"
                if not in_flight:
                    break
                done, _ = ray.wait(list(in_flight), num_returns=1, timeout=POLL_S)
                for ref in done:
                    self._collect(outcome, in_flight.pop(ref), ref)
                if any(states[n.id] == "done" and n.kind == Decoder.kind for n in outcome.plan.nodes) and outcome.plan.unresolved:
                    self._replan(outcome)
                self.view.update(outcome, *self._snapshot(board))
        except (KeyboardInterrupt, StoreNotShared):
            self._cancel(outcome, in_flight)
            raise
        finally:
            probe.unlink(missing_ok=True)
            self.view.update(outcome, *self._snapshot(board))
            self.view.end(outcome)
        return outcome

    def _snapshot(self, board) -> tuple[dict, list]:
        """The workers' progress; empty if the board is being restarted (progress is only shown, never needed)."""
        import ray

        try:
            return ray.get(board.snapshot.remote(), timeout=10)
        except (ray.exceptions.RayError, TimeoutError):
            return {}, []

    def _ready(self, outcome: Outcome) -> list[Node]:
        states = outcome.states
        return [n for n in outcome.plan.nodes
                if states[n.id] == "waiting" and n.work is not None and all(states[d] in FINISHED for d in n.needs)]

    def _skip_blocked(self, outcome: Outcome) -> None:
        """A node whose input failed (or was skipped) is skipped, and so on down the graph."""
        states = outcome.states
        changed = True
        while changed:
            changed = False
            for n in outcome.plan.nodes:
                if states[n.id] == "waiting" and any(states[d] in ("failed", "skipped") for d in n.needs):
                    states[n.id] = "skipped"
                    blocker = next(d for d in n.needs if states[d] in ("failed", "skipped"))
                    outcome.errors[n.id] = f"not run: {blocker} did not finish"
                    changed = True

    def _collect(self, outcome: Outcome, node_id: str, ref) -> None:
        import ray
        from ray.exceptions import RayTaskError, TaskCancelledError

        node = outcome.plan.node(node_id)
        try:
            result = ray.get(ref)
        except RayTaskError as error:
            cause = error.cause if error.cause is not None else error
            if isinstance(cause, StoreNotShared):
                outcome.states[node_id], outcome.errors[node_id] = "failed", str(cause)
                raise StoreNotShared(str(cause)) from None
            outcome.states[node_id] = "failed"
            outcome.errors[node_id] = str(cause) if isinstance(cause, BadInput) else f"{type(cause).__name__}: {cause}"
        except TaskCancelledError:
            outcome.states[node_id] = "cancelled"
        except ray.exceptions.RayError as error:  # the worker or node died more than MAX_RETRIES times
            outcome.states[node_id] = "failed"
            outcome.errors[node_id] = f"{type(error).__name__} after {MAX_RETRIES} retries: {str(error).splitlines()[0]}"
        else:
            if result["key"] != node.key:
                outcome.states[node_id] = "failed"
                outcome.errors[node_id] = f"internal error: the stage made {node.kind} {result['key'][:12]}, the plan expected {node.key[:12]}"
            else:
                outcome.states[node_id] = "done"
                outcome.results[node_id] = result
        self.view.finished(outcome, node_id)

    def _replan(self, outcome: Outcome) -> None:
        """The decoder is in the store: the plan now knows every subject and key."""
        plan = self.replan()
        states = {n.id: outcome.states.get(n.id, "cached" if n.cached else "waiting") for n in plan.nodes}
        for n in plan.nodes:
            if n.cached and states[n.id] == "waiting":
                states[n.id] = "cached"
        outcome.plan = plan
        outcome.states.clear()  # in place: the run loop holds this dict
        outcome.states.update(states)
        self.view.replanned(outcome)

    def _cancel(self, outcome: Outcome, in_flight: dict) -> None:
        """Stop what was submitted: a clean cancel first (the stage removes its staging), then a kill."""
        import ray

        refs = list(in_flight)
        for ref in refs:
            ray.cancel(ref)
        _, left = ray.wait(refs, num_returns=len(refs), timeout=CANCEL_WAIT_S) if refs else ([], [])
        for ref in left:
            ray.cancel(ref, force=True)
        for node_id in in_flight.values():
            outcome.states[node_id] = "cancelled"
        self.view.cancelled(outcome, len(refs))


def read_summary(store: Store, node: Node) -> dict | None:
    """The summary of a node's artefact in the store (for cached nodes' rows)."""
    if node.key is None:
        return None
    path = store.artefact_dir(node.kind, node.key) / MANIFEST
    return json.loads(path.read_text())["summary"] if path.is_file() else None
