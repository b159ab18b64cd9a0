"""Progress reporters: what ``progress=True`` shows while a run computes.

``shearzone._core`` calls, from the calling thread (with the GIL held),
``update(done, total, stage)``, ``notice(level, message)`` and finally
``close()``. With tqdm installed the bar is tqdm's (its notebook widget in
Jupyter when ipywidgets is installed, its text bar otherwise); without it,
plain lines on stderr at most every few seconds.

Notices are not the reporters' to show: every call routes them to
:mod:`warnings` (:class:`~shearzone.ShearzoneWarning`) and :mod:`logging`
(``shearzone._messages``) and also hands them to a reporter of your own.
"""

from __future__ import annotations

import sys
import time

__all__ = ["make_reporter", "LineReporter", "QuietReporter"]


class QuietReporter:
    """Shows nothing (warnings and logging still reach their channels)."""

    def update(self, done: int, total: int, stage: str | None) -> None:
        pass

    def notice(self, level: str, message: str) -> None:
        pass

    def close(self) -> None:
        pass


class LineReporter(QuietReporter):
    """``progress: done/total realizations (%), rate/s, elapsed`` lines on
    stderr, at most every ``every`` seconds and once at the end."""

    def __init__(self, every: float = 2.0, stream=None) -> None:
        self.every = every
        self.stream = stream if stream is not None else sys.stderr
        self.start = time.monotonic()
        self.last = self.start
        self.state: tuple[int, int, str | None] | None = None
        self.printed: tuple[int, int, str | None] | None = None

    def _line(self) -> None:
        if self.state is None or self.state == self.printed:
            return
        self.printed = self.state
        done, total, stage = self.state
        secs = max(time.monotonic() - self.start, 1e-9)
        pct = 100.0 * done / total if total else 0.0
        where = f"{stage}: " if stage else ""
        print(
            f"progress: {where}{done}/{total} realizations ({pct:.0f} %), "
            f"{done / secs:.0f}/s, {secs:.1f} s",
            file=self.stream,
            flush=True,
        )

    def update(self, done: int, total: int, stage: str | None) -> None:
        self.state = (done, total, stage)
        now = time.monotonic()
        if now - self.last >= self.every:
            self.last = now
            self._line()

    def close(self) -> None:
        self._line()


class TqdmReporter(QuietReporter):
    """A tqdm bar: ``tqdm.auto`` (a widget in notebooks) when ipywidgets is
    installed; without it the text bar, which a notebook shows too, instead
    of ``tqdm.auto``'s "IProgress not found" warning."""

    def __init__(self) -> None:
        try:
            import ipywidgets  # noqa: F401

            from tqdm.auto import tqdm
        except ImportError:
            from tqdm.std import tqdm

        self.tqdm = tqdm
        self.bar = None
        self.stage: str | None = None

    def update(self, done: int, total: int, stage: str | None) -> None:
        if self.bar is None:
            self.bar = self.tqdm(total=total, unit="real", unit_scale=True, dynamic_ncols=True)
        if self.bar.total != total:
            self.bar.total = total
        if stage != self.stage:
            self.stage = stage
            self.bar.set_description(stage or "")
        self.bar.update(done - self.bar.n)

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()


def make_reporter(progress):
    """The reporter for ``progress``: True (tqdm if installed, else lines on
    stderr), False (quiet), or an object with ``update``, ``notice`` and
    ``close`` methods."""
    if progress is True:
        try:
            return TqdmReporter()
        except ImportError:
            return LineReporter()
    if progress is False or progress is None:
        return QuietReporter()
    for method in ("update", "notice", "close"):
        if not callable(getattr(progress, method, None)):
            from ._errors import ScenarioError

            raise ScenarioError(
                f"invalid argument: `progress` = {progress!r}: True, False, or an object "
                "with update(done, total, stage), notice(level, message) and close() methods",
                field="progress",
                value=repr(progress),
                allowed="True, False, or a reporter object",
            )
    return progress
