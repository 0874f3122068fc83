"""examples/notebooks/quick_capsule.ipynb executes (shortened to 0.5 t*) and shows its plots."""

import os

import nbformat
from nbclient import NotebookClient

from conftest import ROOT

NOTEBOOK = os.path.join(ROOT, "examples", "notebooks", "quick_capsule.ipynb")


def test_notebook_executes(tmp_path, monkeypatch):
    monkeypatch.setenv("CAPSFLOW_NOTEBOOK_DURATION", "0.5")
    monkeypatch.setenv("CAPSFLOW_NOTEBOOK_OUT", str(tmp_path / "nb"))
    nb = nbformat.read(NOTEBOOK, as_version=4)
    client = NotebookClient(
        nb,
        timeout=600,
        kernel_name="python3",
        resources={"metadata": {"path": os.path.dirname(NOTEBOOK)}},
    )
    client.execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # the fit, the membrane, the velocity profile
    assert os.path.exists(tmp_path / "nb" / "summary.json")
    text = "".join(o.get("text", "") for o in outputs)
    assert "step 120: t/t* = 0.200" in text
    # the run showed its progress (tqdm: a text bar, or a widget where ipywidgets is installed)
    cell = next(c for c in nb.cells if c.cell_type == "code" and "capsflow.run(" in c.source)
    shown = "".join(o.get("text", "") for o in cell.outputs) + repr([o.get("data") for o in cell.outputs])
    assert "300/300" in shown or "application/vnd.jupyter.widget-view+json" in shown
