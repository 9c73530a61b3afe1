"""Progress reporting that stages can call without knowing about the terminal."""

from __future__ import annotations

from typing import Protocol


class Progress(Protocol):
    """What a stage calls to report long work; the CLI shows it as a rich progress bar."""

    def start(self, description: str, total: float, unit: str | None = None) -> None: ...

    def advance(self, amount: float = 1.0) -> None: ...

    def describe(self, description: str) -> None: ...

    def note(self, message: str) -> None: ...


class Silent:
    """Progress that shows nothing (library use, tests, ``--quiet``)."""

    def start(self, description: str, total: float, unit: str | None = None) -> None:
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

    def start(self, description: str, total: float, unit: str | None = None) -> None:
        self.unit = unit or self.unit
        self._task = self._bar.add_task(description, total=total, rate="")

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
