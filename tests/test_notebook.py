"""docs/example.ipynb runs from top to bottom, and its tables show the paper's numbers."""

import re
from pathlib import Path

import numpy as np

import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

DOCS = Path(__file__).resolve().parents[1] / "docs"


@pytest.mark.slow
def test_the_example_notebook_runs_and_shows_tables():
    notebook = nbformat.read(DOCS / "example.ipynb", as_version=4)
    nbclient.NotebookClient(notebook, timeout=600, kernel_name="python3",
                            resources={"metadata": {"path": str(DOCS)}}).execute()
    outputs = [out for cell in notebook.cells if cell.cell_type == "code" for out in cell.outputs]
    assert not [out for out in outputs if out.output_type == "error"]
    html = [out.data["text/html"] for out in outputs if "data" in out and "text/html" in out.data]
    assert len(html) >= 5 and html[0].startswith("<table>")   # the comparison, a design, a modal table, ...
    # Table 3 of the paper (3 printed digits): -6.43e-02 +- 4.93e-01i, damping 1.29e-01,
    # frequency 4.97e-01, and the real pole -5.05e-01.
    modal = next(h for h in html if "modal table" in h)
    match = re.search(r"<td>(-[\d.]+) \+ ([\d.]+)i</td><td>([\d.]+)</td><td>([\d.]+)</td>", modal)
    assert match, modal
    assert [round(float(v), 3 - int(np.floor(np.log10(abs(float(v))))) - 1) for v in match.groups()] == \
        [-0.0643, 0.493, 0.129, 0.497]
    assert "<td>-0.505</td>" in modal
    assert any("image/png" in out.get("data", {}) for out in outputs)   # the pole map, inline
