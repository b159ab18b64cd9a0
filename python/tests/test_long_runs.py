"""Long runs from Python: parts and merge, resume, analyse, calibrate;
SIGTERM with out= like Ctrl-C; the partial Dataset on the exception."""

from __future__ import annotations

import json
import os
import signal
import time
from pathlib import Path

import pytest

import shearzone

KW = dict(preset="refraction", realizations=400, seed=4, backend="cpu", threads=1)


@pytest.fixture(scope="module")
def whole():
    return shearzone.run(progress=False, **KW)


class SignalOnFirstProgress:
    """Sends this process `sig` once the first realizations are done."""

    def __init__(self, sig=signal.SIGINT, after=0, when=None):
        self.sig, self.sent, self.after, self.when = sig, None, after, when

    def update(self, done, total, stage):
        if self.when is not None and not self.when():
            return
        if done > self.after and self.sent is None:
            self.sent = time.monotonic()
            os.kill(os.getpid(), self.sig)

    def notice(self, level, message):
        pass

    def close(self):
        pass


def leftovers(root):
    return [p.name for p in root.rglob("*") if p.name.endswith(".lock") or ".tmp-" in p.name]


def test_shards_merge_to_the_whole_run(tmp_path, whole):
    parts = []
    for i in range(2):
        d = tmp_path / f"shard{i}"
        ds = shearzone.run(out=d, shard=(i, 2), progress=False, **KW)
        assert 0 < ds.attrs["realizations"] < KW["realizations"]
        parts.append(d)
    merged = shearzone.merge(parts, out=tmp_path / "merged", progress=False)
    assert merged["counts"].values.tobytes() == whole["counts"].values.tobytes()
    assert merged.attrs["complete"] is True and merged.attrs["realizations"] == 400
    assert merged["top_center_cm"].item() == whole["top_center_cm"].item()


def test_range_runs_only_that_part(tmp_path):
    ds = shearzone.run(out=tmp_path / "r", range=(0, 100), progress=False, **KW)
    assert ds.attrs["realizations"] == 100
    with pytest.raises(shearzone.ScenarioError) as e:
        shearzone.run(range=(0, 100), progress=False, **KW)
    assert e.value.field == "range"


def test_ctrl_c_in_memory_attaches_the_partial_dataset(tmp_path):
    r = SignalOnFirstProgress()
    with pytest.raises(KeyboardInterrupt) as e:
        shearzone.run(progress=r, **KW)
    part = e.value.partial
    assert part is not None and part.attrs["complete"] is False
    done = part.attrs["realizations"]
    assert 0 < done < KW["realizations"]
    # Exactly the first `done` realizations: a folder run of [0, done).
    ref = shearzone.run(out=tmp_path / "ref", range=(0, done), progress=False, **KW)
    assert part["counts"].values.tobytes() == ref["counts"].values.tobytes()


def test_sigterm_with_out_writes_the_partial_result_and_resume_finishes_it(tmp_path, whole):
    out = tmp_path / "job"

    def previous(signum, frame):  # the handler the caller had
        raise AssertionError("the caller's handler ran during the call")

    old = signal.signal(signal.SIGTERM, previous)
    try:
        r = SignalOnFirstProgress(signal.SIGTERM)
        with pytest.raises(KeyboardInterrupt) as e:
            shearzone.run(out=out, progress=r, **KW)
        restored = signal.getsignal(signal.SIGTERM)
    finally:
        signal.signal(signal.SIGTERM, old)
    assert restored is previous
    assert time.monotonic() - r.sent < 2.0
    s = json.loads((out / "summary.json").read_text())
    assert s["complete"] is False
    assert e.value.partial.attrs["complete"] is False
    assert e.value.partial.attrs["realizations"] == s["realizations"]
    assert (tmp_path / ".job.partial").is_dir()
    assert leftovers(tmp_path) == []
    done = shearzone.resume(out, progress=False, threads=1)
    assert done.attrs["complete"] is True
    assert done["counts"].values.tobytes() == whole["counts"].values.tobytes()
    assert not (tmp_path / ".job.partial").exists() and leftovers(tmp_path) == []


def test_analyse_recomputes_a_folder(tmp_path, whole):
    out = tmp_path / "a"
    shearzone.run(out=out, progress=False, **KW)
    again = shearzone.analyse(out, overrides={"name": "renamed"}, out=tmp_path / "b",
                              progress=False)
    assert again["counts"].values.tobytes() == whole["counts"].values.tobytes()
    assert again["ratio"].item() == whole["ratio"].item()
    assert again.shearzone.summary["scenario"]["name"] == "renamed"
    with pytest.raises(shearzone.ScenarioError) as e:
        shearzone.analyse(out, overrides={"noise.delta": 0.3}, progress=False)
    assert "overrides" in str(e.value) and "--set" not in str(e.value)


def test_calibrate_is_the_programs(cli):
    kw = dict(preset="homogeneous", target_top_width=0.6, realizations=60, iterations=1,
              backend="cpu")
    cal = shearzone.calibrate(progress=False, **kw)
    assert 0.02 <= cal["delta"] <= 0.98 and len(cal["evaluations"]) >= 3
    text = cli("calibrate", "--preset", "homogeneous", "--target-top-width", "0.6",
               "--realizations", "60", "--iterations", "1", "--backend", "cpu", "--json",
               "--quiet")
    assert json.loads(text) == cal


def test_an_interrupted_sweep_resumes_from_python(tmp_path):
    kw = dict(preset="refraction", values=[50, 53, 56, 59, 62, 65, 68, 71], gravity="off",
              realizations=200, backend="cpu", threads=1)
    out = tmp_path / "sweep"
    # Once finished points are surely kept: the sweep's checkpoint
    # (.sweep.partial/sweep.json) exists. A count of realizations alone would
    # not say which point they belong to (the CPU solves the points of a
    # piece side by side), and the stage label is seen only at polls. Most
    # points are still to come then, so the signal reaches the sweep before
    # its last piece of work (a stop is heard between pieces; one that comes
    # during the last piece finds the sweep complete).
    state = tmp_path / ".sweep.partial" / "sweep.json"
    r = SignalOnFirstProgress(when=state.exists)
    with pytest.raises(KeyboardInterrupt) as e:
        shearzone.sweep(out=out, progress=r, **kw)
    assert r.sent is not None and "sweep points are done" in str(e.value)
    assert not (out / "sweep.json").exists()
    done = shearzone.resume(out, progress=False, threads=1)
    whole = shearzone.sweep(progress=False, **kw)
    for name in ("ratio", "top_center_cm", "top_width_cm", "friction_ratio"):
        assert done[name].values.tobytes() == whole[name].values.tobytes(), name


def test_an_interrupted_force_run_keeps_the_complete_result(tmp_path, whole):
    out = tmp_path / "job"
    shearzone.run(out=out, progress=False, **KW)
    before = (out / "counts.npy").read_bytes()
    r = SignalOnFirstProgress()
    with pytest.raises(KeyboardInterrupt) as e:
        shearzone.run(out=out, force=True, progress=r, **dict(KW, seed=5))
    # The complete result stays; the stopped run's state waits beside it.
    assert (out / "counts.npy").read_bytes() == before
    assert json.loads((out / "summary.json").read_text())["complete"] is True
    assert e.value.checkpoint is not None and Path(e.value.checkpoint).is_dir()
    assert e.value.realizations is not None and e.value.realizations < KW["realizations"]
    assert "kept in the checkpoint" in str(e.value)
    assert leftovers(tmp_path) == []
