"""Meshcat recordings: the size of the page btmg-oc writes against the page Drake writes for
the same recording, and the time headless Chromium takes to open ours and draw it.

Three recordings of the reference θ at the nominal variation: obstacle and push on the iiwa,
obstacle on the Panda (COLLADA meshes). Budget: a Panda recording under 5 MB, opened in
under 20 s. The open time uses the test suite's headless-Chromium helper (`tests/browser.py`)
and is left out where no Chromium is installed.
"""

from __future__ import annotations

import importlib.util
import tempfile
import time
from pathlib import Path

from benchmarks.harness import Figure, samples_figure

CASES = (("obstacle", None), ("push", None), ("obstacle", "panda"))
SIZE_BUDGET_MB, OPEN_BUDGET_S = 5.0, 20.0


def _browser():
    path = Path(__file__).resolve().parents[1] / "tests" / "browser.py"
    spec = importlib.util.spec_from_file_location("btmg_benchmark_browser", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _visual_runner(task):
    """The recording runner `task.evaluate` used for the reference θ at the nominal variation
    (the task's cache): its Meshcat still holds that recording."""
    from btmg_oc.tasks.contract import scene_of

    v, theta = task.check_variation(task.nominal_variation), task.check_theta(task.reference_theta)
    _, nominal = task.shift_named(None)
    scene = nominal.apply_scene(task.check_scene_robot(scene_of(task, v, nominal, theta)))
    return task.evaluator.runner(scene, nominal.apply_config(task.sim_config), visual=True)


def figures(quick: bool = False) -> list[Figure]:
    from btmg_oc.tasks import get_task

    browser = _browser()
    chromium = browser.find_chromium()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, robot in CASES:
            spec = name if robot is None else f"{name}@{robot}"
            task = get_task(spec)
            page = Path(tmp) / f"{spec}.html"
            task.evaluate(task.reference_theta, task.nominal_variation, seed=0, record=page)
            drake_page = Path(tmp) / f"{spec}-drake.html"
            drake_page.write_text(_visual_runner(task).meshcat.StaticHtml())
            drake_mb, ours_mb = drake_page.stat().st_size / 1e6, page.stat().st_size / 1e6
            note = f"budget {SIZE_BUDGET_MB:g} MB" if robot == "panda" else ""
            rows += [
                Figure("recording", f"{spec}: page as Drake writes it", drake_mb, drake_mb, drake_mb, "MB", 1),
                Figure("recording", f"{spec}: page btmg-oc writes", ours_mb, ours_mb, ours_mb, "MB", 1, note),
            ]
            if chromium is None:
                continue
            times: dict[str, list[float]] = {"Drake's page": [], "btmg-oc's page": []}
            for k in range(1 if quick else 3):  # the two pages alternately: the same load on both
                for label, html in (("Drake's page", drake_page), ("btmg-oc's page", page)):
                    t0 = time.perf_counter()
                    browser.screenshot(
                        html, Path(tmp) / "shot.png", chromium=chromium, profile=Path(tmp) / f"p{k}{label}"
                    )
                    times[label].append(time.perf_counter() - t0)
            for label, samples in times.items():
                note = "fresh browser and profile; software WebGL" + (
                    f"; budget {OPEN_BUDGET_S:g} s" if "btmg" in label else ""
                )
                rows.append(
                    samples_figure(
                        "recording", f"{spec}: {label} opened and drawn in headless Chromium", samples, "s", note
                    )
                )
    return rows
