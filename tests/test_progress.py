"""Progress of long runs (issue 36, item 6): a live bar at a terminal, plain lines otherwise."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from pathlib import Path

import pytest

from ddfenics.output import progress
from ddfenics.output.progress import Tracker, clock

#: a campaign of 3 jobs inside a loop of 2 iterations, as the sampling loop runs one
SCRIPT = """
import time
from ddfenics.output.progress import Tracker
with Tracker("sampling iterations", 2) as outer:
    for k in range(2):
        outer.line(f"iteration {k}")
        with Tracker("unit-cell jobs", 3, eta=True) as bar:
            for i in range(3):
                time.sleep(0.05)
                bar.advance()
                bar.line(f"job {k}/{i}")
        outer.advance()
print("after")
"""
LINES = ["iteration 0", "job 0/0", "job 0/1", "job 0/2", "iteration 1", "job 1/0", "job 1/1", "job 1/2", "after"]


def _env(**extra: str) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("FORCE_COLOR", "TTY_COMPATIBLE", progress.SWITCH)}
    return env | {"COLUMNS": "100"} | extra


def _at_terminal(code: str, **extra: str) -> str:
    """Output of ``code`` run with a pseudo-terminal as its standard output."""
    main, child = os.openpty()
    proc = subprocess.Popen([sys.executable, "-c", code], stdout=child, stderr=subprocess.PIPE, env=_env(**extra))
    os.close(child)
    out = b""
    while True:
        try:
            chunk = os.read(main, 65536)
        except OSError:   # EIO: the child closed the terminal
            break
        if not chunk:
            break
        out += chunk
    os.close(main)
    assert proc.wait(timeout=60) == 0, proc.stderr.read().decode()
    proc.stderr.close()
    return out.decode()


def test_pipe_gets_plain_lines():
    p = subprocess.run([sys.executable, "-c", SCRIPT], env=_env(), capture_output=True, text=True, timeout=60,
                       check=True)
    assert p.stdout.splitlines() == LINES
    assert "\x1b" not in p.stdout and p.stderr == ""


def test_terminal_gets_a_live_bar_with_time_left():
    out = _at_terminal(SCRIPT)
    assert "\x1b[" in out                                   # escape codes: a live display
    assert "unit-cell jobs" in out and "sampling iterations" in out   # both rows, one display
    assert "3/3" in out and "1/2" in out and "left" in out
    text = re.split(r"[\r\n]+", re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", out))   # the rendered lines
    assert [t for t in text if t in LINES] == LINES        # the lines, in order, above the bar


def test_plain_switch_turns_the_bar_off():
    out = _at_terminal(SCRIPT, DDFENICS_PROGRESS="plain")
    assert out.replace("\r\n", "\n").splitlines() == LINES


def test_other_logs_are_never_live(monkeypatch):
    lines: list[str] = []
    with Tracker("jobs", 2, lines.append, eta=True) as bar:
        assert not bar.live
        bar.advance()
        bar.line("one")
        assert bar.time_left() >= 0
    with Tracker("silent", 1, None) as quiet:
        quiet.line("nobody hears this")
    assert lines == ["one"]


def test_time_left_is_the_mean_rate():
    bar = Tracker("jobs", 10, None)
    bar._t0 = time.monotonic() - 4.0          # 4 s for 2 of 10 jobs: 16 s left
    bar.advance(2)
    assert bar.time_left() == pytest.approx(16.0, abs=0.5)
    assert clock(3725.0) == "1:02:05" and clock(float("nan")) == "-:--:--"
    assert clock(Tracker("jobs", 3, None).time_left()) == "-:--:--"


def test_nested_trackers_share_one_display(monkeypatch):
    """Trackers opened while one is live are rows of its display; the last one closed stops it."""
    monkeypatch.setattr(progress, "at_terminal", lambda log: True)
    from rich.console import Console
    seen = []
    monkeypatch.setattr(Console, "print", lambda self, *a, **kw: seen.extend(x for x in a if isinstance(x, str)))
    with Tracker("outer", 1) as outer, Tracker("inner", 2, eta=True) as inner:
        assert outer.live and inner.live and progress._open == 2
        inner.advance(2)
        inner.line("inner line")
    assert progress._live is None and progress._open == 0
    assert seen == ["inner line"]
