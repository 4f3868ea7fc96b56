"""The progress display of `vshp run` and `vshp study`: a rich progress bar on a terminal, a line
per 10 % when stderr is not one (a log or a pipe). With `count=True` (a study's designs, which
finish in any order when they run in parallel) it also shows k/n done and the time left."""

from __future__ import annotations

import sys
import time
from typing import Any

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskProgressColumn,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)


class ProgressBar:
    """`progress(k, n)`: tick k of n done. Stops by itself at k == n; `close()` (or `with`)
    stops it early, e.g. when the run fails."""

    def __init__(self, label: str, stream: Any = None, count: bool = False):
        self.label = label
        self.count = count
        self.console = Console(file=stream if stream is not None else sys.stderr, highlight=False)
        self.start = time.perf_counter()
        self.shown = -1
        self._bar: Progress | None = None
        self._task: Any = None
        self.done = False
        if self.console.is_terminal:
            extra = (MofNCompleteColumn(), TimeRemainingColumn()) if count else ()
            self._bar = Progress(TextColumn("{task.description}"), BarColumn(), TaskProgressColumn(), *extra,
                                 TimeElapsedColumn(), console=self.console)
            self._task = self._bar.add_task(label, total=None)
            self._bar.start()

    def __call__(self, k: int, n: int) -> None:
        if self.done:
            return
        self.done = k >= n
        pct = 100 * k // max(n, 1)
        if self._bar is not None:
            if pct != self.shown or self.done:
                self._bar.update(self._task, completed=k, total=n)
                self.shown = pct
            if self.done:
                self.close()
            return
        if pct // 10 == self.shown // 10 and not self.done:
            return
        self.shown = pct
        done = f" ({k}/{n})" if self.count else ""
        self.console.print(f"{self.label} {pct:3d}%{done}  {time.perf_counter() - self.start:5.1f} s")

    def close(self) -> None:
        if self._bar is not None:
            self._bar.stop()
            self._bar = None

    def __enter__(self) -> ProgressBar:
        return self

    def __exit__(self, *_exc: Any) -> None:
        self.close()
