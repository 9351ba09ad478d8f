"""Progress reporting for long work: a rich bar on a terminal, a quiet summary otherwise.

Usage::

    with Progress("fitting", total=n) as bar:
        for i in range(n):
            ...
            bar.advance(info="psnr 24.1")

When stdout is not a terminal (CI, pipes, log files) nothing is drawn while the work runs;
one line is printed when it ends: ``fitting: 1200/1200 in 61.3 s (psnr 24.1)``.
Pass ``enabled=False`` to silence it entirely (library use, tests).
"""

from __future__ import annotations

import sys
import time


class Progress:
    """A context manager around a counted task. ``advance(n, info=...)`` moves it on."""

    def __init__(self, description: str, total: int | None = None, enabled: bool = True,
                 stream=None):
        self.description = description
        self.total = total
        self.enabled = enabled
        self.stream = stream if stream is not None else sys.stdout
        self.done = 0
        self.info = ""
        self._rich = None
        self._task = None
        self._t0 = 0.0

    def __enter__(self) -> "Progress":
        self._t0 = time.perf_counter()
        if self.enabled and getattr(self.stream, "isatty", lambda: False)():
            from rich.progress import (BarColumn, MofNCompleteColumn, Progress as RichProgress,
                                       TextColumn, TimeElapsedColumn, TimeRemainingColumn)
            self._rich = RichProgress(
                TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                TimeElapsedColumn(), TextColumn("eta"), TimeRemainingColumn(),
                TextColumn("{task.fields[info]}"), transient=False)
            self._rich.start()
            self._task = self._rich.add_task(self.description, total=self.total, info="")
        return self

    def advance(self, n: int = 1, info: str | None = None) -> None:
        self.done += n
        if info is not None:
            self.info = info
        if self._rich is not None:
            self._rich.update(self._task, advance=n, info=self.info)

    def __exit__(self, exc_type, exc, tb) -> None:
        if self._rich is not None:
            self._rich.stop()
        elif self.enabled and exc_type is None:
            seconds = time.perf_counter() - self._t0
            count = f"{self.done}/{self.total}" if self.total is not None else f"{self.done}"
            extra = f" ({self.info})" if self.info else ""
            print(f"{self.description}: {count} in {seconds:.1f} s{extra}", file=self.stream,
                  flush=True)
