"""The console of the command line: stdout and stderr, one-line errors, progress bars.

Shared by :mod:`dpafsa.cli`, :mod:`dpafsa.cli_experiments` and
:mod:`dpafsa.cli_reproduce` (so none of them imports another for these).
"""

from __future__ import annotations

import time

import typer
from rich.console import Console

__all__ = ["LazyProgress", "TrialProgress", "err", "fail", "out"]

out = Console()
err = Console(stderr=True)


def fail(message: str, code: int = 2) -> None:
    """Print a one-line error and exit (status 2 for bad input)."""
    err.print(f"error: {message}", markup=False, highlight=False, soft_wrap=True)
    raise typer.Exit(code)


class LazyProgress:
    """A rich progress bar that appears only once a run has taken over a second."""

    def __init__(self, label: str) -> None:
        self.label = label
        self.t0 = time.perf_counter()
        self.bar = None
        self.task = None

    def __call__(self, done: int, total: int) -> None:
        if self.bar is None:
            if time.perf_counter() - self.t0 < 1.0:
                return
            from rich.progress import BarColumn, Progress, TextColumn, TimeRemainingColumn

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                TextColumn("{task.percentage:>5.1f}%"),
                TimeRemainingColumn(),
                console=err,
                transient=True,
            )
            self.bar.start()
            self.task = self.bar.add_task(self.label, total=total)
        self.bar.update(self.task, completed=done)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()


class TrialProgress:
    """Rich progress bar on stderr: finished/total trials, elapsed time and ETA.

    Drawn only when stderr is a terminal and removed when done (transient),
    so logs and tests see nothing.
    """

    def __init__(self, label: str) -> None:
        self.label = label
        self.bar = None
        self.task = None
        self.enabled = err.is_terminal
        self.executor = ""
        self.announced = False

    def __call__(self, done: int, total: int) -> None:
        if not self.announced:
            self.announced = True
            todo = f"{total - done} of {total} trials to run" if done < total else "all trials done"
            where = f" on {self.executor}" if done < total and self.executor else ""
            err.print(f"{self.label}: {todo}{where}", highlight=False, markup=False)
        if not self.enabled:
            return
        if self.bar is None:
            from rich.progress import (
                BarColumn,
                MofNCompleteColumn,
                Progress,
                TextColumn,
                TimeElapsedColumn,
                TimeRemainingColumn,
            )

            self.bar = Progress(
                TextColumn("{task.description}"),
                BarColumn(),
                MofNCompleteColumn(),
                TextColumn("trials"),
                TimeElapsedColumn(),
                TextColumn("ETA"),
                TimeRemainingColumn(),
                console=err,
                transient=True,
            )
            self.bar.start()
            # the trials already on disk are the starting point, not speed
            self.task = self.bar.add_task(self.label, total=total, completed=done)
        self.bar.update(self.task, completed=done, total=total)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.stop()
            self.bar = None
