"""The tutorials (python/tutorials/*.ipynb, stored without outputs) run end
to end in a Jupyter kernel, as a newcomer would open them, with no error and
nothing on stderr but progress lines: a warning they do not expect fails."""

from __future__ import annotations

import re
from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

TUTORIALS = sorted((Path(__file__).resolve().parents[1] / "tutorials").glob("*.ipynb"))

# The progress display is the one thing a library call may print.
PROGRESS = re.compile(r"^(progress: .*|.*\d+(\.\d+)?[kM]?/\d+(\.\d+)?[kM]? \[.*\]|\s*)$")


def test_there_are_four_tutorials():
    assert [p.name[:3] for p in TUTORIALS] == ["01-", "02-", "03-", "04-"]


@pytest.mark.parametrize("path", TUTORIALS, ids=lambda p: p.stem)
def test_a_tutorial_runs_clean(path, tmp_path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type == "code":
            assert not cell.get("outputs") and cell.get("execution_count") is None, (
                f"{path.name} is stored with outputs"
            )
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()
    stray = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            if out.output_type == "stream" and out.name == "stderr":
                text = out.text.replace("\r", "\n")
                stray += [line for line in text.split("\n") if not PROGRESS.match(line)]
            assert out.output_type != "error", out
    assert stray == [], f"{path.name} printed to stderr: {stray}"
