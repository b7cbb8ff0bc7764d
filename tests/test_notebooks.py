"""The notebooks run top to bottom (smoke size) and write their key figure.

Each notebook is a jupytext percent script (`notebooks/NN_name.py`). With the
notebooks extra installed (`pip install -e ".[notebooks]"`, part of `[dev]`
and so of CI) it is converted to a notebook and executed in a Jupyter kernel
by nbclient; without it, the same script runs as plain Python.
"""

import importlib.util
import os
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOK_DIR = Path(__file__).resolve().parent.parent / "notebooks"
NOTEBOOKS = sorted(NOTEBOOK_DIR.glob("[0-9][0-9]_*.py"))
HAVE_NBCLIENT = all(
    importlib.util.find_spec(m) is not None for m in ("jupytext", "nbclient", "ipykernel")
)


def test_notebooks_are_there():
    names = [p.stem for p in NOTEBOOKS]
    wants = [
        "01_quick_start",
        "02_topologies",
        "03_sweeps",
        "04_energy_ledger",
        "05_design",
    ]
    assert names == wants
    for path in NOTEBOOKS:  # percent scripts: cells, and no outputs to commit
        text = path.read_text()
        assert "# %%" in text and "import pidjax" in text


def _execute(path: Path, env: dict) -> str:
    """Run one notebook; returns its outputs' text (and HTML) joined."""
    if not HAVE_NBCLIENT:
        r = subprocess.run(
            [sys.executable, path.name], cwd=path.parent, env=env, capture_output=True,
            text=True, timeout=600,
        )  # fmt: skip
        assert r.returncode == 0, r.stderr[-3000:]
        return r.stdout
    import jupytext
    from nbclient import NotebookClient

    nb = jupytext.read(path)
    old = dict(os.environ)
    os.environ.update(env)  # the kernel inherits this process's environment
    try:
        NotebookClient(
            nb, timeout=600, kernel_name="python3",
            resources={"metadata": {"path": str(path.parent)}},
        ).execute()  # fmt: skip
    finally:
        os.environ.clear()
        os.environ.update(old)
    parts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            parts.append(out.get("text", ""))
            data = out.get("data", {})
            parts += [data.get("text/plain", ""), data.get("text/html", "")]
    return "\n".join(parts)


# Every notebook is slow (12-16 s each at smoke size, 2 cores): the default
# run stays under 5 minutes, and `.ci/run` runs them all in a second pass
# after README's test command.
DEFAULT_NOTEBOOKS = ()


@pytest.mark.parametrize(
    "path",
    [
        p if p.stem in DEFAULT_NOTEBOOKS else pytest.param(p, marks=pytest.mark.slow)
        for p in NOTEBOOKS
    ],
    ids=lambda p: p.stem,
)
def test_notebook_runs(path, tmp_path):
    env = {**os.environ, "PIDJAX_SMOKE": "1", "PIDJAX_FIG_DIR": str(tmp_path)}
    text = _execute(path, env)
    figure = tmp_path / f"nb_{path.stem}.png"
    assert figure.stat().st_size > 10_000  # the key figure was drawn and written
    if path.stem == "02_topologies" and HAVE_NBCLIENT:
        assert "data:image/gif;base64," in text  # the animation shows inline
    if path.stem == "01_quick_start":
        assert "failed ensemble members: 0" in text
    if path.stem == "05_design":
        assert "failed simulations: 0" in text
