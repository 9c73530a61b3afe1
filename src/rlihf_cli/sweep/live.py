"""What the sweep shows while it runs: a live table on a terminal, plain lines in a log.

One row per training run (its evaluation folds into the row once training is done), plus the
decoder, the reference evaluations and the report; one overall bar with the CPU-hours left.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from rlihf_cli.artefacts import Evaluation, Policy
from rlihf_cli.progress import _clock_text
from rlihf_cli.store import Store
from rlihf_cli.sweep.engine import FINISHED, Outcome, read_summary
from rlihf_cli.sweep.plan import Node

LOG_EVERY_S = 30.0
TABLE_ROWS = 24
"""Rows the live table shows at most (running and failed first)."""
_ORDER = {"running": 0, "retrying": 0, "evaluating": 0, "failed": 1, "eval failed": 1, "queued": 2, "eval queued": 2,
          "trained": 3, "waiting": 4, "done": 5, "skipped": 6, "cancelled": 6, "cached": 7}


@dataclass
class Row:
    node: Node
    state: str
    step: str = ""
    rate: str = ""
    eta: str = ""
    success: str = ""
    unit: str = ""


class Status:
    """The rows and the totals, from the engine's states and the workers' progress reports."""

    def __init__(self, store: Store):
        self.store = store
        self.board: dict[str, dict] = {}
        self._summaries: dict[str, dict | None] = {}

    def summary(self, outcome: Outcome, node: Node) -> dict | None:
        if node.id in outcome.results:
            return outcome.results[node.id]["summary"]
        if outcome.states.get(node.id) == "cached":
            if node.key not in self._summaries:
                self._summaries[node.key] = read_summary(self.store, node)
            return self._summaries[node.key]
        return None

    def state(self, outcome: Outcome, node: Node) -> str:
        state = outcome.states[node.id]
        if state == "queued" and node.id in self.board:
            return "retrying" if self.board[node.id].get("attempt", 1) > 1 else "running"
        return state

    def fraction(self, node_id: str) -> float:
        info = self.board.get(node_id, {})
        return min(1.0, info["done"] / info["total"]) if info.get("total") else 0.0

    def progress(self, node_id: str) -> tuple[str, str, str]:
        """(steps done / total, rate, ETA) of a running node."""
        info = self.board.get(node_id)
        if not info or not info.get("total"):
            return "", "", ""
        done, total = info["done"], info["total"]
        step = f"{done:.0f}/{total:.0f}"
        elapsed = info.get("at", 0) - (info.get("started_at") or 0)
        counted = done - info.get("done_at_start", 0.0)
        if elapsed <= 0 or counted <= 0:
            return step, "", ""
        rate = counted / elapsed
        return step, f"{rate:.1f}", _clock_text(max(total - done, 0.0) / rate)

    def rows(self, outcome: Outcome) -> list[Row]:
        plan, rows = outcome.plan, []
        evaluation_of = {n.evaluates: n for n in plan.nodes if n.evaluates}
        for node in plan.nodes:
            if node.evaluates:
                continue
            state, active = self.state(outcome, node), node
            evaluation = evaluation_of.get(node.id)
            if evaluation is not None and outcome.states[node.id] in FINISHED:
                eval_state = self.state(outcome, evaluation)
                active = evaluation
                state = {"waiting": "trained", "queued": "eval queued", "running": "evaluating", "retrying": "evaluating",
                         "failed": "eval failed"}.get(eval_state, eval_state)
                if eval_state == "cached" and outcome.states[node.id] == "done":
                    state = "done"
            row = Row(node, state)
            if state in ("running", "retrying", "evaluating"):
                row.step, row.rate, row.eta = self.progress(active.id)
                row.unit = self.board.get(active.id, {}).get("unit") or "steps"
                if active is evaluation:
                    row.step = "eval " + row.step
            summary = self.summary(outcome, evaluation) if evaluation is not None else (
                self.summary(outcome, node) if node.kind == Evaluation.kind else None)
            if summary and summary.get("curve"):
                row.success = f"{summary['curve'][-1]['success_rate']:.2f}"
            rows.append(row)
        return rows

    def cpu_hours(self, outcome: Outcome) -> tuple[float, float]:
        """(CPU-hours of this sweep's work, CPU-hours of it left), from the plan's estimates."""
        total = left = 0.0
        for node in outcome.plan.nodes:
            state = self.state(outcome, node)
            if state in ("cached", "failed", "skipped", "cancelled"):
                continue
            total += node.cpu_s
            if state in ("waiting", "queued"):
                left += node.cpu_s
            elif state in ("running", "retrying"):
                left += node.cpu_s * (1 - self.fraction(node.id))
        return total / 3600, left / 3600

    def counts(self, outcome: Outcome) -> dict[str, int]:
        counts: dict[str, int] = {}
        for node in outcome.plan.nodes:
            state = self.state(outcome, node)
            counts[state] = counts.get(state, 0) + 1
        return counts

    def overall(self, outcome: Outcome) -> str:
        counts = self.counts(outcome)
        order = ("done", "running", "retrying", "queued", "waiting", "failed", "skipped", "cancelled", "cached")
        _, left = self.cpu_hours(outcome)
        return ", ".join(f"{counts[s]} {s}" for s in order if counts.get(s)) + f"; about {left:.2f} CPU-h left"


def node_label(node: Node) -> str:
    parts = [node.kind if node.kind != Policy.kind else "run", node.condition]
    if node.subject:
        parts.append(f"subject {node.subject}")
    if node.seed is not None:
        parts.append(f"seed {node.seed}")
    return " ".join(parts) if node.kind == Policy.kind else node.id


class _View:
    """What the engine calls; the subclasses decide how it is shown."""

    def __init__(self, store: Store, console):
        self.status = Status(store)
        self.console = console

    def say(self, text: str, style: str | None = None) -> None:
        self.console.print(text, style=style, markup=False, highlight=False, soft_wrap=True)

    def begin(self, outcome: Outcome) -> None:
        pass

    def update(self, outcome: Outcome, board: dict, events: list) -> None:
        self.status.board = board
        for node_id, kind, message in events:
            if kind == "start" and board.get(node_id, {}).get("attempt", 1) > 1:
                self.say(f"{node_id}: retried after its worker was lost ({message})", "yellow")
            elif kind == "note":
                self.say(f"{node_id}: {message}")

    def finished(self, outcome: Outcome, node_id: str) -> None:
        state = outcome.states[node_id]
        if state == "done":
            self.say(f"done: {node_id} -> {outcome.results[node_id]['key'][:12]}")
        elif state == "failed":
            self.say(f"failed: {node_id}: {outcome.errors[node_id]}", "red")

    def replanned(self, outcome: Outcome) -> None:
        chosen = sorted({n.subject for n in outcome.plan.nodes if n.kind == Policy.kind and n.subject})
        self.say(f"decoder in the store: RLIHF subjects {', '.join(chosen)}")

    def cancelled(self, outcome: Outcome, count: int) -> None:
        self.say(f"cancelled {count} queued or running task(s); finished artefacts stay in the store", "yellow")

    def end(self, outcome: Outcome) -> None:
        pass


class Quiet(_View):
    def say(self, text: str, style: str | None = None) -> None:
        if style == "red":
            super().say(text, style)


class LogLines(_View):
    """Events as they happen, and every ``interval`` seconds the totals and each running node."""

    def __init__(self, store: Store, console, interval: float = LOG_EVERY_S, clock=time.monotonic):
        super().__init__(store, console)
        self.interval, self.clock = interval, clock
        self.printed_at: float | None = None

    def update(self, outcome: Outcome, board: dict, events: list) -> None:
        super().update(outcome, board, events)
        now = self.clock()
        if self.printed_at is None or now - self.printed_at >= self.interval:
            self.printed_at = now
            self.say("sweep: " + self.status.overall(outcome))
            for row in self.status.rows(outcome):
                if row.step:
                    rate = f", {row.rate} {row.unit}/s, eta {row.eta}" if row.rate else ""
                    self.say(f"  {node_label(row.node)}: {row.state}, {row.step} {row.unit}{rate}")

    def end(self, outcome: Outcome) -> None:
        self.say("sweep: " + self.status.overall(outcome))


class LiveTable(_View):
    """A rich table of the runs under one overall bar, redrawn in place."""

    def __init__(self, store: Store, console):
        super().__init__(store, console)
        from rich.live import Live
        from rich.progress import BarColumn, Progress, TaskProgressColumn, TextColumn, TimeElapsedColumn

        self.bar = Progress(TextColumn("[bold]sweep"), BarColumn(), TaskProgressColumn(), TextColumn("{task.fields[left]}"),
                            TimeElapsedColumn(), console=console)
        self.task = self.bar.add_task("sweep", total=1.0, left="")
        self.live = Live(console=console, refresh_per_second=2, transient=False)
        self.outcome: Outcome | None = None

    def say(self, text: str, style: str | None = None) -> None:
        self.live.console.print(text, style=style, markup=False, highlight=False, soft_wrap=True)

    def begin(self, outcome: Outcome) -> None:
        self.outcome = outcome
        self.live.start()
        self._draw()

    def update(self, outcome: Outcome, board: dict, events: list) -> None:
        super().update(outcome, board, events)
        self.outcome = outcome
        self._draw()

    def _draw(self) -> None:
        from rich.console import Group
        from rich.table import Table

        outcome = self.outcome
        rows = sorted(self.status.rows(outcome), key=lambda r: _ORDER.get(r.state, 9))
        table = Table(caption=self.status.overall(outcome), caption_justify="left")
        for column in ("run", "subject", "seed", "state", "step", "steps/s", "ETA", "success"):
            table.add_column(column, justify="left" if column in ("run", "state") else "right")
        for row in rows[:TABLE_ROWS]:
            node = row.node
            name = node.condition if node.kind == Policy.kind else node.id
            style = {"failed": "red", "eval failed": "red", "running": "bold", "evaluating": "bold", "retrying": "yellow"}.get(row.state)
            table.add_row(name, node.subject or "", "" if node.seed is None else str(node.seed), row.state, row.step, row.rate, row.eta,
                          row.success, style=style)
        if len(rows) > TABLE_ROWS:
            table.add_row(f"... {len(rows) - TABLE_ROWS} more", "", "", "", "", "", "", "")
        total, left = self.status.cpu_hours(outcome)
        self.bar.update(self.task, total=max(total, 1e-9), completed=total - left, left=f"{left:.2f} CPU-h left")
        self.live.update(Group(table, self.bar.get_renderable()))

    def end(self, outcome: Outcome) -> None:
        self.outcome = outcome
        self._draw()
        self.live.stop()


def make_view(store: Store, console, quiet: bool):
    if quiet:
        return Quiet(store, console)
    return LiveTable(store, console) if console.is_terminal else LogLines(store, console)


def plan_table(plan):
    """The plan as a rich table: per node its kind, condition, key prefix, cached / pending and estimate."""
    from rich.table import Table

    eeg = f", epoch set {plan.epochs[:12]}" if plan.epochs else ""
    table = Table(title=f"sweep plan: protocol {plan.protocol.name} ({plan.protocol.source}){eeg}")
    for column in ("kind", "condition", "subject", "seed", "key", "state", "est. CPU-h"):
        table.add_column(column, justify="right" if column in ("seed", "est. CPU-h") else "left", no_wrap=True)
    for node in plan.nodes:
        table.add_row(node.kind, node.condition, node.subject or "", "" if node.seed is None else str(node.seed),
                      node.key[:12] if node.key else "(unknown)", "cached" if node.cached else "pending",
                      "" if node.cached else f"{node.cpu_s / 3600:.3f}")
    pending = plan.pending
    rates = ", ".join(plan.rates.measured) if plan.rates and plan.rates.measured else "none"
    table.caption = (f"{len(plan.nodes)} nodes: {len(plan.nodes) - len(pending)} cached, {len(pending)} pending, about "
                     f"{plan.pending_cpu_hours:.2f} CPU-h pending at one core per node (speeds measured in this store: {rates}; "
                     "otherwise defaults)")
    table.caption_justify = "left"
    return table
