"""Every notebook in notebooks/ runs top to bottom (small settings) without an error."""

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOKS = sorted((Path(__file__).resolve().parents[1] / "notebooks").glob("*.ipynb"))
# The two study notebooks take about 35 s each: `make test-slow` runs them. The default suite
# runs the small study itself in test_study.py.
SLOW = {"02_obstacle_study.ipynb", "03_push_study.ipynb"}


@pytest.mark.parametrize(
    "path",
    [pytest.param(p, marks=pytest.mark.slow) if p.name in SLOW else p for p in NOTEBOOKS],
    ids=[p.name for p in NOTEBOOKS],
)
def test_notebook_executes(path, tmp_path, monkeypatch):
    nb = nbformat.read(path, as_version=4)
    # Small settings for the studies; outputs go to a temporary folder, not the checkout.
    monkeypatch.setenv("BTMG_NOTEBOOK_SCALE", "small")
    client = NotebookClient(nb, timeout=600, kernel_name="python3", resources={"metadata": {"path": str(tmp_path)}})
    client.execute()
    outputs = [o for cell in nb.cells if cell.cell_type == "code" for o in cell.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    if path.name.startswith("01_"):
        kinds = {k for o in outputs for k in o.get("data", {})}
        assert "image/png" in kinds and "text/html" in kinds
        assert (tmp_path / "out" / "quickstart.html").stat().st_size > 100_000
    if path.name.startswith(("02_", "03_")):
        task = "obstacle" if path.name.startswith("02_") else "push"
        study = tmp_path / "out" / f"study-{task}-small"
        assert (study / "table1.md").is_file() and (study / f"{task}_boxplots.png").is_file()
        assert "image/png" in {k for o in outputs for k in o.get("data", {})}
    if path.name.startswith("04_"):
        kinds = {k for o in outputs for k in o.get("data", {})}
        assert "image/png" in kinds and "text/html" in kinds
        assert (tmp_path / "out" / "perf_query.html").stat().st_size > 100_000
    if path.name.startswith("05_"):  # the user's own task: written outside the package, learned, queried
        assert (tmp_path / "my_tasks" / "wall_hop" / "task.py").is_file()
        assert (tmp_path / "out" / "wall_hop.journal").is_file()
        text = "".join(o.get("text", "") for o in outputs)
        assert "perf: theta" in text and "simulated reward" in text and "<TreeNodesModel>" in text
