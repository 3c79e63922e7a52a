"""The inspection notebook runs top to bottom against a checkpoint of a fast run."""

from __future__ import annotations

from pathlib import Path

import nbformat
from nbclient import NotebookClient

from tests.conftest import ROOT


def test_inspect_checkpoint_notebook(trained_run, monkeypatch):
    ckpt = Path(trained_run[0].paths.output_dir) / "checkpoints" / "last.ckpt"
    monkeypatch.setenv("UNITED_CKPT", str(ckpt))
    nb = nbformat.read(ROOT / "notebooks" / "inspect_checkpoint.ipynb", as_version=4)
    nb.cells.append(
        nbformat.v4.new_code_cell(  # probes the figures the cells left behind
            'print("camera titles:", [a.get_title() for a in axes.flat[:V]])\n'
            'print("BEV +y on the left:", all(a.get_xlim()[0] > a.get_xlim()[1] for a in (ax_p, ax_g, ax)))'
        )
    )
    NotebookClient(nb, timeout=300, kernel_name="python3", resources={"metadata": {"path": str(ROOT)}}).execute()
    outputs = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", []))
    assert "paradigm: unitd" in outputs and "refreshed" in outputs
    assert "'CAM_FRONT'" in outputs and "BEV +y on the left: True" in outputs  # cameras by name, BEV not mirrored
    images = [o for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {})]
    assert len(images) >= 3, "camera grid, BEV and denoising-step figures must render"
