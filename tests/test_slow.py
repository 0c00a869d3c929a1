"""Long runs at the paper's scale (`make test-slow`): not part of the default suite."""

import numpy as np
import pytest

from btmg_oc.learn import BOSettings, Dataset, learn_variation, open_storage, run_campaign
from btmg_oc.perf import PerF
from btmg_oc.tasks import get_task

pytestmark = pytest.mark.slow


@pytest.mark.parametrize("task_name", ["obstacle", "push"])
def test_bo_at_paper_budget_finds_feasible_theta(task_name, tmp_path):
    task = get_task(task_name)
    v = task.sample_variations(1, "lhs", seed=21)[0]
    result = learn_variation(task, v, settings=BOSettings(120), seed=0, storage=open_storage(tmp_path / "s.journal"))
    assert result.best_feasible and result.n_feasible >= 10
    check = task.evaluate(result.best_theta, v, seed=1)
    assert check.feasible


def test_perf_on_a_real_campaign_answers_unseen_variations(tmp_path):
    storage = tmp_path / "c.journal"
    task = get_task("obstacle")
    V = task.sample_variations(6, "lhs", seed=3)
    run_campaign(
        "obstacle", V, storage=storage, workers=2, seed=0, progress=False, settings=BOSettings(n_iterations=40)
    )
    model = PerF().fit(Dataset.from_storage(storage))
    unseen = task.sample_variations(4, "lhs", seed=77)
    feasible = [task.evaluate(model.query(v).theta, v).feasible for v in unseen]
    assert np.mean(feasible) >= 0.5


def test_the_bad_input_probe_holds_every_case(tmp_path):
    """`python -m benchmarks.bad_input`'s cases (docs/reliability_cases.md), every one as a
    subprocess against the real CLI, in order (tests/test_bad_input.py runs them in the
    default suite, in-process where a case allows it): every one held."""
    from benchmarks import bad_input

    outcomes = bad_input.all_cases(tmp_path)
    assert [o.id for o in outcomes] == [c.id for c in bad_input.CASES]
    assert [(o.id, o.problems) for o in outcomes if not o.held] == []
