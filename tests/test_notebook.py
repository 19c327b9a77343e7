"""docs/notebooks: each .ipynb is its jupytext-paired .py, committed executed, and runs top to bottom
(nbclient) against a scratch ``april serve`` (:mod:`april_client.notebooks`), its plot cell an image."""

from __future__ import annotations

import json
import time
from pathlib import Path

import nbformat
import pytest

from april import stats
from april_client.notebooks import NOTEBOOKS, cells, execute, paired, scratch_server

SOURCES = sorted(NOTEBOOKS.glob("*.py"))
OMEGA = NOTEBOOKS / "compare_omega.py"


def images(nb: nbformat.NotebookNode) -> list[int]:
    """The indices of the code cells that output a PNG."""
    return [i for i, c in enumerate(nb.cells) if c.cell_type == "code"
            and any("image/png" in o.get("data", {}) for o in c.get("outputs", []))]  # fmt: skip


def text(cell: nbformat.NotebookNode) -> str:
    return "".join(o.get("text", "") for o in cell.get("outputs", []) if o.get("output_type") == "stream")


def test_there_is_a_notebook() -> None:
    assert OMEGA in SOURCES


@pytest.mark.parametrize("py", SOURCES, ids=[p.stem for p in SOURCES])
def test_the_ipynb_is_its_py(py: Path) -> None:
    """The pair holds the same cells (`python -m april_client.notebooks` rewrites the .ipynb)."""
    assert paired(py).exists(), f"{paired(py).name} missing: run python -m april_client.notebooks"
    assert cells(py) == cells(paired(py)), (
        f"{py.name} and its .ipynb differ: run python -m april_client.notebooks"
    )
    meta = json.loads(paired(py).read_text())["metadata"]
    assert meta["jupytext"]["formats"] == "ipynb,py:percent"


@pytest.mark.parametrize("py", SOURCES, ids=[p.stem for p in SOURCES])
def test_committed_executed(py: Path) -> None:
    """Every code cell of the committed notebook ran, in order, none raised, and a plot was drawn."""
    nb = nbformat.read(paired(py), as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert [c.execution_count for c in code] == list(range(1, len(code) + 1))
    assert not [o for c in code for o in c.outputs if o.output_type == "error"]
    assert images(nb)


# four smoke runs, two at a time: the committed execution took 8 min on this 2-core machine at load 20
@pytest.mark.timeout(900)
def test_the_notebook_runs_against_a_scratch_server(tmp_path: Path) -> None:
    t = time.perf_counter()
    with scratch_server(tmp_path) as url:
        nb = execute(OMEGA, url, timeout_s=600)
    took = time.perf_counter() - t
    plots = images(nb)
    assert plots and "plt.show()" in nb.cells[plots[0]].source  # the plot cell made the image
    verdict = text(nb.cells[-1])
    assert "ω = 1 < ω = 0.5" in verdict and any(v in verdict for v in stats.VERDICTS), verdict
    waited = next(c for c in nb.cells if "client.wait(" in c.source)
    assert "4/4 ended (4 succeeded)" in "".join(o.get("text", "") for o in waited.outputs), waited.outputs
    print(f"notebook executed in {took:.0f} s")
