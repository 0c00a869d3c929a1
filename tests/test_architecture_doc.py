"""docs/architecture.md matches the code: its layers table lists every module of each layer
(and no other), and every repository path it names exists."""

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "architecture.md"


def _layer_rows() -> dict[str, set[str]]:
    """layer -> the modules its row of the layers table names."""
    rows = {}
    for line in DOC.read_text().splitlines():
        cells = [c.strip() for c in line.split("|")[1:-1]]
        if len(cells) == 3 and cells[0] not in ("Layer", "---") and not cells[0].startswith("-"):
            rows[cells[0].strip("`")] = set(re.findall(r"`([a-z_]+)`", cells[1]))
    return rows


def _modules(layer: str) -> set[str]:
    if layer == "base":
        return {p.stem for p in (REPO / "btmg_oc").glob("*.py")} - {"__init__", "cli", "__main__"}
    if layer == "cli":
        return {"cli"}
    return {p.stem for p in (REPO / "btmg_oc" / layer).glob("*.py")} - {"__init__"}


def test_the_layers_table_lists_every_module():
    rows = _layer_rows()
    assert set(rows) == {"base", "robot", "bt", "mg", "sim", "tasks", "learn", "perf", "study", "cli"}, sorted(rows)
    for layer, named in rows.items():
        actual = _modules(layer)
        assert named == actual, (
            f"layer {layer}: missing {sorted(actual - named)}, not a module {sorted(named - actual)}"
        )


def test_every_path_the_page_names_exists():
    text = DOC.read_text()
    paths = set(re.findall(r"`((?:btmg_oc|docs|tests|benchmarks|problems|robots|notebooks|studies)/[^`<> ]*)`", text))
    missing = sorted(p for p in paths if not (REPO / p.rstrip("/")).exists())
    assert paths and not missing, f"docs/architecture.md names paths that do not exist: {missing}"
