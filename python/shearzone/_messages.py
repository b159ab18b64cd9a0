"""One channel for each kind of message of a library call.

- Warnings (a likely unit slip, a missing noise-free solution, realizations
  left out) are Python :mod:`warnings` of category
  :class:`~shearzone.ShearzoneWarning`, raised at the line of the caller's
  code that called :mod:`shearzone` (not at a line of this package).
- Information (the backend chosen, a checkpoint discarded) goes to the
  :mod:`logging` logger ``"shearzone"`` at level INFO.
- Progress is the reporter's (``progress=``); nothing else is printed.

Also the environment the command line sets for itself before any thread
starts (:func:`quiet_headless_vulkan`).
"""

from __future__ import annotations

import logging
import os
import sys
import warnings

from ._errors import NoContinuumWarning, ShearzoneWarning

logger = logging.getLogger("shearzone")

_PKG = os.path.dirname(os.path.abspath(__file__)) + os.sep


def caller_stacklevel() -> int:
    """The ``stacklevel`` that makes :func:`warnings.warn`, called by the
    function that calls this one, point at the first frame outside the
    package."""
    frame = sys._getframe(1)  # the function that will call warnings.warn
    level = 1
    while frame is not None and os.path.abspath(frame.f_code.co_filename).startswith(_PKG):
        frame = frame.f_back
        level += 1
    return level


def warn(message: str, category: type[Warning] = ShearzoneWarning) -> None:
    """``warnings.warn`` at the caller's line."""
    warnings.warn(message, category, stacklevel=caller_stacklevel())


class Channel:
    """The reporter ``shearzone._core`` is handed for one call: progress goes
    to the user's reporter, notices to :mod:`warnings` and :mod:`logging`
    (each message once: the scenario's notices announced before the run are
    not repeated when the engine announces them again)."""

    def __init__(self, reporter) -> None:
        self.reporter = reporter
        self.seen: set[str] = set()

    def announce(self, kind: str, message: str) -> None:
        """``kind``: ``"warning"`` / ``"unit"`` (a warning),
        ``"unavailable"`` (a :class:`NoContinuumWarning`), else information."""
        if message in self.seen:
            return
        self.seen.add(message)
        if kind in ("warning", "unit"):
            warn(message, ShearzoneWarning)
        elif kind == "unavailable":
            warn(message, NoContinuumWarning)
        else:
            logger.info(message)

    # What shearzone._core calls.
    def update(self, done: int, total: int, stage: str | None) -> None:
        self.reporter.update(done, total, stage)

    def notice(self, level: str, message: str) -> None:
        self.announce(level, message)
        self.reporter.notice(level, message)

    def close(self) -> None:
        self.reporter.close()


def quiet_headless_vulkan(environ=os.environ) -> bool:
    """What ``shearzone`` (the program) does first thing in ``main``: keeps
    Mesa's Vulkan device-select layer from printing ``error: XDG_RUNTIME_DIR
    is invalid or not set in the environment.`` in a headless session by
    setting ``NODEVICE_SELECT=1``, unless a session directory exists
    (``XDG_RUNTIME_DIR``, absolute and a directory) or the user configured the
    layer (``MESA_VK_DEVICE_SELECT``, ``NODEVICE_SELECT``). Set through
    :data:`os.environ` when the package is imported, before the engine starts
    any thread; returns whether it set it."""
    d = environ.get("XDG_RUNTIME_DIR")
    session = d is not None and os.path.isabs(d) and os.path.isdir(d)
    configured = "MESA_VK_DEVICE_SELECT" in environ or "NODEVICE_SELECT" in environ
    if not session and not configured:
        environ["NODEVICE_SELECT"] = "1"
        return True
    return False
