"""Progress events of the stacked program's routes, and a stderr reporter.

Library calls are quiet: every function of :mod:`lqgf_opt.stacked` that can
take a while accepts ``progress=None`` (the default: nothing is printed) or
a callable that receives :class:`ProgressEvent` objects.  The command line
passes :func:`stderr_progress`.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from typing import Callable, TextIO

__all__ = ["STAGES", "ProgressEvent", "ProgressCallback", "emit", "stderr_progress"]

#: Stages, in the order a route goes through them.
STAGES = ("estimate", "assemble", "build", "solve", "iteration", "polish", "done")


@dataclass(frozen=True)
class ProgressEvent:
    """One progress report.

    Attributes
    ----------
    route : str
        E.g. ``"cvxpy/clarabel"``.
    stage : str
        One of :data:`STAGES`.
    message : str
        Human-readable text (what is being done, or how it ended).
    attempt, attempts : int or None
        1-based attempt number and number of planned attempts (solve stages).
    iteration : int or None
        Solver iteration (``"iteration"`` events).
    elapsed : float
        Seconds since the route started.
    """

    route: str
    stage: str
    message: str = ""
    attempt: int | None = None
    attempts: int | None = None
    iteration: int | None = None
    elapsed: float = 0.0

    def line(self) -> str:
        """One line for a terminal."""
        att = f" attempt {self.attempt}/{self.attempts}" if self.attempt else ""
        it = f" iteration {self.iteration}" if self.iteration is not None else ""
        msg = f": {self.message}" if self.message else ""
        return f"[{self.elapsed:7.1f} s] {self.route} {self.stage}{att}{it}{msg}"


ProgressCallback = Callable[[ProgressEvent], None]


def emit(progress: ProgressCallback | None, route: str, stage: str, t0: float, message: str = "",
         **kw) -> None:
    """Send one event to ``progress`` (no-op when it is None)."""
    if progress is not None:
        progress(ProgressEvent(route=route, stage=stage, message=message,
                               elapsed=time.perf_counter() - t0, **kw))


def stderr_progress(stream: TextIO | None = None, *, every_s: float = 2.0) -> ProgressCallback:
    """A progress callback that writes one line per stage to stderr.

    Parameters
    ----------
    stream : file-like, optional
        Default ``sys.stderr`` (looked up at each call, so pytest's capture works).
    every_s : float
        Iteration events are printed at most this often (per route); other
        stages always print.

    Returns
    -------
    callable

    Examples
    --------
    >>> import io
    >>> buf = io.StringIO()
    >>> cb = stderr_progress(buf)
    >>> cb(ProgressEvent("cvxpy/clarabel", "solve", "static regularisation 1e-12", 1, 2))
    >>> buf.getvalue().strip()
    '[    0.0 s] cvxpy/clarabel solve attempt 1/2: static regularisation 1e-12'
    """
    last: dict[str, float] = {}

    def report(ev: ProgressEvent) -> None:
        if ev.stage == "iteration":
            now = time.monotonic()
            if now - last.get(ev.route, -float("inf")) < every_s:
                return
            last[ev.route] = now
        out = stream if stream is not None else sys.stderr
        print(ev.line(), file=out, flush=True)

    return report
