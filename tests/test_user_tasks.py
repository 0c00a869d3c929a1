"""Tasks from the user's own folders (`problems_dirs`, `--problems-dir`, `BTMG_PROBLEMS`), from
the `btmg_oc.tasks` entry points, and as `Task` objects in `run_campaign` and `run_study`; bad
task folders and modules give errors naming the file and what is expected."""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from btmg_oc import BtmgError
from btmg_oc.learn import BOSettings, Dataset, open_storage, run_campaign
from btmg_oc.study.config import StudyConfig
from btmg_oc.study.protocol import run_study
from btmg_oc.tasks import Task, get_task, load_task_folder, task_ref
from btmg_oc.tasks.registry import PROBLEMS_ENV, available_tasks

ROOT = Path(__file__).resolve().parents[1]

CONFIG = """
[episode]
duration = 4.0

[variation.goal_y]
lower = -0.15
upper = 0.15
unit = "m"
description = "goal, world y"

[theta.via_height]
lower = 0.2
upper = 0.4
unit = "m"
key = "via_height"
description = "height of the via point above the goal"

[nominal]
variation = [0.0]
theta = [0.3]

[sim]
tree_period = 0.02
"""

TREE = """<root BTCPP_format="4">
  <BehaviorTree ID="Hop">
    <Sequence>
      <MoveTo name="up" position="{via}" rotation="down" tolerance="0.02" timeout="2.0"/>
      <MoveTo name="down" position="{goal}" rotation="down" tolerance="0.005" timeout="2.0"/>
    </Sequence>
  </BehaviorTree>
</root>
"""

TASK = '''
"""A hop over a via point to a goal on a line (the user's own task, outside the package)."""
import numpy as np

from btmg_oc.bt import Blackboard, load_tree
from btmg_oc.sim.scene import Scene
from btmg_oc.tasks import Task


class HopTask(Task):
    def scene(self, variation, shift=None):
        return Scene()

    def tree(self, theta, variation):
        board = Blackboard({"goal": np.array([0.55, variation[0], 0.15])})
        self.parameter_space.bind(theta, board)
        board.set("via", np.array([0.55, 0.5 * variation[0], 0.15 + board.get("via_height")]))
        return load_tree((self.directory / "tree.xml").read_text(), blackboard=board)

    def score(self, episode, variation, shift):
        error = float(np.linalg.norm(episode.trace.tcp_position[-1] - [0.55, variation[0], 0.15]))
        t = episode.finish_time if episode.success else self.duration
        return -error - 0.1 * t, bool(episode.success and error < 0.006), {"error_m": error, "time_s": t}
'''


def write_task(root: Path, name: str = "hop", task: str = TASK, config: str = CONFIG) -> Path:
    folder = root / name
    folder.mkdir(parents=True)
    (folder / "config.toml").write_text(config)
    (folder / "tree.xml").write_text(TREE)
    (folder / "task.py").write_text(textwrap.dedent(task))
    return folder


@pytest.fixture(scope="module")
def user_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("my_problems")
    write_task(root)
    return root


def run_cli(*args: str, env: dict | None = None) -> subprocess.CompletedProcess:
    import os

    full = {**os.environ, "PYTHONPATH": str(ROOT), **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "btmg_oc.cli", *args], capture_output=True, text=True, env=full, timeout=300
    )


# ---------------------------------------------------------------- finding tasks


def test_task_from_a_problems_dir_env_and_path(user_root, monkeypatch):
    monkeypatch.delenv(PROBLEMS_ENV, raising=False)
    assert "hop" not in available_tasks()
    assert "hop" in available_tasks([user_root]) and {"obstacle", "push"} <= set(available_tasks([user_root]))
    task = get_task("hop", problems_dirs=[user_root])
    assert task.name == "hop" and type(task).__name__ == "HopTask"  # no `name`: the folder's
    assert task.directory == (user_root / "hop").resolve()
    by_path = get_task(str(user_root / "hop"))
    assert by_path.name == "hop" and type(by_path) is type(task)  # one module per folder
    monkeypatch.setenv(PROBLEMS_ENV, str(user_root))
    assert get_task("hop").parameter_space.names == ("via_height",)
    assert get_task(task) is task  # a Task object passes through
    assert task_ref(task).load().name == "hop"


def test_the_user_task_runs_an_episode(user_root):
    task = get_task("hop", problems_dirs=[user_root])
    result = task.evaluate(task.reference_theta, task.nominal_variation)
    assert result.success and result.feasible, result.episode.detail
    assert result.metrics["error_m"] < 0.006


def test_task_from_an_entry_point(tmp_path, monkeypatch):
    package = tmp_path / "lab_tasks"
    package.mkdir()
    (package / "__init__.py").write_text(textwrap.dedent(TASK).replace("class HopTask", "class LabHop"))
    (package / "config.toml").write_text(CONFIG)
    (package / "tree.xml").write_text(TREE)
    info = tmp_path / "lab_tasks-0.1.dist-info"
    info.mkdir()
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: lab-tasks\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text("[btmg_oc.tasks]\nlab-hop = lab_tasks:LabHop\n")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert "lab-hop" in available_tasks()
    task = get_task("lab-hop")
    assert type(task).__name__ == "LabHop" and task.name == "lab-hop"
    assert task.directory == package.resolve()
    assert task_ref(task).load().name == "lab-hop"


# ---------------------------------------------------------------- bad input


def test_unknown_folder_and_task_name(tmp_path, monkeypatch):
    with pytest.raises(BtmgError, match=r"problems_dirs '.*nowhere': no such folder; expected a folder of task"):
        get_task("hop", problems_dirs=[tmp_path / "nowhere"])
    monkeypatch.setenv(PROBLEMS_ENV, str(tmp_path / "gone"))
    with pytest.raises(BtmgError, match=r"BTMG_PROBLEMS '.*gone': no such folder"):
        get_task("obstacle")
    monkeypatch.delenv(PROBLEMS_ENV)
    with pytest.raises(BtmgError, match=r"task: expected one of .*obstacle.*got 'hopp'"):
        get_task("hopp", problems_dirs=[tmp_path])
    (tmp_path / "empty").mkdir()
    with pytest.raises(BtmgError, match=r"empty: no task.py; expected a folder holding task.py"):
        load_task_folder(tmp_path / "empty")


@pytest.mark.parametrize(
    ("source", "message"),
    [
        (
            "import numpy as np\n\nclass NotATask:\n    pass\n",
            r"task.py: no Task found; expected a subclass of btmg_oc.tasks.Task",
        ),
        (
            "from btmg_oc.tasks import Task\n\nclass Half(Task):\n    def scene(self, v, shift=None):\n"
            "        return None\n",
            r"task.py: Half does not define score, tree; expected score\(self, episode, variation, shift\) returning "
            r"\(reward, feasible, metrics\); tree\(self, theta, variation\) returning a BehaviorTree",
        ),
        ("TASK = 3\n", r"task.py: TASK = 3; expected TASK to name a subclass of btmg_oc.tasks.Task"),
        ("import numpy as np\nx = 1 / 0\n", r"task.py, line 2: importing it failed: ZeroDivisionError"),
    ],
    ids=["no-task", "missing-methods", "task-not-a-class", "raises"],
)
def test_bad_task_modules_name_the_file(tmp_path, source, message, capsys):
    from btmg_oc.cli import main

    folder = write_task(tmp_path, "bad", task=source)
    with pytest.raises(BtmgError, match=message) as info:
        get_task("bad", problems_dirs=[tmp_path])
    assert str(folder / "task.py") in str(info.value)
    capsys.readouterr()
    assert main(["--problems-dir", str(tmp_path), "task", "bad"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and str(folder / "task.py") in err


def test_cli_bad_problems_dir_exits_2(tmp_path):
    out = run_cli("episode", "hop", "--problems-dir", str(tmp_path / "nowhere"))
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert f"--problems-dir {str(tmp_path / 'nowhere')!r}: no such folder" in out.stderr
    write_task(tmp_path, "bad", task="TASK = None\n")
    out = run_cli("task", "bad", env={PROBLEMS_ENV: str(tmp_path)})
    assert out.returncode == 2 and "Traceback" not in out.stderr and out.stderr.count("\n") == 1
    assert str(tmp_path / "bad" / "task.py") in out.stderr


def test_cli_finds_the_user_task(user_root):
    out = run_cli("--problems-dir", str(user_root), "task", "--list")
    assert out.returncode == 0 and "hop" in out.stdout.split("\n")[0]
    out = run_cli("episode", "hop", "--problems-dir", str(user_root), "--json")
    assert out.returncode == 0, out.stderr
    data = json.loads(out.stdout)
    assert data["task"] == "hop" and data["feasible"] is True and data["theta"] == {"via_height": 0.3}


def test_cli_refuses_robot_for_a_task_folder(user_root, capsys):
    from btmg_oc.cli import main

    assert main(["episode", str(user_root / "hop"), "--robot", "panda"]) == 2
    err = capsys.readouterr().err
    assert "--robot panda: a task folder" in err and "Traceback" not in err


# ---------------------------------------------------------------- task objects


class InlineHop(Task):
    """A task class defined in a test module (importable by workers), not in a task folder."""

    name = "inline-hop"

    def scene(self, variation, shift=None):
        from btmg_oc.sim.scene import Scene

        return Scene()

    def tree(self, theta, variation):
        from btmg_oc.bt import Blackboard, load_tree

        board = Blackboard({"goal": np.array([0.55, variation[0], 0.15])})
        self.parameter_space.bind(theta, board)
        board.set("via", np.array([0.55, 0.5 * variation[0], 0.15 + board.get("via_height")]))
        return load_tree(TREE, blackboard=board)

    def score(self, episode, variation, shift):
        error = float(np.linalg.norm(episode.trace.tcp_position[-1] - [0.55, variation[0], 0.15]))
        return -error, bool(episode.success and error < 0.006), {"error_m": error}


def test_run_campaign_takes_task_objects(user_root, tmp_path):
    import tomllib

    settings = BOSettings(n_iterations=2, n_startup=2, sampler="random")
    hop = get_task("hop", problems_dirs=[user_root])
    # local worker processes load the folder's task again (its TaskRef); the env is not needed
    local = run_campaign(hop, [[0.05]], settings, storage=tmp_path / "a.journal", executor="local", workers=1)
    assert local.task == "hop" and local.variations[0].n_trials == 2
    inline = InlineHop(tomllib.loads(CONFIG), tmp_path)
    assert task_ref(inline).kind == "class"
    serial = run_campaign(inline, [[0.05]], settings, storage=tmp_path / "b.journal", executor="serial")
    assert serial.task == "inline-hop"
    data = Dataset.from_storage(tmp_path / "b.journal")
    assert data.task == "inline-hop" and len(data.table) == 2


def test_a_task_defined_in_main_is_refused_for_workers(tmp_path):
    import tomllib

    cls = type("MainHop", (InlineHop,), {"__module__": "__main__", "name": "main-hop"})
    with pytest.raises(BtmgError, match=r"MainHop is defined in __main__ .*executor='serial'"):
        task_ref(cls(tomllib.loads(CONFIG), tmp_path))


def test_run_study_takes_task_objects(user_root, tmp_path):
    """A whole (tiny) study of the user's task given as an object, not found by name."""
    task = load_task_folder(user_root / "hop")
    config = StudyConfig(
        repetitions=1, n_train=2, n_test=1, n_iterations=2, n_startup=2, methods=("nn", "single"), settings=("nominal",)
    )
    run = run_study(config, tmp_path / "study", workers=1, progress=False, tasks=[task])
    assert set(run.episodes["task"]) == {"hop"} and len(run.episodes) == 2
    assert (tmp_path / "study" / "table1.md").is_file()
    assert json.loads((tmp_path / "study" / "study.json").read_text())["config"]["tasks"] == ["hop"]


def test_problems_dir_before_and_after_the_command(user_root, tmp_path, capsys, monkeypatch):
    from btmg_oc.cli import main

    monkeypatch.delenv(PROBLEMS_ENV, raising=False)
    # given before the command and after its action (`tree export`): both are searched
    assert main(["--problems-dir", str(tmp_path), "tree", "export", "hop", "--problems-dir", str(user_root)]) == 0
    assert 'main_tree_to_execute="Hop"' in capsys.readouterr().out
    assert PROBLEMS_ENV not in __import__("os").environ  # restored after the command
    assert main(["task", "hop"]) == 2
    assert "got 'hop'" in capsys.readouterr().err


# ---------------------------------------------------------------- a task's own code, checked at its boundary

# score() misbehaves from its third call on: the first two trials finish, the third fails.
MISBEHAVING = {
    "raises": ("raise ZeroDivisionError('division by zero in my score')", "raised ZeroDivisionError: division by zero"),
    "two values": ("return out[0], out[1]", "returned 2 values, expected (reward, feasible, metrics)"),
    "NaN metric": ("return out[0], out[1], {**out[2], 'error_m': float('nan')}", "the metric 'error_m' = nan"),
    "infinite reward": ("return float('inf'), out[1], out[2]", "returned the reward inf, expected a finite real"),
}


@pytest.mark.parametrize("case", MISBEHAVING)
def test_a_misbehaving_score_fails_its_trial_and_keeps_the_finished_ones(tmp_path, case):
    import optuna

    body, message = MISBEHAVING[case]
    source = TASK.replace(
        "    def score(self, episode, variation, shift):", "    def _score(self, episode, variation, shift):"
    )
    source += f"""
    def score(self, episode, variation, shift):
        out = self._score(episode, variation, shift)
        self.calls = getattr(self, "calls", 0) + 1
        if self.calls <= 2:
            return out
        {body}
"""
    write_task(tmp_path / "problems", "bad_hop", task=source)
    settings = ["--iterations", "4", "--startup", "4", "--seed", "0", "--quiet", "--variations", "1"]
    journal = tmp_path / "c.journal"
    out = run_cli(
        "--problems-dir", str(tmp_path / "problems"), "learn", "bad_hop", *settings, "--storage", str(journal)
    )
    assert out.returncode == 2 and "Traceback" not in out.stderr, out.stderr
    (line,) = out.stderr.splitlines()
    assert f"task 'bad_hop' ({tmp_path / 'problems' / 'bad_hop' / 'task.py'}): score(), variation [" in line, line
    assert ", θ [" in line and message in line, line
    (study,) = optuna.get_all_study_names(open_storage(journal))
    states = [t.state.name for t in optuna.load_study(study_name=study, storage=open_storage(journal)).trials]
    assert states == ["COMPLETE", "COMPLETE", "FAIL"]
    assert len(Dataset.from_storage(journal).table) == 2


@pytest.mark.parametrize(
    "replace, message",
    [
        (("return Scene()", "raise KeyError('table')"), r"scene\(\), variation \[0\.05\], θ \[0\.3\]: raised KeyError"),
        (
            ("return load_tree(", "return str(board) or load_tree("),
            r"tree\(\), variation \[0\.05\], θ \[0\.3\]: returned a str, expected",
        ),
        (
            ("class HopTask(Task):", "class HopTask(Task):\n    def constraint(self, result):\n        return 5.0\n"),
            r"constraint\(\), .*: returned 5\.0 for a result that is feasible",
        ),
    ],
    ids=["scene raises", "tree returns a string", "constraint disagrees with feasible"],
)
def test_scene_tree_and_constraint_are_checked(tmp_path, replace, message):
    write_task(tmp_path, "odd_hop", task=TASK.replace(*replace))
    task = load_task_folder(tmp_path / "odd_hop")
    with pytest.raises(BtmgError, match=rf"task 'odd_hop' \(.*odd_hop/task\.py\): {message}"):
        result = task.evaluate([0.3], [0.05])
        task.rollout_constraint(result)
