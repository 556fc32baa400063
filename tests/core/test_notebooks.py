"""Every notebook under notebooks/ executes top to bottom and checks what it shows.

- committed without outputs;
- no library code in a notebook: only imports and calls of the packages (no `def`, `class` or
  `lambda`, no shell escapes or magics);
- run in the suite with its small configuration (`HAPCTL_NOTEBOOK_SMALL=1`), every figure
  followed (in its own cell or a later one, before the next figure) by a cell that asserts its
  claim, so a regression fails the run;
- the figures of a run that passed are written to docs/figures/notebooks/ as
  `<notebook>-<n>.png`, n counting the notebook's figures from 1 (README, "Notebooks").
"""

from __future__ import annotations

import ast
import base64
import os
import time
from pathlib import Path
from typing import Any

import pytest

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
FIGURES = ROOT / "docs" / "figures" / "notebooks"
SMALL_ENV = {
    "HAPCTL_NOTEBOOK_SMALL": "1",
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    # the inline backend, whatever the test process uses (conftest sets Agg), so figures are outputs
    "MPLBACKEND": "module://matplotlib_inline.backend_inline",
}
CELL_TIMEOUT_S = 600
# notebooks that do not assert their figures yet: strict, so the mark must go when they do
PENDING: dict[str, str] = {}


def params() -> list[Any]:
    return [pytest.param(p, id=p.stem, marks=[pytest.mark.xfail(strict=True, reason=PENDING[p.stem])]
                         if p.stem in PENDING else []) for p in NOTEBOOKS]


def library_code(nb: Any) -> list[str]:
    """What in the notebook's code cells is more than imports and calls: one line per finding."""
    found = []
    for k, cell in enumerate(nb.cells):
        if cell.cell_type != "code":
            continue
        try:
            tree = ast.parse(cell.source)
        except SyntaxError as exc:
            found.append(f"cell {k}: not plain Python (a magic or shell escape?): {exc.msg}")
            continue
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef | ast.Lambda):
                name = getattr(node, "name", "lambda")
                found.append(f"cell {k}, line {node.lineno}: {type(node).__name__} {name} (put it in a package)")
    return found


def asserting_cells(nb: Any) -> set[int]:
    out = set()
    for k, cell in enumerate(nb.cells):
        if cell.cell_type == "code":
            try:
                tree = ast.parse(cell.source)
            except SyntaxError:
                continue
            if any(isinstance(n, ast.Assert) for n in ast.walk(tree)):
                out.add(k)
    return out


def figures_of(nb: Any) -> list[tuple[int, bytes]]:
    """(cell index, PNG bytes) of every figure in an executed notebook, in order."""
    out = []
    for k, cell in enumerate(nb.cells):
        for o in cell.get("outputs", []) if cell.cell_type == "code" else []:
            png = o.get("data", {}).get("image/png") if o.get("output_type") in ("display_data", "execute_result") else None
            if png:
                out.append((k, base64.b64decode(png)))
    return out


def unchecked_figures(nb: Any) -> list[int]:
    """Cells with a figure that no assert follows before the next figure (executed notebook)."""
    asserts = asserting_cells(nb)
    cells = sorted({k for k, _ in figures_of(nb)})
    bad = []
    for i, k in enumerate(cells):
        end = cells[i + 1] if i + 1 < len(cells) else len(nb.cells)
        if not any(k <= a < max(end, k + 1) for a in asserts):
            bad.append(k)
    return bad


def execute(nb: Any, cwd: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from nbclient import NotebookClient

    for key, value in SMALL_ENV.items():
        monkeypatch.setenv(key, value)
    client = NotebookClient(nb, timeout=CELL_TIMEOUT_S, kernel_name="python3",
                            resources={"metadata": {"path": str(cwd)}})
    client.execute()


def test_notebooks_are_committed_without_outputs() -> None:
    import nbformat

    dirty = []
    for path in NOTEBOOKS:
        nb = nbformat.read(path, as_version=4)
        if any(c.get("outputs") or c.get("execution_count") for c in nb.cells if c.cell_type == "code"):
            dirty.append(path.name)
    assert not dirty, f"clear the outputs of {dirty}"


@pytest.mark.parametrize("path", params())
def test_notebook_holds_no_library_code_and_asserts(path: Path) -> None:
    import nbformat

    nb = nbformat.read(path, as_version=4)
    found = library_code(nb)
    assert not found, f"{path.name}: " + "; ".join(found)
    assert asserting_cells(nb), f"{path.name}: no cell asserts what the notebook shows"


def test_the_checks_catch_library_code_and_unchecked_figures() -> None:
    import nbformat

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("import numpy as np\nx = np.arange(3)"),
                nbformat.v4.new_code_cell("def helper(a):\n    return a"),
                nbformat.v4.new_code_cell("f = lambda a: a"),
                nbformat.v4.new_code_cell("!ls")]
    found = library_code(nb)
    assert len(found) == 3 and "helper" in found[0] and "lambda" in found[1] and "magic" in found[2]
    png = base64.b64encode(b"\x89PNG fake").decode()
    fig = nbformat.v4.new_output("display_data", data={"image/png": png})
    a, b, c = (nbformat.v4.new_code_cell(s) for s in ("plot()", "assert True", "plot()"))
    a.outputs, c.outputs = [fig], [fig]
    nb.cells = [a, b, c]
    assert unchecked_figures(nb) == [2]  # the first is checked by the cell after it
    assert [k for k, _ in figures_of(nb)] == [0, 2]


@pytest.mark.slow
def test_a_failing_claim_fails_the_run(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import nbformat
    from nbclient.exceptions import CellExecutionError

    nb = nbformat.v4.new_notebook()
    nb.cells = [nbformat.v4.new_code_cell("import os\nassert os.environ['HAPCTL_NOTEBOOK_SMALL'] == '1'"),
                nbformat.v4.new_code_cell("assert 1 + 1 == 3, 'the claim'")]
    nb.metadata["kernelspec"] = {"display_name": "Python 3", "language": "python", "name": "python3"}
    with pytest.raises(CellExecutionError, match="the claim"):
        execute(nb, tmp_path, monkeypatch)


@pytest.mark.slow
@pytest.mark.parametrize("path", params())
def test_notebook_runs(path: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import nbformat

    nb = nbformat.read(path, as_version=4)
    t0 = time.monotonic()
    execute(nb, tmp_path, monkeypatch)
    wall = time.monotonic() - t0
    bad = unchecked_figures(nb)
    assert not bad, f"{path.name}: the figures of cells {bad} are followed by no assert of their claim"
    figures = figures_of(nb)
    FIGURES.mkdir(parents=True, exist_ok=True)
    for old in FIGURES.glob(f"{path.stem}-*.png"):
        old.unlink()
    for n, (_, png) in enumerate(figures, 1):
        (FIGURES / f"{path.stem}-{n}.png").write_bytes(png)
    print(f"{path.name}: {wall:.1f} s in the small configuration, {len(figures)} figures -> "
          f"{FIGURES.relative_to(ROOT)}")
    assert os.environ.get("HAPCTL_NOTEBOOK_SMALL") == "1"
