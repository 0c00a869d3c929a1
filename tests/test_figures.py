"""A report's figures are the same bytes for the same content, so that rewriting a committed
report (`btmg-oc study ... --report-only`) changes only the figures whose data changed."""

from __future__ import annotations

import time

from matplotlib.figure import Figure

from btmg_oc.files import save_figure


def _plot(values) -> Figure:
    fig = Figure(figsize=(3, 2))
    ax = fig.add_subplot()
    ax.boxplot([values, [v * 2 for v in values]], tick_labels=["a", "b"])
    return fig


def test_the_same_figure_is_the_same_bytes(tmp_path):
    for name in ("one", "two", "three"):
        (tmp_path / name).mkdir()
    first = save_figure(_plot([1.0, 2.0, 3.0]), tmp_path / "one" / "plot")
    time.sleep(1.1)  # a date in the file would differ now
    second = save_figure(_plot([1.0, 2.0, 3.0]), tmp_path / "two" / "plot")
    assert [p.suffix for p in first] == [".png", ".svg"]
    for a, b in zip(first, second):
        assert a.read_bytes() == b.read_bytes(), a.suffix
    other = save_figure(_plot([1.0, 2.0, 4.0]), tmp_path / "three" / "plot")
    assert other[1].read_bytes() != first[1].read_bytes()  # different data, different file
