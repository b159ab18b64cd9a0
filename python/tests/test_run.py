"""run(), load(): the command line's numbers, in memory or through a folder."""

from __future__ import annotations

import json
import os
import threading
import time

import numpy as np
import pytest

import shearzone

N, SEED = 200, 11


@pytest.fixture(scope="module")
def in_memory():
    return shearzone.run(preset="deflection", realizations=N, seed=SEED, backend="cpu", progress=False)


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    out = tmp_path_factory.mktemp("run") / "deflection"
    ds = shearzone.run(
        preset="deflection", realizations=N, seed=SEED, backend="cpu", progress=False, out=out
    )
    return out, ds


def test_in_memory_counts_are_the_folders_counts_byte_for_byte(in_memory, folder):
    out, ds = folder
    npy = np.load(out / "counts.npy")
    assert in_memory["counts"].dtype == np.uint64
    assert in_memory["counts"].values.tobytes() == npy.tobytes()
    assert ds["counts"].values.tobytes() == npy.tobytes()
    bc = np.load(out / "batch_counts.npy")
    assert in_memory["batch_counts"].values.tobytes() == bc.tobytes()
    # The moving side moved in every realization, the rest not always.
    assert npy.max() == N and 0 < npy.mean() < N


def test_counts_equal_the_programs_for_the_same_seed(in_memory, cli, tmp_path):
    out = tmp_path / "cli"
    cli("run", "--preset", "deflection", "--realizations", str(N), "--seed", str(SEED),
        "--backend", "cpu", "--quiet", "--out", str(out))
    assert np.load(out / "counts.npy").tobytes() == in_memory["counts"].values.tobytes()
    # A different seed gives different counts: the comparison can fail.
    other = shearzone.run(preset="deflection", realizations=N, seed=SEED + 1, backend="cpu", progress=False)
    assert other["counts"].values.tobytes() != in_memory["counts"].values.tobytes()


def test_load_of_a_folder_holds_the_in_memory_numbers(in_memory, folder):
    out, _ = folder
    ds = shearzone.load(out)
    assert set(ds.data_vars) == set(in_memory.data_vars)
    for name in in_memory.data_vars:
        np.testing.assert_array_equal(ds[name].values, in_memory[name].values, err_msg=name)
    s = json.loads((out / "summary.json").read_text())
    mem = in_memory.shearzone.summary
    for key in ("top_center_cm", "top_width_cm", "crossing", "realizations", "seed", "snell"):
        assert mem[key] == s[key], key
    np.testing.assert_array_equal(ds["strain"].values, np.load(out / "strain.npy"))


def test_run_without_out_writes_nothing(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    shearzone.run(preset="homogeneous", realizations=20, backend="cpu", progress=False)
    assert list(tmp_path.iterdir()) == []


def test_gpu_backend_gives_the_same_counts(in_memory, require_gpu):
    # Like the Rust GPU tests: an empty adapter filter also takes a software
    # adapter (lavapipe in CI), which `backend="gpu"` alone passes over.
    adapter = os.environ.get("SHEARZONE_ADAPTER", "")
    try:
        ds = shearzone.run(
            preset="deflection", realizations=N, seed=SEED, backend="gpu", adapter=adapter,
            progress=False,
        )
    except shearzone.ShearzoneError as e:
        if require_gpu:
            raise
        pytest.skip(f"no GPU adapter: {e}")
    assert ds.attrs["backend"] == "gpu"
    assert ds["counts"].values.tobytes() == in_memory["counts"].values.tobytes()


def test_scenario_as_text_path_and_dict_give_the_same_run(tmp_path):
    tomllib = pytest.importorskip("tomllib")  # Python >= 3.11

    text = shearzone.preset_text("homogeneous")
    path = tmp_path / "h.toml"
    path.write_text(text)
    kw = dict(realizations=40, seed=3, backend="cpu", progress=False)
    a = shearzone.run(text, **kw)
    for other in (path, str(path), tomllib.loads(text)):
        assert shearzone.run(other, **kw)["counts"].values.tobytes() == a["counts"].values.tobytes()


def test_overrides_as_dict_and_as_strings():
    kw = dict(preset="refraction", realizations=40, seed=2, backend="cpu", progress=False)
    a = shearzone.run(overrides={"noise.delta": 0.3, "layout.regions.0.phi_deg": 60}, **kw)
    b = shearzone.run(overrides=["noise.delta=0.3", "layout.regions.0.phi_deg=60"], **kw)
    base = shearzone.run(**kw)
    assert a["counts"].values.tobytes() == b["counts"].values.tobytes()
    assert a["counts"].values.tobytes() != base["counts"].values.tobytes()
    assert "delta = 0.3" in a.attrs["scenario_toml"]


def test_progress_reports_every_realization_and_notices():
    class Recorder:
        def __init__(self):
            self.updates, self.notices, self.closed = [], [], 0

        def update(self, done, total, stage):
            self.updates.append((done, total))

        def notice(self, level, message):
            self.notices.append((level, message))

        def close(self):
            self.closed += 1

    r = Recorder()
    shearzone.run(preset="homogeneous", realizations=300, backend="auto", progress=r)
    dones = [d for d, _ in r.updates]
    assert dones == sorted(dones) and dones[-1] == 300
    assert {t for _, t in r.updates} == {300}
    assert any(level == "info" and "backend auto" in m for level, m in r.notices)
    assert r.closed == 1


def test_the_gil_is_released_while_computing():
    # Another Python thread keeps running while the engine computes.
    ticks = []
    done = threading.Event()

    def ticker():
        while not done.is_set():
            ticks.append(time.monotonic())
            time.sleep(0.01)

    t = threading.Thread(target=ticker)
    t.start()
    t0 = time.monotonic()
    try:
        shearzone.run(preset="refraction", realizations=1500, backend="cpu", threads=1, progress=False)
    finally:
        done.set()
        t.join()
    took = time.monotonic() - t0
    # Holding the GIL, the engine would stop the ticker for the whole run.
    assert took > 1.0, "the run is too short to show anything"
    gaps = np.diff(ticks)
    assert len(ticks) > 5 * took and gaps.max() < 0.5, (took, len(ticks), gaps.max())


def test_default_progress_without_tqdm_is_a_line_on_stderr(capsys, caplog):
    try:
        import tqdm  # noqa: F401

        pytest.skip("tqdm is installed: progress=True draws its bar")
    except ImportError:
        pass
    with caplog.at_level("INFO", logger="shearzone"):
        shearzone.run(preset="homogeneous", realizations=50, backend="auto")
    err = capsys.readouterr().err
    # The backend chosen is information (logging), the line is progress.
    assert "backend auto: using" not in err
    assert any("backend auto: using" in r.getMessage() for r in caplog.records)
    assert err.count("progress: 50/50 realizations (100 %)") == 1
