"""Robust scoring over K rollouts (`Task.evaluate(..., rollouts=K)`): K = 1 is the single
episode of before, bit for bit; K > 1 is deterministic per seed, rollout 0 is the K = 1
episode, rollouts 1..K-1 start from the task's randomised start (push: the object's start moved by
up to 7 mm in x and y, as the authors'; optionally the robot's TCP start); reward the mean,
feasible the AND, metrics the means with the worst position error; bad K is refused with the
field's name, on the CLI with exit status 2; the BO settings, its studies and the study config
carry K. About 10 push episodes (~0.5 s each)."""

import json

import numpy as np
import optuna
import pytest

from btmg_oc import BtmgError
from btmg_oc.cli import main
from btmg_oc.learn.bo import BOSettings, learn_variation
from btmg_oc.study.config import StudyConfig, config_from_dict
from btmg_oc.tasks import get_task
from btmg_oc.tasks.result import rollout_seeds

K = 3


@pytest.fixture(scope="module")
def task():
    return get_task("push")


@pytest.fixture(scope="module")
def single(task):
    return task.evaluate(task.reference_theta, task.nominal_variation, seed=5)


@pytest.fixture(scope="module")
def robust(task):
    return task.evaluate(task.reference_theta, task.nominal_variation, seed=5, rollouts=K)


def test_one_rollout_is_the_single_episode_of_before(task, single):
    # What evaluate did before rollouts existed: one episode from the scene's own start.
    th, v = task.reference_theta, task.nominal_variation
    scene = task.scene(v)
    episode = task.evaluator.runner(scene, task.sim_config).run(task.tree(th, v), duration=task.duration, seed=5)
    reward, feasible, metrics = task.score(episode, v, task.shift_named(None)[1])
    explicit = task.evaluate(th, v, seed=5, rollouts=1)
    for result in (single, explicit):
        assert result.reward == reward and result.feasible == feasible and result.metrics == metrics
        assert np.array_equal(result.episode.trace.q, episode.trace.q)
        assert np.array_equal(result.episode.trace.object_poses["prism"], episode.trace.object_poses["prism"])
        assert result.rollouts == () and result.n_rollouts == 1
        assert result.rollout_rewards == (result.reward,) and result.rollout_feasible == (result.feasible,)
    assert set(single.metrics) == {"position_error_m", "orientation_error_deg", "total_reward"}


def test_k_rollouts_mean_and_and(task, single, robust):
    assert robust.n_rollouts == K and len(robust.rollout_rewards) == K
    assert robust.reward == pytest.approx(np.mean(robust.rollout_rewards), abs=0.0)
    assert robust.feasible == all(robust.rollout_feasible)
    errors = [r.metrics["position_error_m"] for r in robust.rollouts]
    assert robust.metrics["position_error_m"] == pytest.approx(np.mean(errors))
    assert robust.metrics["max_position_error_m"] == max(errors)
    assert robust.metrics["total_reward"] == pytest.approx(robust.reward)
    # Rollout 0 is the K = 1 episode (and is `episode`); the others differ from it.
    first = robust.rollouts[0]
    assert first.reward == single.reward and np.array_equal(robust.episode.trace.q, single.episode.trace.q)
    assert robust.reward != single.reward
    assert len(set(robust.rollout_rewards)) == K
    assert robust.wall_time == pytest.approx(sum(r.episode.wall_time for r in robust.rollouts))


def test_randomised_starts_move_the_object_by_at_most_the_jitter(task, robust):
    assert task.object_jitter == 0.007 and task.start_jitter == 0.0 and task.jitter_distribution == "clipped-normal"
    q0 = np.asarray(task.scene(task.nominal_variation).q0)
    (name,) = robust.episode.trace.object_poses
    nominal = robust.rollouts[0].episode.trace.object_poses[name][0]
    for i, r in enumerate(robust.rollouts):
        assert np.array_equal(r.episode.trace.q[0], q0)  # the robot starts where it always does
        start = r.episode.trace.object_poses[name][0]
        d = start[:3] - nominal[:3]
        if i == 0:
            continue
        assert np.all(np.abs(d[:2]) <= 0.007 + 1e-9) and np.linalg.norm(d[:2]) > 1e-4
        assert abs(d[2]) < 1e-3 and np.allclose(start[3:], nominal[3:], atol=1e-3)  # on the table, orientation kept


def test_randomised_tcp_start_moves_the_tcp_by_at_most_the_jitter(task):
    from btmg_oc.tasks.registry import get_task as load

    moved = load("push")
    moved.start_jitter, moved.object_jitter = 0.007, 0.0
    r = moved.evaluate(task.reference_theta, task.nominal_variation, seed=5, rollouts=2)
    robot = moved.evaluator.runner(moved.scene(task.nominal_variation), moved.sim_config).robot
    q0 = np.asarray(moved.scene(task.nominal_variation).q0)
    nominal = robot.frame_pose(q0)
    pose = robot.frame_pose(r.rollouts[1].episode.trace.q[0])
    d = pose.translation - nominal.translation
    assert np.all(np.abs(d[:2]) <= 0.007 + 1e-9) and np.linalg.norm(d[:2]) > 1e-4
    assert abs(d[2]) < 1e-7 and np.allclose(pose.rotation, nominal.rotation, atol=1e-7)  # tool orientation kept


def test_k_rollouts_are_deterministic_for_a_seed(task, robust):
    again = task.evaluate(task.reference_theta, task.nominal_variation, seed=5, rollouts=K)
    assert again.rollout_rewards == robust.rollout_rewards and again.metrics == robust.metrics
    for a, b in zip(again.rollouts, robust.rollouts):
        assert np.array_equal(a.episode.trace.q, b.episode.trace.q)
    # Another seed draws other starts.
    assert rollout_seeds(5, 1)[0] != rollout_seeds(6, 1)[0]
    assert not np.array_equal(rollout_seeds(5, 1)[1].random(2), rollout_seeds(6, 1)[1].random(2))


def test_feasible_only_if_every_rollout_is(task, monkeypatch):
    score = task.score
    calls = []

    def second_infeasible(episode, variation, shift):
        reward, feasible, metrics = score(episode, variation, shift)
        calls.append(1)
        return reward, feasible and len(calls) != 2, metrics

    monkeypatch.setattr(task, "score", second_infeasible)
    result = task.evaluate(task.reference_theta, task.nominal_variation, seed=5, rollouts=2)
    assert result.rollout_feasible == (True, False) and not result.feasible
    assert task.rollout_constraint(result) > 0 and task.constraint(result.rollouts[0]) <= 0


def test_object_jitter_moves_the_object_start(task, monkeypatch):
    monkeypatch.setattr(task, "object_jitter", 0.007)
    scene = task.scene(task.nominal_variation)
    runner = task.evaluator.runner(scene, task.sim_config)
    q0, bodies = task.evaluator.start_randomisation(scene, runner, rollout_seeds(5, 1)[1])
    start = np.asarray(scene.bodies[0].position)
    moved = np.asarray(bodies["prism"])
    assert np.all(np.abs(moved[:2] - start[:2]) <= 0.007) and moved[2] == start[2] and not np.allclose(moved, start)
    # The runner starts a short episode there, on the same built diagram.
    th, v = task.reference_theta, task.nominal_variation
    ep = runner.run(task.tree(th, v), duration=0.02, q0=q0, body_positions=bodies)
    assert np.allclose(ep.trace.object_poses["prism"][0, :2], moved[:2], atol=1e-6)
    assert q0 is None and np.array_equal(ep.trace.q[0], scene.q0)  # start_jitter 0: the robot's start kept
    with pytest.raises(BtmgError, match="body_positions: unknown free body 'cube'"):
        runner.run(task.tree(th, v), duration=0.02, body_positions={"cube": (0, 0, 0)})
    with pytest.raises(BtmgError, match="q0: expected 7"):
        runner.run(task.tree(th, v), duration=0.02, q0=[0.0])


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "3", None, 1001, 10**20])
def test_bad_rollouts_are_refused(task, bad):
    with pytest.raises(BtmgError, match=r"rollouts: expected an integer in \[1, 1000\]"):
        task.evaluate(task.reference_theta, task.nominal_variation, rollouts=bad)
    with pytest.raises(BtmgError, match=r"rollouts: expected an integer in \[1, 1000\]"):
        BOSettings(rollouts=bad)
    with pytest.raises(BtmgError, match="rollouts: expected a positive integer|rollouts: expected an integer in"):
        StudyConfig(rollouts=bad)


def test_bad_jitter_settings_are_refused(task):
    cls = type(task)
    for key, value, message in (
        ("start_jitter", -0.001, "start_jitter: expected a non-negative number"),
        ("object_jitter", "x", "object_jitter: expected a non-negative number"),
        ("jitter_distribution", "gauss", "jitter_distribution: expected one of"),
    ):
        config = {**task.config, "episode": {**task.config["episode"], key: value}}
        with pytest.raises(BtmgError, match=message):
            cls(config, task.directory)


@pytest.mark.parametrize(
    "args",
    [
        ["episode", "push", "--rollouts", "0"],
        ["learn", "push", "--variations", "1", "--storage", "unused.journal", "--rollouts", "0"],
        ["query", "no-such-model", "--variation", "start_x=0.5", "--simulate", "--rollouts", "0"],
    ],
)
def test_cli_refuses_zero_rollouts(args, capsys):
    with pytest.raises(SystemExit) as stop:  # argparse's usage error: exit 2
        main(args)
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "--rollouts: expected an integer in [1, 1000]" in err and "got 0" in err and "Traceback" not in err


def test_a_study_resumes_only_with_its_rollouts(task):
    storage = optuna.storages.InMemoryStorage()
    v = task.nominal_variation
    learn_variation(task, v, storage=storage, study_name="s", settings=BOSettings(1, 1, "random"))
    study = optuna.load_study(study_name="s", storage=storage)
    assert study.user_attrs["rollouts"] == 1
    with pytest.raises(BtmgError, match=r"study 's': its trials score 1 rollout\(s\) per evaluation, not 2"):
        learn_variation(task, v, storage=storage, study_name="s", settings=BOSettings(2, 1, "random", rollouts=2))
    assert len(study.get_trials()) == 1  # nothing ran


def test_study_config_carries_rollouts(tmp_path):
    from btmg_oc.study.protocol import _check_or_write_config

    assert StudyConfig().rollouts == 1
    config = config_from_dict({"rollouts": 7})
    assert config.rollouts == 7 and config.to_dict()["rollouts"] == 7
    # A run folder written before rollouts existed resumes with K = 1 and refuses another K.
    old = {k: v for k, v in StudyConfig().to_dict().items() if k != "rollouts"}
    (tmp_path / "study.json").write_text(json.dumps({"config": old}))
    _check_or_write_config(StudyConfig(), tmp_path)
    with pytest.raises(BtmgError, match="rollouts: 1 there, 7 now"):
        _check_or_write_config(config, tmp_path)
