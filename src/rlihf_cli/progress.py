"""Progress reporting that stages can call without knowing about the terminal."""

from __future__ import annotations

import time
from typing import Protocol


class Progress(Protocol):
    """What a stage calls to report long work; the CLI shows it as a rich progress bar."""

    def start(self, description: str, total: float, unit: str | None = None, done: float = 0.0) -> None:
        """Begin a task of ``total`` units, ``done`` of them already finished (a resumed run)."""

    def advance(self, amount: float = 1.0) -> None: ...

    def describe(self, description: str) -> None: ...

    def note(self, message: str) -> None: ...


class Silent:
    """Progress that shows nothing (library use, tests, ``--quiet``)."""

    def start(self, description: str, total: float, unit: str | None = None, done: float = 0.0) -> None:
        pass

    def advance(self, amount: float = 1.0) -> None:
        pass

    def describe(self, description: str) -> None:
        pass

    def note(self, message: str) -> None:
        pass


class RichProgress:
    """A rich progress bar on stderr with rate and ETA; notes print above it."""

    def __init__(self, console, unit: str = "items"):
        from rich.progress import BarColumn, MofNCompleteColumn, Progress as Bar, TextColumn, TimeElapsedColumn, TimeRemainingColumn

        self.console = console
        self.unit = unit
        self._bar = Bar(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[rate]}"),
            TimeElapsedColumn(),
            TextColumn("eta"),
            TimeRemainingColumn(),
            console=console,
            transient=False,
        )
        self._task = None

    def __enter__(self) -> "RichProgress":
        self._bar.start()
        return self

    def __exit__(self, *exc) -> None:
        self._bar.stop()

    def start(self, description: str, total: float, unit: str | None = None, done: float = 0.0) -> None:
        self.unit = unit or self.unit
        self._task = self._bar.add_task(description, total=total, completed=done, rate="")

    def advance(self, amount: float = 1.0) -> None:
        if self._task is None:
            return
        self._bar.advance(self._task, amount)
        speed = self._bar.tasks[self._task].speed
        if speed:
            rate = f"{speed:.2f} {self.unit}/s" if speed >= 1 else f"{1 / speed:.1f} s/{self.unit.rstrip('s')}"
            self._bar.update(self._task, rate=rate)

    def describe(self, description: str) -> None:
        """Replace the bar's description (e.g. with the last episode's return)."""
        if self._task is not None:
            self._bar.update(self._task, description=description)

    def note(self, message: str) -> None:
        self.console.print(message, markup=False, highlight=False, soft_wrap=True)


class LineProgress:
    """Progress as one plain line every ``interval`` seconds, for logs (nohup, batch jobs).

    A rich bar that is not drawn on a terminal shows nothing until the work ends; a
    researcher tailing the log of a 70-minute training run needs to see it move.
    """

    def __init__(self, stream, unit: str = "items", interval: float = 30.0, clock=None):
        self.stream = stream
        self.unit = unit
        self.interval = interval
        self.clock = clock or time.monotonic
        self.description = ""
        self.total = 0.0
        self.done = 0.0
        self._started_at = 0.0
        self._counted_from = 0.0
        self._printed_at: float | None = None
        self._printed_done: float | None = None

    def __enter__(self) -> "LineProgress":
        return self

    def __exit__(self, *exc) -> None:
        if self._printed_at is not None and self._printed_done != self.done:
            self._print()  # where an interrupted run stopped

    def start(self, description: str, total: float, unit: str | None = None, done: float = 0.0) -> None:
        self.unit = unit or self.unit
        self.description, self.total = description, float(total)
        self.done = self._counted_from = float(done)
        self._started_at = self.clock()
        self._printed_at = None
        self._printed_done = None

    def advance(self, amount: float = 1.0) -> None:
        self.done += amount
        now = self.clock()
        if self._printed_at is None or now - self._printed_at >= self.interval or self.done >= self.total:
            self._print()

    def describe(self, description: str) -> None:
        self.description = description

    def note(self, message: str) -> None:
        self.stream.write(message + "\n")
        self.stream.flush()

    def line(self) -> str:
        """``description  done/total  rate  eta``, as the rich bar would show them."""
        elapsed = self.clock() - self._started_at
        counted = self.done - self._counted_from
        parts = [self.description, f"{self.done:.0f}/{self.total:.0f} {self.unit}"]
        if elapsed > 0 and counted > 0:
            rate = counted / elapsed
            parts.append(f"{rate:.2f} {self.unit}/s")
            parts.append(f"eta {_clock_text(max(self.total - self.done, 0.0) / rate)}")
        return "  ".join(parts)

    def _print(self) -> None:
        self._printed_at, self._printed_done = self.clock(), self.done
        self.note(self.line())


def _clock_text(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds % 3600 // 60:02d}:{seconds % 60:02d}"
