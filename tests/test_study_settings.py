"""A study's variations and settings: test variations disjoint across repetitions and from
every training set, and the partial shifts of "reality" as study settings (a real study)."""

from __future__ import annotations

import dataclasses
import json
import re
from pathlib import Path

import numpy as np
import pytest

from btmg_oc.errors import BtmgError
from btmg_oc.seeds import derived_seed
from btmg_oc.study.config import StudyConfig, config_from_dict, load_config
from btmg_oc.study.protocol import episode_salt, plan_repetition, run_study, study_variations
from btmg_oc.study.report import setting_label
from btmg_oc.tasks import get_task

PAPER = Path(__file__).resolve().parents[1] / "studies" / "paper.toml"


@pytest.mark.parametrize("name", ["obstacle", "push"])
def test_paper_study_test_variations_are_disjoint(name):
    """5 repetitions x 20 training x 20 test variations: no test variation within 2 % of the
    unit box's diagonal of another test variation (of any repetition) or of any repetition's
    training variation; the training variations are those of `btmg-oc learn --seed s_k`."""
    config = load_config(PAPER)
    assert (config.repetitions, config.n_train, config.n_test) == (5, 20, 20)
    task = get_task(name)
    sets = study_variations(config, task)
    span = task.variation_space.upper - task.variation_space.lower
    limit = 0.02 * np.sqrt(task.variation_space.dim)
    train = np.vstack([t for t, _ in sets])
    test = np.vstack([v for _, v in sets])
    assert train.shape == test.shape == (100, task.variation_space.dim)
    between = np.linalg.norm((test[:, None] - test[None]) / span, axis=-1)
    np.fill_diagonal(between, np.inf)
    assert between.min() > limit
    assert np.linalg.norm((test[:, None] - train[None]) / span, axis=-1).min() > limit
    for k, (t, v) in enumerate(sets):
        np.testing.assert_array_equal(t, task.sample_variations(20, "lhs", seed=config.repetition_seed(k)))
        rep = plan_repetition(config, name, k, Path("unused"))
        np.testing.assert_array_equal(rep.train, t)
        np.testing.assert_array_equal(rep.test, v)
        for row in v:
            task.check_variation(row)
    # The scheme of before shared rounds between repetitions k and k + 1; none is shared now.
    assert not any(np.allclose(a, b) for a in sets[3][1] for b in sets[4][1])


def test_settings_name_a_task_shift():
    config = config_from_dict({"settings": ["nominal", "reality", "reality-no-geometry", "reality-no-com"]})
    assert config.settings == ("nominal", "reality", "reality-no-geometry", "reality-no-com")
    for data, message in [
        ({"settings": []}, "settings: expected a non-empty list"),
        ({"settings": ["nominal", "real ity"]}, "settings: expected names of letters, digits"),
        ({"settings": ["reality", "reality"]}, "settings: each name at most once"),
    ]:
        with pytest.raises(BtmgError, match=re.escape(message)):
            config_from_dict(data)
    assert episode_salt("nominal") != episode_salt("reality") == episode_salt("reality-no-com")


def test_partial_shifts_are_reality_less_one_part():
    """Each partial shift is "reality" with one part at its default (the config tables are
    written out, so this keeps them in step with reality's)."""
    obstacle, push = get_task("obstacle"), get_task("push")
    assert obstacle.shifts["reality-no-geometry"] == obstacle.shifts["reality"]
    assert "reality-no-geometry" not in obstacle.obstacle_shifts and obstacle.obstacle_shifts["reality"].centre_offset
    reality = push.shifts["reality"]
    assert reality.com_offset != (0.0, 0.0, 0.0) and reality.friction_scale != 1.0
    assert push.shifts["reality-no-com"] == dataclasses.replace(reality, com_offset=(0.0, 0.0, 0.0))
    assert push.shifts["reality-no-friction"] == dataclasses.replace(reality, friction_scale=1.0)
    # The obstacle of "reality-no-geometry" is v's own, though its `Shift` equals reality's.
    v = obstacle.nominal_variation
    (box,) = obstacle.scene(v, obstacle.shifts["reality-no-geometry"]).props
    (nominal,) = obstacle.scene(v).props
    (real,) = obstacle.scene(v, obstacle.shifts["reality"]).props
    assert box.shape.size == nominal.shape.size and box.position == nominal.position
    assert real.shape.size != nominal.shape.size


def test_study_runs_partial_shift_settings(tmp_path):
    """A real (tiny) study of both tasks with partial-shift settings: each task runs the ones
    it defines, with reality's episode seeds, and the report has their rows."""
    config = StudyConfig(
        tasks=("obstacle", "push"),
        repetitions=1,
        seed=4,
        n_train=2,
        n_test=1,
        n_iterations=2,
        n_startup=2,
        methods=("single",),
        settings=("nominal", "reality-no-geometry", "reality-no-com"),
    )
    with pytest.raises(BtmgError, match="'reality-no-gemetry' is a setting of no task studied"):
        run_study(
            dataclasses.replace(config, settings=("nominal", "reality-no-gemetry")), tmp_path / "typo", progress=False
        )
    assert not (tmp_path / "typo").exists()
    run = run_study(config, tmp_path / "run", workers=1, progress=False)
    got = {(t, s) for t, s in zip(run.episodes["task"], run.episodes["setting"], strict=True)}
    assert got == {
        ("obstacle", "nominal"),
        ("obstacle", "reality-no-geometry"),
        ("push", "nominal"),
        ("push", "reality-no-com"),
    }
    for name, setting in (("obstacle", "reality-no-geometry"), ("push", "reality-no-com")):
        task = get_task(name)
        (row,) = [json.loads(line) for line in (tmp_path / "run" / name / "rep0" / "episodes.jsonl").open()
                  if json.loads(line)["setting"] == setting]  # fmt: skip
        theta = [row[f"theta:{n}"] for n in task.parameter_space.names]
        v = [row[f"v:{n}"] for n in task.variation_space.names]
        again = task.evaluate(theta, v, seed=derived_seed(4, 0, episode_salt("reality")), shift=setting)
        assert again.reward == row["reward"]
    table = (tmp_path / "run" / "table1.md").read_text()
    obstacle, push = table.split("## push")
    assert f"success % ({setting_label('reality-no-geometry')})" in obstacle
    assert f"success % ({setting_label('reality-no-com')})" in push and setting_label("reality-no-geometry") not in push


def test_one_config_for_both_tasks_runs_one_task_at_a_time():
    """studies/paper.toml lists both tasks' partial shifts; studying obstacle alone with it is
    accepted (push's shifts are another task's), a name no task defines is still refused."""
    from btmg_oc.study.protocol import check_settings

    config = load_config(PAPER).with_tasks(("obstacle",))
    check_settings(config, [get_task("obstacle")])
    typo = dataclasses.replace(config, settings=("nominal", "reality-no-frction"))
    with pytest.raises(BtmgError, match="'reality-no-frction' is a setting of no task studied"):
        check_settings(typo, [get_task("obstacle")])
