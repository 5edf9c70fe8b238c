"""Progress off a terminal: plain lines at a bounded rate (runtime.progress)."""

from __future__ import annotations

import io

from runtime.progress import LazyProgress


class Clock:
    def __init__(self) -> None:
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def test_a_pipe_gets_periodic_plain_lines_and_a_closing_line() -> None:
    out, clock = io.StringIO(), Clock()
    with LazyProgress(100.0, "sim demo", delay=1.0, interval=10.0, stream=out, clock=clock) as bar:
        assert bar.plain  # a StringIO is not a terminal
        for k in range(101):  # one mission second per wall second
            clock.now = float(k)
            bar.update(float(k), "est 0.1 m")
    lines = out.getvalue().splitlines()
    assert "\x1b" not in out.getvalue()  # no terminal control codes in a log
    # After the 1 s delay, one line every 10 s: t = 1, 11, ..., 91, the end, and the closing line.
    assert len(lines) == 12, lines
    assert lines[0].startswith("sim demo: 1.0/100.0 s (1 %), est 0.1 m; 1 s elapsed, about 99 s left")
    assert lines[1].startswith("sim demo: 11.0/100.0 s (11 %)")
    assert lines[-2].startswith("sim demo: 100.0/100.0 s (100 %)")
    assert lines[-1] == "sim demo: ended at 100.0/100.0 s after 100 s"


def test_short_work_prints_nothing_and_disabled_prints_nothing() -> None:
    out, clock = io.StringIO(), Clock()
    with LazyProgress(10.0, "quick", delay=1.0, stream=out, clock=clock) as bar:
        for k in range(11):
            clock.now = 0.05 * k
            bar.update(float(k))
    assert out.getvalue() == ""
    out2 = io.StringIO()
    with LazyProgress(10.0, "off", enabled=False, delay=0.0, stream=out2, clock=clock) as bar:
        clock.now = 100.0
        bar.update(5.0)
    assert out2.getvalue() == ""


def test_work_stopped_early_says_so() -> None:
    out, clock = io.StringIO(), Clock()
    with LazyProgress(4.0, "campaign c", unit="runs", delay=0.0, interval=0.0, stream=out, clock=clock) as bar:
        for k in range(1, 3):
            clock.now = 5.0 * k
            bar.update(k, f"case-{k} ok")
    lines = out.getvalue().splitlines()
    assert lines[0] == "campaign c: 1/4 runs (25 %), case-1 ok; 5 s elapsed, about 15 s left"
    assert lines[1].startswith("campaign c: 2/4 runs (50 %), case-2 ok")
    assert lines[-1] == "campaign c: ended at 2/4 runs after 10 s"
