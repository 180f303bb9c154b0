"""Execute the notebooks headlessly on a published build and save their figures.

    .venv/bin/python scripts/run_notebooks.py out/default docs/figures/default

Each ``notebooks/NN_*.py`` (jupytext) gets ``dataset_dir`` and ``figures_dir`` injected
after its ``parameters`` cell (papermill's way) and runs under nbclient; the figures land
in FIGURES_DIR. The notebooks are not written back (they stay committed without outputs).
"""

from __future__ import annotations

import sys
from pathlib import Path

import jupytext
import nbformat
from nbclient import NotebookClient

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"


def run(dataset: Path, figures: Path) -> list[Path]:
    figures.mkdir(parents=True, exist_ok=True)
    done = []
    for path in sorted(NOTEBOOKS.glob("[0-9][0-9]_*.py")):
        nb = jupytext.read(path)
        idx = [i for i, c in enumerate(nb.cells) if "parameters" in c.get("metadata", {}).get("tags", [])][0]
        src = f"dataset_dir = {str(dataset.resolve())!r}\nfigures_dir = {str(figures.resolve())!r}"
        nb.cells.insert(idx + 1, nbformat.v4.new_code_cell(src, metadata={"tags": ["injected-parameters"]}))
        where = {"metadata": {"path": str(NOTEBOOKS)}}
        client = NotebookClient(nb, timeout=600, kernel_name="python3", resources=where)
        client.execute()
        done.append(path)
        print(f"executed {path.name} -> {figures}")
    return done


if __name__ == "__main__":
    if len(sys.argv) != 3:
        sys.exit(__doc__)
    run(Path(sys.argv[1]), Path(sys.argv[2]))
