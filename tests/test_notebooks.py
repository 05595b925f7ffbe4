"""The notebooks run top to bottom (nbclient, a real kernel) on their tiny default setting."""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import pytest

nbformat = pytest.importorskip("nbformat", reason="pip install -e '.[dev]' (nbclient, nbformat, ipykernel)")
nbclient = pytest.importorskip("nbclient", reason="pip install -e '.[dev]' (nbclient, nbformat, ipykernel)")

REPO = Path(__file__).resolve().parents[1]
WALKTHROUGH_BUDGET_S = 600
"""A kernel that runs longer is stopped (it takes about 2 minutes on an idle 2-core machine)."""


def _outputs(nb) -> str:
    texts = []
    for cell in nb.cells:
        for out in cell.get("outputs", []):
            texts.append(out.get("text", ""))
            texts.extend(str(v) for k, v in out.get("data", {}).items() if k.startswith("text/"))
    return "\n".join(texts)


@pytest.mark.slow
def test_walkthrough_runs_top_to_bottom(tmp_path, monkeypatch):
    nb = nbformat.read(REPO / "notebooks" / "walkthrough.ipynb", as_version=4)
    monkeypatch.setenv("MVFM_NOTEBOOK_DIR", str(tmp_path))  # the kernel inherits this process's environment
    monkeypatch.setenv("MVFM_NOTEBOOK_DEMO_DIR", "")  # the tiny models, even where outputs/demo holds a demo
    monkeypatch.setenv("MPLBACKEND", "module://matplotlib_inline.backend_inline")
    started = time.perf_counter()
    nbclient.NotebookClient(nb, timeout=WALKTHROUGH_BUDGET_S, kernel_name="python3",
                            resources={"metadata": {"path": str(REPO)}}).execute()
    print(f"walkthrough.ipynb ran in {time.perf_counter() - started:.0f} s")
    text = _outputs(nb)
    images = sum(1 for c in nb.cells for o in c.get("outputs", []) if "image/png" in o.get("data", {}))
    assert images >= 4, "the room, the head predictions, Fig. 4 and Fig. 5 are shown"
    for name in ("fig4_trajectories.png", "fig5_frames.png", "index.html", "mlflow.db"):
        assert (tmp_path / name).is_file(), name
    assert "| oracle | 1 | 100.0 ± 0.0 | 100.0 ± 0.0 |" in text  # Table I, read back from MLflow
    assert "| mvfm[det+seg+dep]@2 | 1 |" in text and "| random | 1 |" in text  # the policy is named by load_agent
    assert os.path.getsize(tmp_path / "fig4_trajectories.png") > 10_000


MACHINE_PATH = re.compile(r"(?<![\w.])/(?:work|tmp|home|root|Users)/[^\s\"'\\]*")
"""An absolute path of the machine that ran a notebook (its checkout, a temporary folder, a home)."""


@pytest.mark.parametrize("notebook", sorted(p.name for p in (REPO / "notebooks").glob("*.ipynb")))
def test_stored_outputs_carry_no_absolute_path_of_the_machine_that_ran_them(notebook):
    nb = json.loads((REPO / "notebooks" / notebook).read_text(encoding="utf-8"))
    found = []
    for i, cell in enumerate(nb["cells"]):
        for out in cell.get("outputs", []):
            texts = [out.get("text", "")] + [v for k, v in out.get("data", {}).items() if k.startswith("text/")]
            for text in texts:
                found += [(i, m) for m in MACHINE_PATH.findall("".join(text) if isinstance(text, list) else text)]
    assert not found, (f"{notebook} stores absolute paths of the machine that ran it (cell, path): {found[:3]}; run it "
                       "with a WORK_DIR relative to the repository, or write the paths relative to it")


def test_the_path_scan_finds_machine_paths_and_not_relative_ones():
    assert MACHINE_PATH.findall("wrote /work/wt13r/outputs/x.pt and outputs/walkthrough/y.pt") == [
        "/work/wt13r/outputs/x.pt"]
    assert MACHINE_PATH.findall('"/tmp/pytest-1/a.json", sqlite:////home/u/m.db') == ["/tmp/pytest-1/a.json",
                                                                                     "/home/u/m.db"]
