"""Progress lines for long work: one line per finished unit, for the terminal only.

A line is written to ``sys.stderr`` with :data:`MARK` in front. In a notebook run by the stage runner
(``quadmppi.pipeline.runner``) stderr never reaches the rendered page, and the runner forwards the marked lines
to the terminal with the stage's name; in a user's own script they appear on stderr as they are. What a line
says is counts and wall time — never a result — so two builds of the same inputs print the same lines but for
their times.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

MARK = "[quadmppi] "
"""The prefix the stage runner looks for (and strips) to forward a line to the terminal."""


def progress_line(text: str) -> None:
    """Write one progress line (``MARK`` + ``text``) to stderr and flush it."""
    sys.stderr.write(MARK + text.replace("\n", " ") + "\n")
    sys.stderr.flush()


def duration(seconds: float) -> str:
    """A wall time as people read it: '42 s', '3.5 min', '1 h 05 min'."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 3600:
        return f"{seconds / 60:.1f} min"
    return f"{int(seconds // 3600)} h {int(seconds % 3600 // 60):02d} min"


@dataclass
class Eta:
    """The time left of work measured in cost units (episodes, setups × their relative cost).

    ``total``: the units of the whole work; :meth:`done` books finished units, :meth:`left_s` extrapolates the
    wall time per unit so far to the units left. Units read back from a cache are booked with
    ``free=True``: they count as done but not into the rate.
    """

    total: float
    started: float = field(default_factory=time.perf_counter)
    finished: float = 0.0
    paid: float = 0.0

    def done(self, units: float, free: bool = False) -> None:
        """Book ``units`` as finished (``free``: read back, not worked for)."""
        self.finished += units
        if not free:
            self.paid += units

    def elapsed_s(self) -> float:
        """Seconds since the work started."""
        return time.perf_counter() - self.started

    def left_s(self) -> float | None:
        """Seconds left at the rate so far; None before any paid unit finished (no rate yet)."""
        if self.paid <= 0:
            return None
        return max(self.total - self.finished, 0.0) * self.elapsed_s() / self.paid

    def summary(self) -> str:
        """'3.5 min elapsed, about 12 min left' (or '…, done')."""
        left = self.left_s()
        tail = "done" if self.finished >= self.total else ("" if left is None else f"about {duration(left)} left")
        return f"{duration(self.elapsed_s())} elapsed" + (f", {tail}" if tail else "")
