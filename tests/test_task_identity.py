"""The robot the user names is the robot that runs: a campaign, a small study, Learned, PerF+K,
`fit` and `query --simulate` on `push@panda`, `obstacle@panda` and a user folder's task on the
Panda store rewards equal to a direct Panda episode of the same θ and v (to 1e-9) and unlike
the iiwa's; the task identity (name, robot, source) travels with the studies, datasets and
models; a file's task is looked up by name among the enabled sources, never imported from a
path it holds. Real Drake episodes at tiny budgets (a few trials each)."""

from __future__ import annotations

import ast
import dataclasses
import json
from pathlib import Path

import optuna
import pytest
from optuna.trial import TrialState

from btmg_oc.cli import main
from btmg_oc.errors import BtmgError
from btmg_oc.learn import BOSettings, Dataset, run_campaign
from btmg_oc.learn.learned import Learned
from btmg_oc.learn.storage import open_storage
from btmg_oc.perf.methods import fit_methods, make_method
from btmg_oc.perf.persistence import read_header
from btmg_oc.seeds import SALT_EPISODE, derived_seed
from btmg_oc.study.config import STUDY_SETTINGS, StudyConfig
from btmg_oc.study.protocol import plan_repetition, run_study
from btmg_oc.study.records import read_episodes
from btmg_oc.tasks import TaskId, TaskRef, get_task, resolve_task, task_ref

ROOT = Path(__file__).resolve().parents[1]
TINY = BOSettings(n_iterations=3, n_startup=3)
_TASKS: dict[str, object] = {}


def task_of(spec: str, problems_dirs=None):
    """One loaded task per spec (their episode runners are reused across the checks)."""
    key = f"{spec}|{problems_dirs}"
    if key not in _TASKS:
        _TASKS[key] = get_task(spec, problems_dirs)
    return _TASKS[key]


def assert_robot_reward(reward: float, theta, v, seed: int, spec: str, iiwa_spec: str, problems_dirs=None) -> None:
    """`reward` is the Panda's episode of (θ, v, seed) to 1e-9 and not the iiwa's."""
    panda = task_of(spec, problems_dirs).evaluate(theta, v, seed=seed).reward
    iiwa = task_of(iiwa_spec, problems_dirs).evaluate(theta, v, seed=seed).reward
    assert abs(reward - panda) <= 1e-9, (spec, reward, panda)
    assert abs(reward - iiwa) > 1e-6, (iiwa_spec, reward, iiwa)


def check_storage(storage, spec: str, iiwa_spec: str, problems_dirs=None, trials: int = 1) -> list[str]:
    """Every study of `storage` is of `spec` (its name, attributes and identity); the first
    `trials` trials of each hold the Panda's reward of their θ, v and episode seed."""
    store = open_storage(str(storage), create=False)
    names = []
    for summary in optuna.get_all_study_summaries(store, include_best_trial=False):
        attrs = summary.user_attrs
        assert attrs["task"] == spec and TaskId.from_record(attrs["task_id"]).spec == spec
        names.append(summary.study_name)
        study = optuna.load_study(study_name=summary.study_name, storage=store)
        task = task_of(spec, problems_dirs)
        done = sorted(study.get_trials(deepcopy=False, states=(TrialState.COMPLETE,)), key=lambda t: t.number)
        for t in done[:trials]:
            theta = [t.params[n] for n in task.parameter_space.names]
            seed = derived_seed(attrs["seed"], t.user_attrs["index"], 2) % 2**31  # learn_variation's episode seed
            assert_robot_reward(t.value, theta, attrs["variation"], seed, spec, iiwa_spec, problems_dirs)
    return names


# ---------------------------------------------------------------- shipped tasks on the Panda


@pytest.fixture(scope="module")
def push_panda(tmp_path_factory):
    """A push@panda campaign: 1 variation x 3 trials, as `btmg-oc learn push --robot panda` runs it."""
    storage = tmp_path_factory.mktemp("push_panda") / "push.journal"
    task = task_of("push@panda")
    result = run_campaign(
        "push@panda", task.sample_variations(1, seed=0), TINY, storage, executor="serial", progress=False
    )
    return storage, result


def test_campaign_on_push_panda_stores_panda_rewards(push_panda):
    storage, result = push_panda
    assert result.task == "push@panda" and result.task_id == TaskId("push", "panda", "shipped")
    assert [r.study_name for r in result.variations] == ["push@panda-v000"]
    assert check_storage(storage, "push@panda", "push", trials=3) == ["push@panda-v000"]
    data = Dataset.from_storage(storage)
    assert data.task == "push@panda" and data.identity == TaskId("push", "panda", "shipped")


def test_campaign_on_obstacle_panda(tmp_path):
    task = task_of("obstacle@panda")
    storage = tmp_path / "obstacle.journal"
    result = run_campaign("obstacle@panda", task.sample_variations(1, seed=1), TINY, storage, "serial", progress=False)
    assert [r.study_name for r in result.variations] == ["obstacle@panda-v000"]
    check_storage(storage, "obstacle@panda", "obstacle", trials=3)
    # what a worker process is sent: the task's reference, robot included, not its bare name
    assert task_ref(task) == TaskRef("shipped", "obstacle", robot="panda")
    assert task_ref(task).load().spec == "obstacle@panda"


@pytest.mark.slow
def test_campaign_on_obstacle_panda_local_workers(tmp_path):
    """Worker processes load the task from its reference (robot included), not by bare name."""
    task = task_of("obstacle@panda")
    V = task.sample_variations(2, seed=1)
    storage = tmp_path / "obstacle.journal"
    result = run_campaign("obstacle@panda", V, TINY, storage, executor="local", workers=2, progress=False)
    assert [r.study_name for r in result.variations] == ["obstacle@panda-v000", "obstacle@panda-v001"]
    check_storage(storage, "obstacle@panda", "obstacle")


def test_learned_query_batch_on_the_panda(tmp_path, push_panda):
    data = Dataset.from_storage(push_panda[0])
    learned = Learned(3, 3, storage=tmp_path / "learned.journal").fit(data)
    v = task_of("push@panda").sample_variations(1, seed=5)
    (answer,) = learned.query_batch(v)  # the studies are "push@panda-v000": no KeyError
    assert check_storage(tmp_path / "learned.journal", "push@panda", "push") == ["push@panda-v000"]
    assert answer.wall_time > 0


def test_perfk_trials_run_on_the_models_robot(tmp_path):
    """PerF+K's trials run on the robot of the model's task (the shipped obstacle campaign,
    relabelled as the Panda's: the spaces are the same; only the robot of the trials counts)."""
    full = Dataset.load(ROOT / "problems" / "obstacle" / "datasets" / "campaign_20x120_seed0.parquet")
    table = full.table[(full.table["variation_index"] < 4) & (full.table["trial_index"] < 30)]
    data = dataclasses.replace(
        full, task="obstacle@panda", table=table.reset_index(drop=True), task_id=TaskId("obstacle", "panda")
    )
    model = make_method("perf+3").set_params(storage=tmp_path / "perfk.journal").fit(data)
    assert model.task_identity() == TaskId("obstacle", "panda", "shipped")
    model.query(data.variation_bounds.mean(axis=1), n_starts=2, seed=3)
    check_storage(tmp_path / "perfk.journal", "obstacle@panda", "obstacle", trials=3)


def test_small_study_on_the_panda(tmp_path):
    """plan_repetition and run_study keep the robot: folders, studies, records and episodes."""
    config = StudyConfig(
        tasks=("obstacle@panda",), repetitions=1, n_train=1, n_test=1, n_iterations=2, n_startup=2,
        methods=("learned", "nn"), settings=("nominal",), query_starts=1,
    )  # fmt: skip
    out = tmp_path / "study"
    rep = plan_repetition(config, "obstacle@panda", 0, out)
    assert rep.task == "obstacle@panda" and rep.folder == out / "obstacle@panda" / "rep0"
    assert rep.task_object.spec == "obstacle@panda"
    run_study(config, out, workers=1, progress=False)
    record = json.loads((out / "study.json").read_text())
    assert record["config"]["tasks"] == ["obstacle@panda"]
    assert record["task_ids"] == {"obstacle@panda": {"spec": "obstacle@panda", "source": "shipped", "location": None}}
    assert check_storage(rep.train_storage, "obstacle@panda", "obstacle") == ["obstacle@panda-v000"]
    check_storage(rep.learned_storage, "obstacle@panda", "obstacle")
    rows = read_episodes(rep.episodes_file)
    assert {r["method"] for r in rows} == {"learned", "nn"} and {r["task"] for r in rows} == {"obstacle@panda"}
    task = task_of("obstacle@panda")
    for r in rows:
        theta = [r[f"theta:{n}"] for n in task.parameter_space.names]
        seed = derived_seed(rep.seed, r["test_index"], SALT_EPISODE + STUDY_SETTINGS.index(r["setting"]))
        assert_robot_reward(r["reward"], theta, rep.test[r["test_index"]], seed, "obstacle@panda", "obstacle")


def test_fit_and_query_simulate_on_push_panda(tmp_path, push_panda, capsys):
    storage = push_panda[0]
    model = tmp_path / "push.model"
    assert main(["fit", str(storage), "--method", "nn", "--out", str(model), "--json"]) == 0
    fitted = json.loads(capsys.readouterr().out)
    assert fitted["task"] == "push@panda" and fitted["task_id"]["source"] == "shipped"
    assert read_header(model)["task_id"] == {"spec": "push@panda", "source": "shipped", "location": None}
    task = task_of("push@panda")
    v = task.nominal_variation
    pairs = [f"{n}={float(x)!r}" for n, x in zip(task.variation_space.names, v)]
    assert main(["query", str(model), "--method", "nn", "--simulate", "--json", "--variation", *pairs]) == 0
    answer = json.loads(capsys.readouterr().out)
    assert answer["task"] == "push@panda"
    theta = [answer["theta"][n] for n in task.parameter_space.names]
    assert_robot_reward(answer["simulated"]["reward"], theta, v, 0, "push@panda", "push")


# ---------------------------------------------------------------- a user folder's task on the Panda

CONFIG = """
[episode]
duration = 5.0

[variation.goal_y]
lower = -0.15
upper = 0.15
unit = "m"

[theta.via_height]
lower = 0.15
upper = 0.35
unit = "m"

[theta.via_x]
lower = 0.4
upper = 0.55
unit = "m"

[nominal]
variation = [0.05]
theta = [0.25, 0.5]

[robots.iiwa14]
start_position = [0.45, -0.15, 0.2]

[robots.panda]
base_position = [-0.05, 0.0, 0.0]
start_position = [0.45, -0.15, 0.2]
"""

TREE = """<root BTCPP_format="4"><BehaviorTree ID="Reach"><Sequence>
  <MoveTo name="via" position="{via}" rotation="down" tolerance="0.02" timeout="2.5"/>
  <MoveTo name="goal" position="{goal}" rotation="down" tolerance="0.005" timeout="2.5"/>
</Sequence></BehaviorTree></root>
"""

TASK = """
import numpy as np

from btmg_oc.bt import Blackboard, load_tree
from btmg_oc.sim.scene import Scene
from btmg_oc.tasks import Task


class Reach(Task):
    def scene(self, variation, shift=None):
        return Scene({robot})

    def tree(self, theta, variation):
        via_height, via_x = theta
        board = Blackboard({{"via": [via_x, 0.0, via_height], "goal": [0.5, float(variation[0]), 0.15]}})
        return load_tree((self.directory / "tree.xml").read_text(), blackboard=board)

    def score(self, episode, variation, shift):
        p = episode.trace.tcp_position
        path = float(np.linalg.norm(np.diff(p, axis=0), axis=1).sum())
        time = episode.finish_time if episode.success else self.duration
        return -time - path, bool(episode.success), {{"time_s": time, "path_m": path}}
"""


def write_task(root: Path, name: str, robot_fields: bool) -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    (folder / "config.toml").write_text(CONFIG)
    (folder / "tree.xml").write_text(TREE)
    (folder / "task.py").write_text(TASK.format(robot="**self.robot_scene_fields()" if robot_fields else ""))
    return folder


def test_user_folder_task_on_the_panda(tmp_path, capsys, monkeypatch):
    monkeypatch.delenv("BTMG_PROBLEMS", raising=False)
    mine = tmp_path / "my_tasks"
    folder = write_task(mine, "reach", robot_fields=True)
    task = task_of("reach@panda", [mine])
    assert task.identity == TaskId("reach", "panda", "folder", str(folder.resolve()))
    storage = tmp_path / "reach.journal"
    assert main(["--problems-dir", str(mine), "learn", "reach", "--robot", "panda", "--variations", "1",
                 "--iterations", "3", "--startup", "3", "--workers", "1", "--storage", str(storage),
                 "--json"]) == 0  # fmt: skip
    learned = json.loads(capsys.readouterr().out)
    assert learned["task"] == "reach@panda" and learned["task_id"]["location"] == str(folder.resolve())
    check_storage(storage, "reach@panda", "reach", [mine])
    model = tmp_path / "reach.model"
    # The model's task came from a folder that is not enabled: the error names it and the option.
    assert main(["fit", str(storage), "--method", "nn", "--out", str(model)]) == 2
    err = capsys.readouterr().err
    assert (
        f"task folder {str(folder.resolve())!r}" in err and f"--problems-dir {mine.resolve()} or BTMG_PROBLEMS" in err
    )
    assert main(["fit", str(storage), "--method", "nn", "--out", str(model), "--problems-dir", str(mine)]) == 0
    capsys.readouterr()
    assert read_header(model)["task_id"]["source"] == "folder"
    assert main(["query", str(model), "--variation", "goal_y=0.1", "--method", "nn", "--simulate"]) == 2
    assert f"--problems-dir {mine.resolve()}" in capsys.readouterr().err
    assert main(["query", str(model), "--variation", "goal_y=0.1", "--method", "nn", "--simulate", "--json",
                 "--problems-dir", str(mine)]) == 0  # fmt: skip
    answer = json.loads(capsys.readouterr().out)
    theta = [answer["theta"][n] for n in task.parameter_space.names]
    assert_robot_reward(answer["simulated"]["reward"], theta, [0.1], 0, "reach@panda", "reach", [mine])


def test_a_scene_of_another_robot_is_refused(tmp_path):
    mine = tmp_path / "tasks"
    write_task(mine, "forgot", robot_fields=False)  # Scene() stands the default iiwa 14
    task = get_task("forgot@panda", [mine])
    with pytest.raises(BtmgError, match=r"stands iiwa14\+peg45 at .* but the task runs on panda\+peg45"):
        task.evaluate(task.reference_theta, task.nominal_variation)
    assert task.robot_scene_fields()["robot"] == "panda"


def test_a_file_never_names_a_path_to_import(tmp_path, monkeypatch):
    monkeypatch.delenv("BTMG_PROBLEMS", raising=False)
    evil = tmp_path / "evil"
    write_task(tmp_path, "evil", robot_fields=True)
    for record in (str(evil), {"spec": str(evil), "source": "folder", "location": str(evil)}, "../evil"):
        with pytest.raises(BtmgError, match="no path separators"):
            resolve_task(record)
    # a recorded folder is only a hint: an enabled folder of that name is what loads
    with pytest.raises(BtmgError, match=f"--problems-dir {tmp_path}"):
        resolve_task({"spec": "evil", "source": "folder", "location": str(evil)})
    assert resolve_task({"spec": "evil", "source": "folder", "location": "/elsewhere/evil"}, [tmp_path]).name == "evil"
    # a shipped record loads the shipped task even where a user folder has that name
    write_task(tmp_path / "shadow", "push", robot_fields=True)
    assert resolve_task({"spec": "push@panda", "source": "shipped"}, [tmp_path / "shadow"]).spec == "push@panda"


def test_dataset_and_model_files_keep_the_identity(tmp_path, push_panda):
    data = Dataset.from_storage(push_panda[0])
    for suffix in (".parquet", ".csv"):
        back = Dataset.load(data.save(tmp_path / f"d{suffix}"))
        assert back.identity == TaskId("push", "panda", "shipped") and back.equals(data)
    methods = fit_methods(data, ["nn"])
    assert methods.task_identity() == data.identity and methods.resolve_task().spec == "push@panda"


# ---------------------------------------------------------------- no task passed on by its bare name

# `.name` of a task that is display only (a message, a header line), or the lookup by name
# inside a source: (file, the line's text).
DISPLAY_ONLY = {
    ("btmg_oc/cli.py", 'f"btmg-oc tree export {task.name}: BehaviorTree.CPP v4, {what}.",'),
    ("btmg_oc/cli.py", 'print(f"tree of task {task.name} written to {args.out} (BehaviorTree.CPP v4 with '
     '<TreeNodesModel>)")'),
    ("btmg_oc/study/demo.py", 'f"{task.name}: {source}; {len(data.table)} evaluations of {len(V_train)} training '
     'variations; "'),
    ("btmg_oc/study/report.py", "task = task_dir.name"),  # a folder's name (the spec), not a task's
    ("btmg_oc/tasks/registry.py", "task.name = name  # before __init__, which reads the config under this name"),
    # the loader checks a task class's own name against its folder's
    ("btmg_oc/tasks/registry.py", "if not cls.name:"),
    ("btmg_oc/tasks/registry.py", "if cls.name and cls.name != folder.name:"),
    ("btmg_oc/tasks/registry.py", 'f"{path}: {cls.__name__}.name = {cls.name!r}, but the folder is {folder.name!r}; '
     'expected them equal "'),
    ("btmg_oc/tasks/registry.py", "name, robot = task_id.name, task_id.robot"),  # looked up within its source
}  # fmt: skip
# Calls that hand a task on: a bare `.name` among their arguments loses the robot and source.
TASK_CALLS = {"get_task", "resolve_task", "study_name_for", "run_campaign", "learn_variation", "load_task_folder"}


def _task_vars(func: ast.AST) -> set[str]:
    """Names bound to a task in a function: assigned from get_task / resolve_task /
    load_task_folder / `.load()` / `.resolve_task()`, or annotated `Task`."""
    out = set()
    for node in ast.walk(func):
        if isinstance(node, ast.Assign) and isinstance(node.value, ast.Call):
            f = node.value.func
            called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
            if called in {"get_task", "resolve_task", "load_task_folder", "load", "_build", "_load_entry_point"}:
                out |= {t.id for t in node.targets if isinstance(t, ast.Name)}
        if isinstance(node, ast.arg) and node.annotation is not None and "Task" in ast.unparse(node.annotation):
            out.add(node.arg)
    return out


def bare_name_uses(root: Path) -> list[tuple[str, int, str]]:
    found = []
    for path in sorted((root / "btmg_oc").rglob("*.py")):
        rel = path.relative_to(root).as_posix()
        source = path.read_text()
        lines = source.splitlines()
        tree = ast.parse(source)
        funcs = [n for n in ast.walk(tree) if isinstance(n, ast.FunctionDef | ast.AsyncFunctionDef)] + [tree]
        bad: set[int] = set()
        for func in funcs:
            tasks = _task_vars(func)
            for node in ast.walk(func):
                if isinstance(node, ast.Attribute) and node.attr == "name":
                    base = ast.unparse(node.value)
                    if "task" in base.lower() or base in tasks:
                        bad.add(node.lineno)
                if isinstance(node, ast.Call):
                    f = node.func
                    called = f.id if isinstance(f, ast.Name) else f.attr if isinstance(f, ast.Attribute) else ""
                    args = [*node.args, *(k.value for k in node.keywords)]
                    if called in TASK_CALLS and any(isinstance(a, ast.Attribute) and a.attr == "name" for a in args):
                        bad.add(node.lineno)
                if isinstance(node, ast.Dict):  # {"task": x.name}: a record or JSON field
                    for k, val in zip(node.keys, node.values):
                        if isinstance(k, ast.Constant) and k.value == "task" and isinstance(val, ast.Attribute):
                            if val.attr == "name":
                                bad.add(node.lineno)
        for line in sorted(bad):
            text = lines[line - 1].strip()
            if (rel, text) not in DISPLAY_ONLY:
                found.append((rel, line, text))
    return found


def test_no_task_is_passed_on_by_its_bare_name():
    assert bare_name_uses(ROOT) == []


def test_the_bare_name_check_finds_the_old_campaign_bug(tmp_path):
    (tmp_path / "btmg_oc").mkdir()
    (tmp_path / "btmg_oc" / "bad.py").write_text(
        "def run(task):\n"
        "    task_obj = get_task(task)\n"
        "    task = task_obj.name\n"
        "    return study_name_for(obj.name, 0), {'task': other.name}\n"
        "def rep(t: Task):\n"
        "    return t.name\n"
    )
    assert [line for _, line, _ in bare_name_uses(tmp_path)] == [3, 4, 6]
