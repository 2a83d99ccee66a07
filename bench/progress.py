"""A progress bar per benchmark phase, on a terminal only.

The bars go to stderr and the benchmark's own lines stay on stdout, so a log file, a pipe or
CI sees exactly the lines it saw before (and the JSON as the last line of stdout); on a
terminal the lines scroll above the bars. One bar per phase: the exploration (metres driven
of the route), then each variant and trial (episodes scored of all, with the success rate
so far).
"""

from __future__ import annotations

from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class PhaseBars:
    """`with PhaseBars() as bars:` then `bars.start(name, total)` per phase and `bars.update`
    as it goes. Off (every call does nothing) when `console` is not a terminal."""

    def __init__(self, console: Console | None = None) -> None:
        self.console = console or Console(stderr=True)
        self.enabled = self.console.is_terminal
        self._progress = Progress(
            TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[note]}"),
            TimeElapsedColumn(), TimeRemainingColumn(), console=self.console, disable=not self.enabled,
            redirect_stdout=True, redirect_stderr=False)
        self._current: TaskID | None = None

    def __enter__(self) -> PhaseBars:
        self._progress.start()
        return self

    def __exit__(self, *exc: Any) -> None:
        self.finish()
        self._progress.stop()

    def start(self, description: str, total: float | None) -> None:
        """A new phase: the bar of the one before stays, complete as it ended."""
        self.finish()
        self._current = self._progress.add_task(description, total=total, note="")

    def update(self, completed: float | None = None, total: float | None = None, note: str | None = None) -> None:
        if self._current is None:
            return
        fields: dict[str, Any] = {}
        if completed is not None:
            fields["completed"] = completed
        if total is not None:
            fields["total"] = total
        if note is not None:
            fields["note"] = note
        self._progress.update(self._current, **fields)

    def finish(self) -> None:
        if self._current is not None:
            self._progress.stop_task(self._current)
            self._current = None

    def rendered(self) -> str:
        """The bars as text (what a terminal shows now), for tests and logs."""
        with self.console.capture() as capture:
            self.console.print(self._progress.get_renderable())
        return capture.get()

