"""optuna-dashboard shows each trial's feasibility: its REST API, served by its own WSGI app,
gives every trial of a campaign on a journal and on SQLite the constraint value btmg-oc
stored (<= 0: feasible)."""

import io
import json
from wsgiref.util import setup_testing_defaults

import numpy as np
import optuna
import optuna_dashboard
import pytest

from btmg_oc.learn import BOSettings, learn_variation, open_storage
from btmg_oc.tasks import get_task

V = np.array([0.20, 0.30, 0.285])  # obstacle_height, _width, _position


def _get(app, path: str, query: str = "") -> dict:
    environ = {"PATH_INFO": path, "QUERY_STRING": query, "REQUEST_METHOD": "GET", "wsgi.input": io.BytesIO()}
    setup_testing_defaults(environ)
    status: list[str] = []
    body = b"".join(app(environ, lambda s, headers, exc_info=None: status.append(s)))
    assert status[0].startswith("200"), (path, status, body[:300])
    return json.loads(body)


@pytest.mark.parametrize("kind", ["journal", "sqlite"])
def test_the_dashboard_shows_each_trials_feasibility(tmp_path, kind):
    storage = str(tmp_path / "c.journal") if kind == "journal" else f"sqlite:///{tmp_path / 'c.db'}"
    settings = BOSettings(n_iterations=6, n_startup=3)
    learn_variation(get_task("obstacle"), V, settings, seed=0, storage=storage, study_name="obstacle-v000")
    app = optuna_dashboard.wsgi(open_storage(storage))
    (summary,) = _get(app, "/api/studies")["study_summaries"]
    trials = _get(app, f"/api/studies/{summary['study_id']}", "after=0")["trials"]
    assert len(trials) == 6
    for trial in trials:
        (value,) = trial["constraints"]
        feasible = {a["key"]: a["value"] for a in trial["user_attrs"]}["feasible"]
        assert (value <= 0) == (feasible == "True"), trial["number"]
    # Optuna reads the same values as the trial's constraint
    study = optuna.load_study(study_name="obstacle-v000", storage=open_storage(storage))
    assert [list(t.constraints.values()) for t in study.trials] == [t["constraints"] for t in trials]


def test_a_study_begun_with_named_constraints_keeps_them(tmp_path):
    """A study whose trials carry `set_constraint`'s named key (as btmg-oc wrote them before)
    is resumed in that form: Optuna's GP sampler refuses trials that name their constraints
    differently."""
    storage = open_storage(tmp_path / "old.journal")
    task = get_task("obstacle")
    learn_variation(task, V, BOSettings(n_iterations=1, n_startup=1), seed=0, storage=storage, study_name="s")
    study = optuna.load_study(study_name="s", storage=storage)
    first = study.trials[0]
    # the same first trial, written the former way, in a fresh study
    storage = open_storage(tmp_path / "named.journal")
    named = optuna.create_study(storage=storage, study_name="s", direction="maximize")
    for key, value in study.user_attrs.items():
        named.set_user_attr(key, value)
    named.enqueue_trial(first.params)
    trial = named.ask(first.distributions)
    for key, value in first.user_attrs.items():
        trial.set_user_attr(key, value)
    trial.set_constraint("feasibility", first.constraints["0"])
    named.tell(trial, first.value)
    learn_variation(task, V, BOSettings(n_iterations=4, n_startup=1), seed=0, storage=storage, study_name="s")
    assert [list(t.constraints) for t in named.trials] == [["feasibility"]] * 4
