"""The notebooks in notebooks/: saved with their outputs, public API only, and they run top to bottom
(nbclient, at a small scale, without being saved). `jaxcuts bench notebooks` regenerates the saved
outputs."""

import ast
import os
import re
from pathlib import Path

import nbformat
import pytest

ROOT = Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
SCALE = os.environ.get("JAXCUTS_NOTEBOOK_SCALE", "0.05")
MAX_TOTAL_BYTES = 4 << 20  # "a few MB at most in all"
PRIVATE = re.compile(r"\b(?:jaxcuts|jc)\._[a-z]")  # jaxcuts._tune, jc._shading (not jc.__version__)


def test_there_are_notebooks():
    names = {p.name for p in NOTEBOOKS}
    assert len(names) >= 4
    assert {"01_quickstart.ipynb", "02_table2.ipynb", "03_tuning.ipynb", "04_gradients.ipynb"} <= names


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_saved_with_outputs(path):
    nb = nbformat.read(path, as_version=4)
    code = [c for c in nb.cells if c.cell_type == "code"]
    counts = [c.execution_count for c in code]
    assert all(n is not None for n in counts), f"{path.name}: cells never run (jaxcuts bench notebooks)"
    assert counts == sorted(counts), f"{path.name}: cells run out of order"
    errors = [o for c in code for o in c.outputs if o.get("output_type") == "error"]
    assert not errors, f"{path.name}: saved with an error"
    images = [o for c in code for o in c.outputs if "image/png" in o.get("data", {})]
    if any("plt.show()" in c.source for c in code):
        assert images, f"{path.name}: plots but no saved image"


def test_saved_outputs_are_small():
    total = sum(p.stat().st_size for p in NOTEBOOKS)
    assert total <= MAX_TOTAL_BYTES, f"notebooks take {total / 2**20:.1f} MB"


def _imports(source: str):
    """(module, names) of every import statement of a cell (IPython magics skipped)."""
    lines = [ln for ln in source.splitlines() if not ln.lstrip().startswith(("%", "!"))]
    for node in ast.walk(ast.parse("\n".join(lines))):
        if isinstance(node, ast.Import):
            for a in node.names:
                yield a.name, []
        elif isinstance(node, ast.ImportFrom):
            yield node.module or "", [a.name for a in node.names]


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebooks_use_only_the_public_api(path):
    nb = nbformat.read(path, as_version=4)
    for cell in nb.cells:
        if cell.cell_type != "code":
            continue
        assert "importlib" not in cell.source and "__import__" not in cell.source, path.name
        assert not PRIVATE.search(cell.source), f"{path.name}: {PRIVATE.search(cell.source).group()}"
        for module, names in _imports(cell.source):
            if module.split(".")[0] == "jaxcuts":
                assert module == "jaxcuts" and not names, f"{path.name}: import of {module} {names}"


def test_the_public_api_check_catches_a_private_import():
    bad = "import jaxcuts as jc\nfrom jaxcuts import _shading\n"
    assert ("jaxcuts", ["_shading"]) in list(_imports(bad))
    assert PRIVATE.search("f = jc._shading.ensure_cuts") and PRIVATE.search("import jaxcuts._tune")
    assert not PRIVATE.search("print(jc.__version__, jc.tune)")


@pytest.mark.parametrize("path", NOTEBOOKS, ids=lambda p: p.stem)
def test_notebook_runs(path, monkeypatch):
    from nbclient import NotebookClient

    monkeypatch.setenv("JAXCUTS_NOTEBOOK_SCALE", SCALE)
    monkeypatch.setenv("JAX_PLATFORMS", "cpu")
    monkeypatch.setenv("MPLBACKEND", "Agg")
    nb = nbformat.read(path, as_version=4)
    client = NotebookClient(nb, timeout=300, kernel_name="python3",
                            resources={"metadata": {"path": str(path.parent)}})
    client.execute()
