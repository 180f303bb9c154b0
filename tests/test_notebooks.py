"""Execute every notebook headlessly against a small published build.

Each ``notebooks/NN_*.py`` (jupytext percent format) is converted to a notebook, the
papermill-style parameters (``dataset_dir``, ``figures_dir``) are injected in a cell after
the one tagged ``parameters``, and the notebook is run by nbclient with the ``python3``
kernel.  A cell error fails the test; every figure the notebook saves must be a
non-empty PNG.  The paired ``.ipynb`` files must hold the same code and no outputs.
"""

from __future__ import annotations

import sys
from pathlib import Path

import jupytext
import matplotlib.image as mpimg
import nbformat
import pytest
from nbclient import NotebookClient

sys.path.insert(0, str(Path(__file__).resolve().parent))
from report_fixture import make_small_dataset  # noqa: E402

#: one worker runs the module: its module-scoped build is made once (under
#: ``--dist loadgroup`` a module split over both workers built it twice)
pytestmark = pytest.mark.xdist_group("notebooks")

NOTEBOOKS = Path(__file__).resolve().parents[1] / "notebooks"

#: the figures each notebook must save into figures_dir
EXPECTED = {
    "01_scenario": ["scenario_map", "areas", "zones", "vehicles"],
    "02_uav_activity": ["spent_time", "missions"],
    "03_coverage": ["total_throughput", "area_throughput_baseline", "area_throughput_stay",
                    "throughput_change_optimized", "throughput_change_stay", "jain_index", "per_vehicle_avg",
                    "mubar_profile", "min_mubar_per_step"],
}


@pytest.fixture(scope="module")
def small_build(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return make_small_dataset(tmp_path_factory.mktemp("nb") / "out")


def inject_parameters(nb: nbformat.NotebookNode, **params: object) -> nbformat.NotebookNode:
    """Insert a cell setting ``params`` right after the cell tagged ``parameters`` (papermill's way)."""
    idx = [i for i, c in enumerate(nb.cells) if "parameters" in c.get("metadata", {}).get("tags", [])]
    assert len(idx) == 1, "exactly one cell must be tagged 'parameters'"
    src = "\n".join(f"{k} = {v!r}" for k, v in params.items())
    cell = nbformat.v4.new_code_cell(src, metadata={"tags": ["injected-parameters"]})
    nb.cells.insert(idx[0] + 1, cell)
    return nb


def test_every_notebook_is_listed() -> None:
    assert sorted(p.stem for p in NOTEBOOKS.glob("[0-9][0-9]_*.py")) == sorted(EXPECTED)


@pytest.mark.parametrize("stem", sorted(EXPECTED))
def test_paired_ipynb_has_same_code_and_no_outputs(stem: str) -> None:
    py = jupytext.read(NOTEBOOKS / f"{stem}.py")
    ipynb = nbformat.read(NOTEBOOKS / f"{stem}.ipynb", as_version=4)
    assert [c.source for c in ipynb.cells] == [c.source for c in py.cells], "re-run jupytext --sync"
    for c in ipynb.cells:
        if c.cell_type == "code":
            assert c.outputs == [] and c.execution_count is None


@pytest.mark.parametrize("stem", sorted(EXPECTED))
def test_notebook_runs_and_saves_figures(stem: str, small_build: Path, tmp_path: Path) -> None:
    nb = jupytext.read(NOTEBOOKS / f"{stem}.py")
    figures = tmp_path / "figures"
    inject_parameters(nb, dataset_dir=str(small_build), figures_dir=str(figures))
    client = NotebookClient(nb, kernel_name="python3", timeout=120,
                            resources={"metadata": {"path": str(tmp_path)}})
    client.execute()  # raises CellExecutionError on the first failing cell
    errors = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs if o.output_type == "error"]
    assert errors == []
    for name in EXPECTED[stem]:
        png = figures / f"{name}.png"
        assert png.is_file() and png.stat().st_size > 1000, png
        img = mpimg.imread(png)
        assert img.ndim == 3 and img.shape[0] > 100 and img.shape[1] > 100
        assert img[..., :3].std() > 0.01  # not a blank canvas
    # the figures are displayed inline too
    pngs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs
            if "image/png" in o.get("data", {})]
    assert len(pngs) >= len(EXPECTED[stem])
    # the notebook read the injected build, not its default
    text = "".join(o.get("text", "") for c in nb.cells if c.cell_type == "code" for o in c.outputs)
    assert "tiny-grid" in text
