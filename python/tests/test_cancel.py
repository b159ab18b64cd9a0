"""Ctrl-C (SIGINT) stops a run within about two seconds with KeyboardInterrupt;
with out= the finished part is a valid partial result that `shearzone resume`
completes to the uninterrupted run's bytes."""

from __future__ import annotations

import json
import os
import signal
import threading
import time

import numpy as np
import pytest

import shearzone


def sigint_after(seconds: float) -> list[float]:
    """Sends this process SIGINT after `seconds`; returns [when it was sent]."""
    sent: list[float] = []

    def fire():
        sent.append(time.monotonic())
        os.kill(os.getpid(), signal.SIGINT)

    threading.Timer(seconds, fire).start()
    return sent


def test_ctrl_c_stops_an_in_memory_run_quickly():
    sent = sigint_after(1.0)
    with pytest.raises(KeyboardInterrupt):
        shearzone.run(preset="refraction", realizations=10**7, backend="cpu", progress=False)
    stopped = time.monotonic() - sent[0]
    assert stopped < 2.0, f"{stopped:.2f} s from SIGINT to KeyboardInterrupt"


class InterruptOnFirstProgress:
    """A reporter that sends SIGINT once the first realizations are done, so
    the run is surely part way (and the exception comes out of Python code
    the engine called, not out of its signal poll)."""

    def __init__(self):
        self.sent = None

    def update(self, done, total, stage):
        if done > 0 and self.sent is None:
            self.sent = time.monotonic()
            os.kill(os.getpid(), signal.SIGINT)

    def notice(self, level, message):
        pass

    def close(self):
        pass


def test_ctrl_c_leaves_a_partial_result_that_resumes_to_the_same_bytes(tmp_path, cli):
    kw = dict(preset="refraction", realizations=1000, seed=9, backend="cpu", threads=1)
    out = tmp_path / "partial"
    r = InterruptOnFirstProgress()
    with pytest.raises(KeyboardInterrupt) as e:
        shearzone.run(out=out, progress=r, **kw)
    assert time.monotonic() - r.sent < 2.0
    assert str(out) in str(e.value) and "finished before were written" in str(e.value)
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False
    done = s["completed_ranges"][0][1]
    assert 0 < done < 1000, done
    assert (tmp_path / ".partial.partial").is_dir()
    cli("resume", str(out), "--quiet")
    whole = shearzone.run(progress=False, **kw)
    assert np.load(out / "counts.npy").tobytes() == whole["counts"].values.tobytes()
    assert json.loads((out / "summary.json").read_text())["complete"] is True


def test_ctrl_c_stops_a_sweep():
    sent = sigint_after(1.0)
    with pytest.raises(KeyboardInterrupt):
        shearzone.sweep(preset="refraction", values=[50, 60, 70], realizations=10**6,
                        backend="cpu", progress=False)
    assert time.monotonic() - sent[0] < 2.0
