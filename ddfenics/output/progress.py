"""Progress of long runs: a live bar at a terminal, plain lines in a file or a pipe.

DD load steps (:func:`ddfenics.solve.run.run_dd`), sampling iterations
(:class:`ddfenics.sampling.AdaptiveSampling`) and unit-cell campaigns
(:func:`micro_yade.campaign.run_jobs`) report through a :class:`Tracker`. When its log is
``print`` and standard output is a terminal, the tracker shows a live progress bar (rich),
with the estimated time left where asked (campaigns), and prints its lines above the bar;
otherwise it passes its lines to the log unchanged, so a log file or a pipe reads as before.
Trackers opened while another is live (the DD run and the campaign inside a sampling
iteration) become further rows of the same display. ``DDFENICS_PROGRESS=plain`` turns the bar
off; rich's own ``TTY_COMPATIBLE`` / ``FORCE_COLOR`` say whether a stream is a terminal.
"""

from __future__ import annotations

import builtins
import os
import sys
import time
from collections.abc import Callable
from types import TracebackType

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TaskID, TextColumn, TimeElapsedColumn

#: ``plain`` turns the live bar off
SWITCH = "DDFENICS_PROGRESS"

_live: Progress | None = None   # the display shared by the trackers open at this moment
_open = 0


def at_terminal(log: Callable[[str], None] | None) -> bool:
    """True if a tracker with this log shows a live bar: the log is ``print`` and standard
    output is a terminal (and ``DDFENICS_PROGRESS`` is not ``plain``)."""
    if log is not builtins.print or os.environ.get(SWITCH) == "plain":
        return False
    return Console(file=sys.stdout).is_terminal


class Tracker:
    """Progress of ``total`` units of work (``None``: unknown) named ``description``.

    Use as a context manager; :meth:`advance` after each unit, :meth:`line` for the lines
    of the run (printed above the bar at a terminal, else given to ``log``). ``eta`` adds the
    estimated time left to the bar. ``log=None``: silent (the other ranks of an MPI run).
    """

    def __init__(self, description: str, total: int | None, log: Callable[[str], None] | None = print,
                 *, eta: bool = False) -> None:
        self.description, self.total, self.log, self.eta = description, total, log, eta
        self.live = at_terminal(log)
        self._task: TaskID | None = None
        self._done, self._t0 = 0, time.monotonic()

    def __enter__(self) -> Tracker:
        global _live, _open
        if self.live:
            if _live is None:
                columns = [TextColumn("{task.description}"), BarColumn(), MofNCompleteColumn(),
                           TimeElapsedColumn(), TextColumn("{task.fields[left]}")]
                _live = Progress(*columns, console=Console(file=sys.stdout), transient=False)
                _live.start()
            _open += 1
            self._task = _live.add_task(self.description, total=self.total, left="")
        self._done, self._t0 = 0, time.monotonic()
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()

    def close(self) -> None:
        global _live, _open
        if self._task is None:
            return
        _live.refresh()                # its last state is shown once
        _live.remove_task(self._task)
        self._task = None
        _open -= 1
        if _open == 0:
            _live.stop()
            _live = None

    def advance(self, n: int = 1) -> None:
        """``n`` more units done."""
        self._done += n
        if self._task is None:
            return
        _live.advance(self._task, n)
        if self.eta and self.total:
            _live.update(self._task, left=f"about {clock(self.time_left())} left")

    def time_left(self) -> float:
        """Estimated seconds left: the mean time per unit so far times the units left."""
        if not self._done or not self.total:
            return float("nan")
        return (time.monotonic() - self._t0) / self._done * max(self.total - self._done, 0)

    def line(self, text: str) -> None:
        """A line of the run's log."""
        if self._task is not None:
            _live.console.print(text, markup=False, highlight=False)
        elif self.log is not None:
            self.log(text)


def clock(seconds: float) -> str:
    """``H:MM:SS`` (``-:--:--`` if unknown)."""
    if not seconds == seconds:   # nan
        return "-:--:--"
    m, sec = divmod(int(round(seconds)), 60)
    return f"{m // 60}:{m % 60:02d}:{sec:02d}"
