"""Progress for long work: a rich progress bar on a terminal, plain lines in a pipe.

Short runs print nothing. Work that lasts longer than ``delay`` seconds shows a
bar when stderr is a terminal; when it is not (a pipe, a log file, CI), it prints
a plain line to stderr at most every ``interval`` seconds of wall time::

    sim loss: 42.0/120.0 s (35 %), est 0.012 m; 10 s elapsed, about 19 s left

and one closing line (``sim loss: ended at 120.0/120.0 s after 29 s``; whether the
work succeeded is for its own last line to say) if it printed anything.
``enabled=False`` prints nothing; None and True print as above (None: as long as
there is a stderr).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from types import TracebackType
from typing import Any, TextIO

from rich.console import Console
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

PLAIN_INTERVAL = 10.0
"""[s] of wall time between two plain progress lines (off a terminal)."""


def _isatty(stream: TextIO | None) -> bool:
    try:
        return bool(stream is not None and stream.isatty())
    except (AttributeError, ValueError):  # closed or not a file
        return False


class LazyProgress:
    def __init__(self, total: float, description: str, *, enabled: bool | None = None,
                 delay: float = 1.0, unit: str = "s", interval: float = PLAIN_INTERVAL,
                 stream: TextIO | None = None, clock: Callable[[], float] = time.monotonic) -> None:
        self.total = total
        self.description = description
        self._stream = stream
        out = stream if stream is not None else sys.stderr
        self.enabled = (out is not None) if enabled is None else enabled
        self.plain = not _isatty(out)
        """Plain lines (not a terminal) rather than a bar."""
        self.delay = delay
        self.interval = interval
        self.unit = unit
        self._clock = clock
        self._start = clock()
        self._progress: Progress | None = None
        self._task: Any = None  # rich.progress.TaskID once the bar is shown
        self._last = 0.0
        self._printed = False
        self._last_line: float | None = None
        self._done = 0.0

    @property
    def stream(self) -> TextIO:
        return self._stream if self._stream is not None else sys.stderr

    def update(self, done: float, info: str = "") -> None:
        if not self.enabled:
            return
        self._done = done
        now = self._clock()
        if self.plain:
            self._plain(now, done, info)
            return
        if self._progress is None:
            if now - self._start < self.delay:
                return
            self._progress = Progress(
                TextColumn("[bold]{task.description}"), BarColumn(),
                TextColumn("{task.completed:.1f}/{task.total:.1f} " + self.unit),
                TextColumn("{task.fields[info]}"), TimeElapsedColumn(), TimeRemainingColumn(),
                console=Console(file=self._stream, stderr=self._stream is None), transient=False,
            )
            self._progress.start()
            self._task = self._progress.add_task(self.description, total=self.total, info=info)
        if now - self._last >= 0.1 or done >= self.total:
            self._last = now
            self._progress.update(self._task, completed=done, info=info)

    def _amount(self, done: float) -> str:
        if self.unit == "s":
            return f"{done:.1f}/{self.total:.1f} s"
        return f"{done:g}/{self.total:g} {self.unit}"

    def _plain(self, now: float, done: float, info: str) -> None:
        elapsed = now - self._start
        if elapsed < self.delay:
            return
        if self._last_line is not None and now - self._last_line < self.interval and done < self.total:
            return
        if done >= self.total and not self._printed:
            return  # finished before the first line was due: the closing line says nothing new
        self._last_line = now
        frac = done / self.total if self.total > 0 else 0.0
        left = f", about {elapsed * (1.0 - frac) / frac:.0f} s left" if 0.0 < frac < 1.0 else ""
        text = f"{self.description}: {self._amount(done)} ({100.0 * frac:.0f} %)"
        text += f", {info}" if info else ""
        self._write(f"{text}; {elapsed:.0f} s elapsed{left}")

    def _write(self, line: str) -> None:
        try:
            print(line, file=self.stream, flush=True)
        except (OSError, ValueError):  # a closed pipe must not stop the work
            self.enabled = False
            return
        self._printed = True

    def close(self) -> None:
        if self._progress is not None:
            self._progress.stop()
            self._progress = None
        if self.enabled and self.plain and self._printed:
            self._printed = False
            self._write(f"{self.description}: ended at {self._amount(self._done)} after "
                        f"{self._clock() - self._start:.0f} s")
            self._printed = False

    def __enter__(self) -> LazyProgress:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()
