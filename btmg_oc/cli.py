"""The `btmg-oc` command line. Bad input prints one message and exits with status 2."""

from __future__ import annotations

import argparse
import os
import re
import sys
from collections.abc import Sequence

import numpy as np

from btmg_oc import __version__
from btmg_oc.errors import BtmgError, mask_secrets
from btmg_oc.limits import MAX_ITERATIONS, MAX_ROLLOUTS, MAX_VARIATIONS, MAX_WORKERS
from btmg_oc.rotations import rpy_to_matrix
from btmg_oc.validation import complete_assignments, parse_assignments, read_variation_rows


def _jsonable(value: object) -> object:
    """`value` with numpy scalars and arrays as plain numbers and lists, non-finite floats as
    None (strict JSON has no NaN or inf), paths as strings."""
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [_jsonable(v) for v in value.tolist()]
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        return float(value) if np.isfinite(value) else None
    if value is None or isinstance(value, str):
        return value
    return str(value)


def _print_json(data: dict) -> None:
    """The --json output: one JSON object on one line of stdout."""
    import json

    print(json.dumps(_jsonable(data), allow_nan=False))


def _progress(args: argparse.Namespace) -> bool:
    """Progress on stderr unless --quiet: bars on a terminal, else a line a minute from two
    minutes on (`btmg_oc.progress`)."""
    return not getattr(args, "quiet", False)


def _named(names: Sequence[str], values: np.ndarray) -> dict[str, float]:
    return {n: float(x) for n, x in zip(names, values)}


def _feasible_text(task, result) -> str:
    """ "yes", or "no: <which limit, by how much>"."""
    return "yes" if result.feasible else f"no: {task.infeasibility(result)}"


def _result_json(task, result) -> dict:
    """A scored episode (`TaskResult`) as the --json output of `episode` and `query --simulate`."""
    ep = result.episode
    data = {
        "episode": {
            "success": bool(ep.success),
            "failure_reason": ep.failure_reason,
            "detail": ep.detail,
            "finish_time_s": ep.finish_time,
            "wall_time_s": ep.wall_time,
        },
        "metrics": dict(result.metrics),
        "reward": result.reward,
        "feasible": bool(result.feasible),
        "infeasible_because": task.infeasibility(result),
    }
    if result.rollouts:
        data["rollouts"] = [
            {"reward": r.reward, "feasible": bool(r.feasible), "metrics": dict(r.metrics)} for r in result.rollouts
        ]
    return data


def _print_pose(label: str, translation: np.ndarray, rotation: np.ndarray) -> None:
    import pinocchio as pin

    rpy = pin.rpy.matrixToRpy(rotation)
    print(
        f"{label}: position [{translation[0]: .4f} {translation[1]: .4f} {translation[2]: .4f}] m, "
        f"rpy [{rpy[0]: .4f} {rpy[1]: .4f} {rpy[2]: .4f}] rad"
    )


def cmd_robot(args: argparse.Namespace) -> int:
    from btmg_oc.robot import load_robot

    if args.workspace:
        from btmg_oc.robot.workspace import tool_down_workspace

        robot = load_robot(args.robot, tool=None if args.tool == "none" else args.tool, base_position=args.base)
        space = tool_down_workspace(robot, heights=args.heights, step=args.step, attempts=args.attempts)
        print(space.summary())
        if args.map:
            print(space.maps())
        return 0
    robot = load_robot(args.robot, tool=None if args.tool == "none" else args.tool)
    total_mass = sum(inertia.mass for inertia in robot.model.inertias)
    print(f"{robot.name}: {robot.nq} joints, total mass {total_mass:.3f} kg")
    width = max(9, 1 + max(len(name) for name in robot.joint_names))
    print(f"{'joint':<{width}}{'lower deg':>10}{'upper deg':>10}{'vel deg/s':>10}{'torque N*m':>11}")
    lim = robot.limits
    for i, name in enumerate(robot.joint_names):
        print(
            f"{name:<{width}}{np.degrees(lim.lower[i]):>10.1f}{np.degrees(lim.upper[i]):>10.1f}"
            f"{np.degrees(lim.velocity[i]):>10.1f}{lim.effort[i]:>11.1f}"
        )
    zero = np.zeros(robot.nq)
    for frame in ("flange", "tcp"):
        pose = robot.frame_pose(zero, frame)
        _print_pose(f"{frame} at q = 0", pose.translation, pose.rotation)
    return 0


def cmd_ik(args: argparse.Namespace) -> int:
    from btmg_oc.robot import InverseKinematics, load_robot

    robot = load_robot(args.robot, tool=None if args.tool == "none" else args.tool)
    rotation: object = "down" if args.rpy is None else rpy_to_matrix(*map(float, args.rpy))
    ik = InverseKinematics(robot)
    result = ik.solve([args.x, args.y, args.z], rotation, q0=args.q0, seed=args.seed)
    print("q [rad]: " + " ".join(f"{v: .6f}" for v in result.q))
    pose = robot.frame_pose(result.q)
    _print_pose("tcp", pose.translation, pose.rotation)
    print(
        f"position error {result.position_error:.2e} m, orientation error {result.orientation_error:.2e} rad, "
        f"{result.attempts} start(s), {1e3 * result.solve_time:.1f} ms"
    )
    return 0


def cmd_study(args: argparse.Namespace) -> int:
    from btmg_oc.study.config import StudyConfig, load_config
    from btmg_oc.study.protocol import learned_curves_study, rewrite_report, run_study
    from btmg_oc.validation import check_output_folder

    config = load_config(args.config) if args.config else StudyConfig()
    if not args.report_only:
        check_output_folder(args.out, "--out")
    config, tasks = _study_tasks(args, config)
    if args.report_only:
        run = rewrite_report(args.out)
    elif args.learned_curve:
        run = learned_curves_study(config, args.out, progress=not args.quiet)
    else:
        added = tuple(m.strip() for m in args.add_methods.split(",") if m.strip()) if args.add_methods else None
        if args.add_methods is not None and not added:
            raise BtmgError("--add-methods: expected method names separated by commas, e.g. perf+3,perf+5,perf+10")
        run = run_study(
            config,
            args.out,
            workers=args.workers,
            scheduler=args.scheduler,
            progress=_progress(args),
            tasks=tasks,
            add_methods=added,
            campaigns_only=args.campaigns_only,
        )
    if args.campaigns_only:
        print(f"campaigns of the study in {args.out} done; run the same command without --campaigns-only to evaluate")
    elif run.episodes.empty:
        print(f"no episodes recorded in {args.out}")
    else:
        print((run.out / "table1.md").read_text())
        print((run.out / "timing.md").read_text())
        print(
            f"{len(run.episodes)} episodes in {run.out} ({run.wall_time:.0f} s): episodes.parquet/.csv, "
            "table1.md/.tex, differences.md, comparison.md, *_boxplots.png/.svg, timing.md/.csv, machine.json"
        )
    return 0


def _study_tasks(args: argparse.Namespace, config):
    """(config, task objects or None) for `study TASK [--robot R]`: a shipped task's name
    narrows the config's tasks; a task folder's path is studied as its task object, not
    looked up by name."""
    from btmg_oc.tasks.registry import available_tasks

    tasks = None
    if args.task != "all":
        if "/" in args.task:
            from btmg_oc.tasks import get_task

            tasks = [get_task(args.task)]
        elif args.task.partition("@")[0] in available_tasks():
            config = config.with_tasks((args.task,))
        else:
            raise BtmgError(f"task: expected one of {', '.join(available_tasks())} or all, got {args.task!r}")
    if args.robot is not None:
        if tasks is not None:
            raise BtmgError("--robot: a task folder is studied on the robot its config chooses; expected no --robot")
        config = config.with_robot(args.robot)
    return config, tasks


def cmd_demo(args: argparse.Namespace) -> int:
    from btmg_oc.study.demo import demo_settings_from_env, run_demo
    from btmg_oc.validation import check_output_folder

    if args.out is not None:
        check_output_folder(args.out, "--out")

    if not args.from_scratch and (args.train is not None or args.iterations is not None):
        raise BtmgError(
            "--train/--iterations: only with --from-scratch (the default demo uses the shipped 20 x 120 dataset)"
        )
    settings = demo_settings_from_env(
        task=_task_on_robot(args),
        from_scratch=args.from_scratch,
        n_train=args.train or 4,
        n_iterations=args.iterations or 25,
        n_test=args.test,
        seed=args.seed,
        out=args.out,
        workers=args.workers,
    )
    run_demo(settings, progress=_progress(args))
    return 0


def _task_on_robot(args: argparse.Namespace) -> str:
    """The task spec of `TASK --robot ROBOT`: "push@panda" (the bare task for no --robot)."""
    from btmg_oc.tasks.robot_setup import split_task_spec, task_spec

    if args.robot is not None and ("/" in args.task or os.sep in args.task):
        raise BtmgError(
            f"--robot {args.robot}: a task folder ({args.task!r}) runs on the robot its config.toml chooses "
            "(its top-level `robot` key); expected a task name with --robot"
        )
    name, robot = split_task_spec(args.task)
    if args.robot is not None and robot is not None and robot != args.robot:
        raise BtmgError(f"--robot {args.robot}: the task {args.task!r} already names the robot {robot!r}")
    return task_spec(name, args.robot or robot)


def _add_task_robot(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--robot", help="run on this robot of robots/ (iiwa14, panda); default: the task's first [robots.*] table"
    )


def cmd_task(args: argparse.Namespace) -> int:
    from btmg_oc.tasks import get_task

    if args.list or args.task is None:
        from btmg_oc.tasks.registry import ENTRY_POINT_GROUP, PROBLEMS_ENV, available_tasks, problem_folders

        print("tasks: " + ", ".join(available_tasks()))
        print("searched: " + ", ".join(str(f) for f in problem_folders()) + f", the {ENTRY_POINT_GROUP} entry points")
        print(f"(add folders with --problems-dir DIR or {PROBLEMS_ENV})")
        return 0
    task = get_task(_task_on_robot(args))
    if args.start_check is None:
        print(task.describe())
        return 0
    if args.start_check < 0:
        raise BtmgError(f"--start-check: expected a number of variations >= 0, got {args.start_check}")
    survey = task.evaluator.start_survey(args.start_check)
    n_corners = len(survey.variations) - args.start_check
    print(
        f"start of {task.spec} (joints {np.round(task.robot_start(), 4).tolist()} rad): the {n_corners} corners "
        f"of the variation box and {args.start_check} Latin-hypercube variations (seed 0)"
    )
    n = len(survey.variations)
    print(f"  starts inside the scene: {survey.n_in_collision} of {n} ({100.0 * survey.n_in_collision / n:.1f} %)")
    closest = survey.closest()
    if closest is None:
        print("  nothing in the scene for the robot to touch")
        return 0
    v, clearance = closest
    where = ", ".join(f"{name}={x:.4g}" for name, x in zip(task.variation_space.names, v))
    print(f"  closest: {clearance.describe()}, at {where}")
    return 1 if survey.n_in_collision else 0


def _rollouts(args: argparse.Namespace) -> dict[str, int]:
    """--rollouts K, checked, as keyword arguments of `Task.evaluate` (none for K = 1, so that
    a task overriding `evaluate` without rollouts runs as before)."""
    from btmg_oc.validation import check_rollouts

    k = check_rollouts(args.rollouts, "--rollouts")
    return {} if k == 1 else {"rollouts": k}


def _print_rollouts(result) -> None:
    if not result.rollouts:
        return
    print(f"{result.n_rollouts} rollouts (reward the mean, feasible only if every rollout is; metrics the means):")
    for i, r in enumerate(result.rollouts):
        err = r.metrics.get("position_error_m")
        extra = f", position error {1e3 * err:.2f} mm" if err is not None else ""
        print(f"  rollout {i}: reward {r.reward:.2f}, feasible {'yes' if r.feasible else 'no'}{extra}")


def cmd_episode(args: argparse.Namespace) -> int:
    from btmg_oc.tasks import get_task
    from btmg_oc.validation import check_record_path

    rollouts = _rollouts(args)
    check_record_path(args.record, "--record")  # before any simulation (Task.evaluate checks it too)
    task = get_task(_task_on_robot(args))
    v = complete_assignments(
        task.variation_space, parse_assignments(args.variation, "variation"), task.nominal_variation, "variation"
    )
    theta = complete_assignments(
        task.parameter_space, parse_assignments(args.theta, "theta"), task.reference_theta, "theta"
    )
    meshcat = None
    if args.meshcat:
        from pydrake.geometry import Meshcat

        meshcat = Meshcat()
        where = sys.stderr if args.json else sys.stdout  # --json: stdout holds the JSON object only
        print(f"Meshcat live view: {meshcat.web_url()} (the episode runs in real time)", file=where)
    result = task.evaluate(theta, v, seed=args.seed, shift=args.shift, record=args.record, meshcat=meshcat, **rollouts)
    if args.json:
        _print_json(
            {
                "task": task.spec,
                "task_id": task.identity.to_record(),
                "seed": args.seed,
                "shift": result.shift,
                "variation": _named(task.variation_space.names, result.variation),
                "theta": _named(task.parameter_space.names, result.theta),
                **_result_json(task, result),
                "record": args.record,
            }
        )
        return 0
    print(f"task {task.spec}, seed {args.seed}, shift {result.shift or 'none'}")
    print("variation: " + ", ".join(f"{n}={x:g}" for n, x in zip(task.variation_space.names, result.variation)))
    print("theta:     " + ", ".join(f"{n}={x:g}" for n, x in zip(task.parameter_space.names, result.theta)))
    ep = result.episode
    first = " (rollout 0)" if result.rollouts else ""
    print(
        f"episode{first}:{' ' if first else '   '}"
        f"{'success' if ep.success else 'failed (' + str(ep.failure_reason) + ')'}: "
        f"{ep.detail}; wall {ep.wall_time:.2f} s"
    )
    _print_rollouts(result)
    for name, value in result.metrics.items():
        print(f"  {name:<24} {value:.6g}")
    print(f"reward {result.reward:.2f}, feasible {_feasible_text(task, result)}")
    if args.record:
        print(f"recording written to {args.record}")
    return 0


def cmd_learn(args: argparse.Namespace) -> int:
    # Before the GP sampler loads torch: a second OpenMP thread here would busy a core that
    # the worker processes need (btmg_oc.learn.workers.one_thread_per_worker).
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    from btmg_oc.learn import BOSettings, run_campaign
    from btmg_oc.tasks import get_task

    rollouts = _rollouts(args).get("rollouts", 1)
    spec = _task_on_robot(args)
    task = get_task(spec)
    if args.variations_file:
        V = read_variation_rows(args.variations_file, task.variation_space.names, "--variations-file")
    else:
        V = task.sample_variations(args.variations, "lhs", seed=args.seed)
    executor = "dask" if (args.scheduler or args.dask) else ("serial" if args.workers == 1 else "local")
    settings = BOSettings(
        n_iterations=args.iterations,
        n_startup=args.startup,
        sampler=args.sampler,
        rollouts=rollouts,
        concurrent_trials=args.concurrent_trials,
    )
    result = run_campaign(
        spec,
        V,
        storage=args.storage,
        executor=executor,
        workers=args.workers,
        scheduler=args.scheduler,
        seed=args.seed,
        settings=settings,
        progress=_progress(args),
    )
    if args.json:
        _print_json(_campaign_json(args, task, result))
    else:
        _print_campaign(args, task, result)
    return 0


def _campaign_json(args: argparse.Namespace, task, result) -> dict:
    return {
        "task": result.task,  # the spec: "push@panda" with --robot panda
        "task_id": task.identity.to_record(),
        "storage": mask_secrets(str(args.storage)),
        "n_variations": len(result.variations),
        "n_iterations": args.iterations,
        "wall_time_s": result.wall_time,
        "studies": [
            {
                "study": r.study_name,
                "n_feasible": r.n_feasible,
                "n_trials": r.n_trials,
                "best_reward": r.best_reward,
                "best_feasible": bool(r.best_feasible),
                "best_theta": _named(task.parameter_space.names, r.best_theta),
            }
            for r in result.variations
        ],
    }


def _print_campaign(args: argparse.Namespace, task, result) -> None:
    print(
        f"{len(result.variations)} variations x {args.iterations} iterations in {result.wall_time:.1f} s "
        f"-> {mask_secrets(str(args.storage))}"
    )
    # The best θ, one column a parameter, headed by its name (and unit).
    names = task.parameter_space.names
    units = _theta_units(task)
    heads = [f"{n} ({units[n]})" if units.get(n) else n for n in names]
    widths = [max(len(h), 8) for h in heads]
    print(f"{'study':<16}{'feasible':>10}{'best reward':>14}  " + " ".join(h.rjust(w) for h, w in zip(heads, widths)))
    for r in result.variations:
        flag = "" if r.best_feasible else "  (none feasible)"
        print(
            f"{r.study_name:<16}{r.n_feasible:>6}/{r.n_trials:<4}{r.best_reward:>13.1f}  "
            + " ".join(f"{x:.4f}".rjust(w) for x, w in zip(r.best_theta, widths))
            + flag
        )


def cmd_dataset(args: argparse.Namespace) -> int:
    from btmg_oc.learn import Dataset
    from btmg_oc.validation import check_output_file

    if args.export:  # checked before the storage is read
        check_output_file(args.export, "--export", "a .parquet or .csv file path", suffixes=(".parquet", ".csv"))
    data = Dataset.from_storage(args.storage, task=args.task)
    summary = data.summary()
    if args.json:
        path = data.save(args.export) if args.export else None
        _print_json(
            {
                "task": data.task,
                "task_id": data.identity.to_record(),
                "n_evaluations": len(data.table),
                "n_variations": len(summary),
                "summary": summary.reset_index().to_dict(orient="records"),
                "export": None if path is None else str(path),
            }
        )
        return 0
    print(f"task {data.task}: {len(data.table)} evaluations over {len(summary)} variations")
    print(summary.to_string(float_format=lambda x: f"{x:.4g}"))
    if args.export:
        path = data.save(args.export)
        print(f"exported to {path}")
    return 0


def cmd_fit(args: argparse.Namespace) -> int:
    from pathlib import Path

    from btmg_oc.learn import Dataset
    from btmg_oc.learn.dataset import check_not_the_source
    from btmg_oc.perf import save_model
    from btmg_oc.perf.methods import CAMPAIGN_METHODS, fit_methods
    from btmg_oc.validation import check_output_file

    out = Path(args.out)  # checked before fitting, which takes a while
    if not out.parent.is_dir():
        raise BtmgError(
            f"--out: expected a model file path in an existing folder, got {args.out!r}: no folder {str(out.parent)!r}"
        )
    check_output_file(out, "--out", "a model file path in an existing folder")
    check_not_the_source(args.out, args.storage)
    data = Dataset.open(args.storage, task=args.task)
    # the recorded task on its robot, among the enabled sources (never a path from the file);
    # then its names, bounds, every θ and v inside them
    task = data.resolve_task()
    data.check_against(task)
    names = CAMPAIGN_METHODS if args.method == "all" else (args.method,)
    methods = fit_methods(data, names, units=_theta_units(task))
    save_model(methods, args.out)
    if args.json:
        _print_json(
            {
                "task": data.task,
                "task_id": data.identity.to_record(),
                "n_evaluations": len(data.table),
                "n_variations": len(set(data.table["variation_index"])),
                "fit_time_s": dict(methods.fit_times),
                "shared": dict(methods.shared),  # method -> the method whose fitted models it took
                "out": args.out,
            }
        )
        return 0
    print(f"task {data.task}: {len(data.table)} evaluations of {len(set(data.table['variation_index']))} variations")
    for name, seconds in methods.fit_times.items():
        print(f"  fitted {name:<12} in {seconds:.2f} s")
    for note in methods.notes():
        print(f"  note: {note}")
    print(f"saved to {args.out}")
    return 0


def _ipopt_options(pairs: Sequence[str]) -> dict[str, object]:
    """`name=value` pairs of IPOPT options: integers, then numbers, else strings."""
    out: dict[str, object] = {}
    for pair in pairs:
        name, sep, value = pair.partition("=")
        name, value = name.strip(), value.strip()
        if not sep or not name or not value:
            raise BtmgError(f"--ipopt-option: expected name=value (an IPOPT option, e.g. tol=1e-6), got {pair!r}")
        for kind in (int, float):
            try:
                out[name] = kind(value)
                break
            except ValueError:
                continue
        else:
            out[name] = value
    return out


def _theta_units(task) -> dict[str, str]:
    """θ's units by name (the task's parameter space)."""
    return {p.name: p.unit for p in task.parameter_space.extrinsic}


def _check_variation_names(names, given: dict) -> None:
    missing = [n for n in names if n not in given]
    unknown = [n for n in given if n not in names]
    if unknown or missing:
        raise BtmgError(
            f"--variation: expected values for {', '.join(names)}"
            + (f"; unknown {unknown[0]!r}" if unknown else f"; missing {missing[0]!r}")
        )


def cmd_query(args: argparse.Namespace) -> int:
    from btmg_oc.perf.methods import method_spec
    from btmg_oc.validation import check_record_path

    rollouts = _rollouts(args)
    check_record_path(args.record, "--record")
    methods, model, v = _load_query(args)
    simulate = args.simulate or args.record
    # The model's task on its robot where the query needs it: to simulate, before a PerF+K
    # query runs its trials, and for θ's units where the set does not hold them. A bare query
    # loads no task (nor the simulator behind it).
    needs_task = simulate or method_spec(args.method).robot_trials > 0 or not methods.units
    task = methods.resolve_task() if needs_task else None
    units = methods.units or _theta_units(task)
    q = model.query(v, **_query_options(args, model))
    result = task.evaluate(q.theta, v, seed=args.seed, record=args.record, **rollouts) if simulate else None
    if args.json:
        _print_json(_query_json(methods, model, units, task, v, q, result))
    else:
        _print_query(model, units, task, v, q, result)
    return 0


def _load_query(args: argparse.Namespace):
    """(the model file's methods, the method asked for, v (d_v,) in the model's order): what
    can be checked from the header is, before the model loads (seconds)."""
    from btmg_oc.perf.persistence import check_query, load_methods

    header = check_query(args.model, args.method, args.optimizer)
    spaces = header["spaces"] or {"variation": []}
    given = parse_assignments(args.variation, "variation")
    _check_variation_names([entry["name"] for entry in spaces["variation"]], given)
    methods = load_methods(args.model, methods=[args.method])  # only the one asked for is built
    model = methods.get(args.method)
    # the header's names, checked above against the model on loading
    return methods, model, np.array([given[n] for n in model.variation_names_])


def _query_options(args: argparse.Namespace, model) -> dict:
    kwargs = {"optimizer": args.optimizer} if args.optimizer else {}
    if args.ipopt_option:
        if (args.optimizer or getattr(model, "optimizer", None)) != "ipopt":
            raise BtmgError("--ipopt-option: only with --optimizer ipopt")
        kwargs["ipopt_options"] = _ipopt_options(args.ipopt_option)
    return kwargs


def _query_json(methods, model, units: dict, task, v: np.ndarray, q, result) -> dict:
    return {
        "task": methods.task_,
        "task_id": methods.task_identity().to_record(),
        "method": q.method,
        "variation": _named(model.variation_names_, v),
        "wall_time_s": q.wall_time,
        "theta": _named(model.theta_names_, q.theta),
        "units": {n: units.get(n, "") for n in model.theta_names_},
        "predicted_reward": q.predicted_reward,
        "predicted_feasible": None if q.predicted_feasible is None else bool(q.predicted_feasible),
        "simulated": None if result is None else _result_json(task, result),
    }


def _print_query(model, units: dict, task, v: np.ndarray, q, result) -> None:
    names = model.variation_names_
    print(
        f"{q.method}: theta for " + ", ".join(f"{n}={x:g}" for n, x in zip(names, v)) + f" ({1e3 * q.wall_time:.1f} ms)"
    )
    for n, x in zip(model.theta_names_, q.theta):
        print(f"  {n:<18} {x: .5f} {units.get(n, '')}")
    if q.predicted_reward is not None:
        print(
            f"predicted reward {q.predicted_reward:.2f}, predicted feasible {'yes' if q.predicted_feasible else 'no'}"
        )
    if q.predicted_feasible is False:
        print(
            "btmg-oc: warning: the model predicts this answer infeasible: no θ it trusts was found for this "
            "variation (it may lie outside the training variations); simulate it (--simulate) before use",
            file=sys.stderr,
        )
    if result is not None:
        print(
            f"simulated: {result.episode.detail}; reward {result.reward:.2f}, feasible {_feasible_text(task, result)}"
        )
        _print_rollouts(result)
        for name, value in result.metrics.items():
            print(f"  {name:<24} {value:.6g}")


# The largest counts a command takes: beyond them a run could not finish (and a typo of a
# few digits would otherwise start one).


def _integer(low: int, high: int | None = None, what: str = "an integer"):
    """An argparse type: an integer in [low, high]; argparse names the option and exits 2."""

    def parse(text: str) -> int:
        if high is None and what == "an integer" and low in (0, 1):
            expected = "a positive integer" if low == 1 else "a non-negative integer"
        else:
            expected = f"{what} >= {low}" if high is None else f"{what} in [{low}, {high}]"
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected {expected}, got {text!r}") from None
        if value < low or (high is not None and value > high):
            raise argparse.ArgumentTypeError(f"expected {expected}, got {value}")
        return value

    return parse


SEED = _integer(0, 2**32 - 1, "a seed (an integer)")
POSITIVE = _integer(1)
WORKERS = _integer(1, MAX_WORKERS, "a number of processes")


def _scheduler(text: str) -> str:
    """An argparse type: a Dask scheduler address, PROTOCOL://HOST:PORT."""
    if not re.fullmatch(r"(tcp|tls|ucx|ws|wss|inproc)://[^\s/:]+(:\d{1,5})?", text):
        raise argparse.ArgumentTypeError(f"expected a Dask scheduler address such as tcp://host:8786, got {text!r}")
    return text


_ROLLOUTS_HELP = (
    "rollout 0 as without, 1..K-1 with the task's start randomisation; mean reward, feasible only if all are "
    "(default 1)"
)


def _add_rollouts(parser: argparse.ArgumentParser, what: str) -> None:
    parser.add_argument(
        "--rollouts",
        type=_integer(1, MAX_ROLLOUTS),
        default=1,
        metavar="K",
        help=f"{what} over K rollouts: {_ROLLOUTS_HELP}",
    )


def _add_robot_and_tool(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--robot", default="iiwa14", help="a robot of robots/ (iiwa14, panda; default iiwa14)")
    parser.add_argument("--tool", default="peg45", help="a tool in robots/tools, or 'none'")


def _add_study(sub) -> None:
    """The `study` command."""

    study = sub.add_parser(
        "study", help="the paper's protocol: campaigns, methods, episodes, Table I, box plots, timing"
    )
    study.add_argument("task", help="a task name or task folder, or all (the config's tasks)")
    study.add_argument("--config", help="TOML or YAML study config (default: the paper's protocol, 5 x 20/20 x 120)")
    study.add_argument("--out", required=True, help="run folder; rerunning the same command continues it")
    study.add_argument(
        "--workers", type=WORKERS, help="campaign processes (default: the number of cores; 1 runs in this process)"
    )
    study.add_argument(
        "--scheduler", type=_scheduler, help="address of a Dask scheduler (tcp://host:8786) for the campaigns"
    )
    study.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_task_robot(study)
    study.add_argument(
        "--report-only",
        action="store_true",
        help="only rewrite the tables and plots from what --out holds (its machine.json, the study machine, is kept)",
    )
    study.add_argument(
        "--add-methods",
        metavar="M1,M2",
        help="add these methods (e.g. perf+3,perf+5,perf+10) to the study in --out and run only their "
        "episodes; the campaigns and the other methods' episodes are reused, study.json records the addition",
    )
    study.add_argument(
        "--campaigns-only",
        action="store_true",
        help="run only the BO campaigns (training and Learned's) of every repetition; the same command "
        "without it then fits, queries and simulates",
    )
    study.add_argument(
        "--learned-curve",
        action="store_true",
        help="simulate Learned's answer after 1..N trials (its incumbents, from learned.journal) in every "
        "setting for the study in --out; then trials.md and <task>_trials.png/.svg",
    )
    study.set_defaults(handler=cmd_study)


def _add_demo(sub) -> None:
    """The `demo` command."""
    demo = sub.add_parser(
        "demo",
        help="the main job: PerF and the baselines on the shipped obstacle campaign (query, simulate, table, plots)",
    )
    demo.add_argument(
        "--task",
        default="obstacle",
        help="a task name or folder (default obstacle, which ships a campaign; others need --from-scratch)",
    )
    demo.add_argument(
        "--from-scratch", action="store_true", help="learn the training variations by BO first, at a small scale"
    )
    demo.add_argument(
        "--train", type=_integer(1, MAX_VARIATIONS), help="with --from-scratch: training variations (default 4)"
    )
    demo.add_argument(
        "--iterations",
        type=_integer(1, MAX_ITERATIONS),
        help="with --from-scratch: BO trials per training variation (default 25)",
    )
    demo.add_argument(
        "--test", type=_integer(1, MAX_VARIATIONS), help="unseen test variations (default 20; 5 with --from-scratch)"
    )
    demo.add_argument("--seed", type=SEED, default=0)
    demo.add_argument("--workers", type=WORKERS, help="campaign processes (default 2)")
    demo.add_argument("--out", default="out/demo", help="run folder (default out/demo); rerunning resumes its campaign")
    demo.add_argument("--quiet", action="store_true")
    _add_task_robot(demo)
    demo.set_defaults(handler=cmd_demo)


def _add_robot(sub) -> None:
    """The `robot` command."""
    robot = sub.add_parser("robot", help="print a robot's joints, limits and frames, or its tool-down workspace")
    _add_robot_and_tool(robot)
    robot.add_argument(
        "--workspace",
        action="store_true",
        help="survey the TCP positions reachable with the tool down: an x-y grid per height, each point "
        "solved by the IK; prints the reachable x, y and radial ranges per height",
    )
    robot.add_argument(
        "--heights", type=float, nargs="+", default=[0.05, 0.15, 0.3], metavar="Z",
        help="with --workspace: TCP heights, world z (m; default 0.05 0.15 0.3)",
    )  # fmt: skip
    robot.add_argument("--step", type=float, default=0.1, help="with --workspace: grid spacing (m; default 0.1)")
    robot.add_argument("--attempts", type=POSITIVE, default=2, help="with --workspace: IK starts per point (default 2)")
    robot.add_argument(
        "--base", type=float, nargs=3, metavar=("X", "Y", "Z"), default=None,
        help="with --workspace: where the base stands, world (m; a task's [robots.NAME] base_position)",
    )  # fmt: skip
    robot.add_argument("--map", action="store_true", help="with --workspace: also print a map per height")
    robot.set_defaults(handler=cmd_robot)


def _add_ik(sub) -> None:
    """The `ik` command."""
    ik = sub.add_parser("ik", help="inverse kinematics for a TCP pose")
    # Three positionals, not one of nargs=3: argparse cannot print a tuple metavar's help.
    for axis in "xyz":
        ik.add_argument(axis, type=float, metavar=axis.upper(), help=f"TCP {axis} in world (m)")
    ik.add_argument(
        "--rpy", type=float, nargs=3, metavar=("R", "P", "Y"), help="TCP orientation (rad); default: tool down"
    )
    ik.add_argument("--q0", type=float, nargs="+", help="warm start (rad)")
    ik.add_argument("--seed", type=SEED, default=0)
    _add_robot_and_tool(ik)
    ik.set_defaults(handler=cmd_ik)


def _add_task(sub) -> None:
    """The `task` command."""
    task = sub.add_parser("task", help="print a task's variation and parameter spaces")
    task.add_argument("task", nargs="?", help="a task name or a task folder (none: list the tasks)")
    task.add_argument("--list", action="store_true", help="list the tasks found and where they were looked for")
    task.add_argument(
        "--start-check",
        type=int,
        nargs="?",
        const=200,
        metavar="N",
        help="check where the robot starts, nothing simulated: its closest approach to the scene's props "
        "and bodies at the corners of the variation box and at N Latin-hypercube variations (seed 0; "
        "default 200); exit status 1 when it starts inside one anywhere",
    )
    _add_task_robot(task)
    task.set_defaults(handler=cmd_task)


def _add_episode(sub) -> None:
    """The `episode` command."""
    episode = sub.add_parser("episode", help="run one episode of a task and print its metrics")
    episode.add_argument("task", help="a task name (`btmg-oc task --list`) or a task folder")
    episode.add_argument(
        "--variation",
        nargs="+",
        action="extend",
        metavar="NAME=VALUE",
        help="variation entries (default: the nominal variation)",
    )
    episode.add_argument(
        "--theta",
        nargs="+",
        action="extend",
        metavar="NAME=VALUE",
        help="parameter entries (default: the reference theta)",
    )
    episode.add_argument("--seed", type=SEED, default=0)
    episode.add_argument("--shift", choices=("reality",), help="the shifted simulation")
    episode.add_argument("--record", metavar="FILE.html", help="write a Meshcat recording")
    episode.add_argument("--meshcat", action="store_true", help="live view in Meshcat (real time)")
    _add_rollouts(episode, "score θ (rollout 0 is shown/recorded)")
    _add_task_robot(episode)
    episode.set_defaults(handler=cmd_episode)


def _add_learn(sub) -> None:
    """The `learn` command."""
    learn = sub.add_parser("learn", help="learn θ for training variations by constrained BO (a campaign)")
    learn.add_argument("task", help="a task name (`btmg-oc task --list`) or a task folder")
    group = learn.add_mutually_exclusive_group(required=True)
    group.add_argument(
        "--variations",
        type=_integer(1, MAX_VARIATIONS),
        help="number of variations, drawn by Latin hypercube sampling with --seed",
    )
    group.add_argument("--variations-file", help="CSV (columns: the variation names) or JSON list of variations")
    learn.add_argument(
        "--iterations", type=_integer(1, MAX_ITERATIONS), default=120, help="BO iterations per variation (default 120)"
    )
    learn.add_argument(
        "--storage", required=True, help="journal file path, or an Optuna RDB URL (sqlite:///..., postgresql://...)"
    )
    learn.add_argument(
        "--workers", type=WORKERS, help="worker processes (default: the number of cores; 1 runs in this process)"
    )
    learn.add_argument("--scheduler", type=_scheduler, help="address of a Dask scheduler (tcp://host:8786)")
    learn.add_argument(
        "--dask", action="store_true", help="run on an in-process Dask LocalCluster of --workers processes"
    )
    learn.add_argument("--seed", type=SEED, default=0)
    learn.add_argument(
        "--startup",
        type=_integer(1, MAX_ITERATIONS),
        default=10,
        help="random start-up trials per variation (default 10)",
    )
    learn.add_argument(
        "--sampler",
        choices=("gp-numpy", "gp", "tpe", "random"),
        default="gp-numpy",
        help="gp-numpy: the GP sampler on Optuna's public API (default); gp: Optuna's GPSampler at its own settings",
    )
    _add_rollouts(learn, "score each trial's θ")
    learn.add_argument(
        "--concurrent-trials",
        type=WORKERS,
        default=1,
        metavar="Q",
        help="trials of one variation run at once, each episode in its own process, the GP sampler "
        "treating the running ones as pending (default 1; for fewer variations than cores; "
        "--workers then defaults to cores // Q)",
    )
    learn.add_argument("--quiet", action="store_true", help="no progress bars")
    _add_task_robot(learn)
    learn.set_defaults(handler=cmd_learn)


def _add_dataset(sub) -> None:
    """The `dataset` command."""
    dataset = sub.add_parser("dataset", help="summarise a campaign's storage; export the datasets K, E, T")
    dataset.add_argument("storage", help="journal file path or Optuna RDB URL")
    dataset.add_argument("--task", help="the task, when the storage holds several")
    dataset.add_argument("--export", metavar="FILE.parquet|FILE.csv", help="write every evaluation to this file")
    dataset.set_defaults(handler=cmd_dataset)


def _add_fit(sub) -> None:
    """The `fit` command."""
    from btmg_oc.perf.methods import METHOD_NAMES

    fit = sub.add_parser("fit", help="fit PerF and the baselines on a campaign's evaluations")
    fit.add_argument("storage", help="journal file, Optuna RDB URL, or an exported .parquet/.csv dataset")
    fit.add_argument("--out", required=True, metavar="MODEL", help="file for the fitted methods")
    fit.add_argument("--method", choices=(*METHOD_NAMES, "all"), default="all")
    fit.add_argument("--task", help="the task, when the storage holds several")
    fit.set_defaults(handler=cmd_fit)


def _add_query(sub) -> None:
    """The `query` command."""
    from btmg_oc.perf.methods import METHOD_NAMES

    query = sub.add_parser("query", help="θ̂ for a new variation from a fitted model")
    query.add_argument("model", help="a file written by `btmg-oc fit`")
    query.add_argument("--variation", nargs="+", action="extend", required=True, metavar="NAME=VALUE")
    query.add_argument("--method", choices=METHOD_NAMES, default="perf")
    query.add_argument(
        "--optimizer",
        choices=("lbfgs", "ipopt"),
        help="for perf methods; ipopt in paper mode maximises the capped reward estimate subject to the SVM margin "
        "(the binary penalty's smooth form); the answer's label says what was solved",
    )
    query.add_argument(
        "--ipopt-option",
        action="append",
        metavar="NAME=VALUE",
        help="an IPOPT option for --optimizer ipopt (repeatable), e.g. tol=1e-6 or hessian_approximation=exact",
    )
    query.add_argument("--simulate", action="store_true", help="also simulate θ̂ and print the metrics")
    query.add_argument("--record", metavar="FILE.html", help="simulate and write a Meshcat recording")
    query.add_argument("--seed", type=SEED, default=0)
    _add_rollouts(query, "with --simulate: score θ̂")
    query.set_defaults(handler=cmd_query)


def cmd_tree_export(args: argparse.Namespace) -> int:
    from btmg_oc.bt import write_tree
    from btmg_oc.tasks import contract, get_task
    from btmg_oc.validation import check_output_file

    if args.out:  # checked before the task is loaded
        check_output_file(args.out, "--out", "a file path for the tree (FILE.xml, in a folder)")
    task = get_task(args.task)
    v = complete_assignments(
        task.variation_space, parse_assignments(args.variation, "variation"), task.nominal_variation, "variation"
    )
    theta = complete_assignments(
        task.parameter_space, parse_assignments(args.theta, "theta"), task.reference_theta, "theta"
    )
    inline = args.inline or bool(args.theta) or bool(args.variation)
    tree = contract.tree_of(task, task.check_theta(theta), task.check_variation(v))
    what = "with the blackboard's values written in" if inline else "blackboard entries as {references}"
    comment = [
        f"btmg-oc tree export {task.name}: BehaviorTree.CPP v4, {what}.",
        "theta: " + ", ".join(f"{n}={x:g}" for n, x in zip(task.parameter_space.names, theta)),
        "variation: " + ", ".join(f"{n}={x:g}" for n, x in zip(task.variation_space.names, v)),
    ]
    text = write_tree(tree, args.out, inline=inline, comment=comment)
    if args.out:
        print(f"tree of task {task.name} written to {args.out} (BehaviorTree.CPP v4 with <TreeNodesModel>)")
    else:
        sys.stdout.write(text)
    return 0


def cmd_tree_header(args: argparse.Namespace) -> int:
    from btmg_oc.bt import default_registry
    from btmg_oc.bt.cpp_header import cpp_header, registered_node_types
    from btmg_oc.bt.xml_writer import model_node_types
    from btmg_oc.files import atomic_write_text
    from btmg_oc.tasks import contract, get_task
    from btmg_oc.validation import check_output_file

    out = None
    if args.out:  # checked before the task is loaded
        out = check_output_file(args.out, "--out", "a file path for the header (FILE.hpp, in a folder)")
    types = registered_node_types(default_registry())
    what, command = "every btmg-oc node type", "btmg-oc tree header"
    if args.task:
        task = get_task(args.task)
        types = model_node_types(contract.tree_of(task, task.reference_theta, task.nominal_variation))
        what, command = f"the node types of task {task.spec}'s tree", f"{command} {task.spec}"
    comment = [
        f"{command} (btmg-oc {__version__}): BehaviorTree.CPP v4 declarations of {what}.",
        "Generated from the node classes' ports: regenerate it rather than edit it.",
    ]
    text = cpp_header(types, comment=comment)
    if out is None:
        sys.stdout.write(text)
        return 0
    out.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out, text)
    print(f"C++ header of {what} ({len(types)}) written to {args.out} (BehaviorTree.CPP v4)")
    return 0


def _add_tree(sub) -> list[argparse.ArgumentParser]:
    """The `tree` command (`tree export`, `tree header`); returns its actions' parsers."""
    tree = sub.add_parser(
        "tree",
        help="a task's behavior tree: `tree export TASK` writes BehaviorTree.CPP v4 XML, `tree header` its C++ nodes",
    )
    actions = tree.add_subparsers(dest="tree_command", metavar="ACTION", required=True)
    export = actions.add_parser(
        "export", help="write the task's tree as BehaviorTree.CPP v4 XML with a <TreeNodesModel> (Groot2 opens it)"
    )
    export.add_argument("task", help="a task name or task folder")
    export.add_argument(
        "--theta",
        nargs="+",
        action="extend",
        metavar="NAME=VALUE",
        help="parameter entries (default: the reference theta); writes the bound values into the XML",
    )
    export.add_argument(
        "--variation",
        nargs="+",
        action="extend",
        metavar="NAME=VALUE",
        help="variation entries (default: the nominal variation)",
    )
    export.add_argument(
        "--inline",
        action="store_true",
        help="write the blackboard's values instead of {references} (implied by --theta)",
    )
    export.add_argument("--out", metavar="FILE.xml", help="write to this file (default: stdout)")
    export.set_defaults(handler=cmd_tree_export)
    header = actions.add_parser(
        "header",
        help="write a C++ header for BehaviorTree.CPP v4: the node classes with their providedPorts() and "
        "registerBtmgNodes(); a BT.CPP user defines their tick methods",
    )
    header.add_argument(
        "task", nargs="?", help="declare the node types this task's tree uses (default: every btmg-oc node type)"
    )
    header.add_argument("--out", metavar="FILE.hpp", help="write to this file (default: stdout)")
    header.set_defaults(handler=cmd_tree_header)
    return [export, header]


# The commands that print one JSON object with --json.
JSON_COMMANDS = ("episode", "query", "fit", "dataset", "learn")
_PROBLEMS_HELP = "a folder of task folders, searched before the shipped problems/ (repeatable; also $BTMG_PROBLEMS)"


_COMMANDS = (
    _add_study,
    _add_demo,
    _add_robot,
    _add_ik,
    _add_task,
    _add_episode,
    _add_learn,
    _add_dataset,
    _add_fit,
    _add_query,
    _add_tree,
)


class _StoreOnce(argparse.Action):
    """argparse's plain store, refusing an option given twice (`--seed 1 ... --seed 2` would
    otherwise run seed 2 without a word). Options that collect (`--variation`, `--problems-dir`)
    merge their repeats instead."""

    def __call__(self, parser, namespace, values, option_string=None):
        given = namespace.__dict__.setdefault("_given", set())
        if option_string is not None and self.dest in given:
            parser.error(f"{'/'.join(self.option_strings)}: given more than once; give it once")
        given.add(self.dest)
        setattr(namespace, self.dest, values)


class _Parser(argparse.ArgumentParser):
    """The parser of every command: a single-valued option may be given once."""

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.register("action", None, _StoreOnce)
        self.register("action", "store", _StoreOnce)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="btmg-oc",
        description="Behavior Trees and Motion Generators: learn, adapt (PerF) and simulate robot skills.",
    )
    parser.add_argument("--version", action="version", version=f"btmg-oc {__version__}")
    parser.add_argument(
        "-v",
        "--verbose",
        action="store_true",
        help="show the libraries' details btmg-oc quiets: Optuna's log, scikit-learn's warnings, Drake's messages",
    )
    parser.add_argument(
        "--problems-dir", action="append", metavar="DIR", dest="problems_dir_first", help=_PROBLEMS_HELP
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for add in _COMMANDS:
        # a command with actions of its own (`tree export`) returns their parsers
        actions = add(sub) or []
        name, command = list(sub.choices.items())[-1]
        # after the command too (and after a command's action); main() joins these to the ones
        # given before the command
        for target in [command, *actions]:
            target.add_argument(
                "--problems-dir",
                action="append",
                metavar="DIR",
                dest="problems_dir",
                default=argparse.SUPPRESS,
                help=_PROBLEMS_HELP,
            )
        if name in JSON_COMMANDS:
            command.add_argument(
                "--json", action="store_true", help="print one JSON object on stdout (what the text shows)"
            )
    return parser


# What a user can do about a fault of the machine (errno -> advice); anything else is exit 1.
_USER_FAULTS = {
    "ENOSPC": "free some space",
    "EDQUOT": "free some space (a disk quota)",
    "EFBIG": "raise the file-size limit (ulimit -f)",
    "EROFS": "use a writable place (a read-only file system)",
    "EACCES": "fix the permissions",
    "EPERM": "fix the permissions",
}


def _os_fault(exc: OSError, target: object = None) -> tuple[str, int]:
    """(message, exit status) of a fault: the file (the error's, else `target`, what the command
    writes), what went wrong and what to do; 2 where the user can fix it (a disk, a limit,
    permissions), else 1."""
    import errno

    name = errno.errorcode.get(exc.errno or 0, "")
    where = f"{exc.filename}: " if exc.filename else (f"writing {str(target)!r}: " if target else "")
    advice = _USER_FAULTS.get(name)
    text = f"{where}{exc.strerror or exc}"
    if advice:
        return f"{text}; {advice} and rerun the same command to resume", 2
    return f"{text} ({name or 'OSError'})", 1


def _fault(args: argparse.Namespace, message: str, status: int) -> int:
    """One line for a fault that stopped the command (what finished is stored); returns the
    exit status: 2 when the user can fix it (a disk, a limit, a server), else 1."""
    message = mask_secrets(message)
    print(f"btmg-oc: error: {message}", file=sys.stderr)
    if getattr(args, "json", False):
        _print_json({"error": message, "exit_status": status})
    return status


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)  # --version and --help end here, before the tasks load
    if getattr(args, "handler", None) is None:
        parser.print_help()
        return 0
    from btmg_oc.tasks.registry import problems_dirs_enabled

    if args.verbose:
        from btmg_oc.logs import ask_for_details

        ask_for_details()
    try:
        dirs = (getattr(args, "problems_dir_first", None) or []) + (getattr(args, "problems_dir", None) or [])
        with problems_dirs_enabled(dirs, "--problems-dir"):
            return int(args.handler(args))
    except BtmgError as exc:
        print(f"btmg-oc: error: {exc}", file=sys.stderr)
        if getattr(args, "json", False):  # a script reading stdout learns what went wrong too
            _print_json({"error": str(exc), "exit_status": 2})
        return 2
    except KeyboardInterrupt:  # Ctrl-C: what finished is stored, and the same command resumes
        print("btmg-oc: interrupted; rerun the same command to resume", file=sys.stderr)
        return 130
    except BrokenPipeError:  # output piped into `head` and the like
        sys.stderr.close()
        return 0
    except OSError as exc:  # a fault of the machine (a full disk, a file-size limit), raised deep in a library
        return _fault(args, *_os_fault(exc, getattr(args, "storage", None) or getattr(args, "out", None)))
    except Exception as exc:
        from btmg_oc.learn.storage import StorageFailure, is_storage_error, storage_failure

        if isinstance(exc, StorageFailure):  # raised in a campaign's worker, its cause named there
            return _fault(args, exc.message(getattr(args, "storage", None)), 2)
        if not is_storage_error(exc):
            raise
        return _fault(args, storage_failure(exc).message(getattr(args, "storage", None)), 2)


if __name__ == "__main__":
    sys.exit(main())
