"""The learning pipeline: sampler overhead per iteration, one variation at 120 iterations per
task (simulation included), campaign throughput on 1 and 2 workers, and BO against random
search with the same budget on obstacle variations.

The GP sampler appears twice, side by side in one run: "gp-numpy", the default (our sampler
on Optuna's public API: kernel fits warm-started from the previous evaluation's, 512
preliminary acquisition samples, 5 local searches), and "optuna" (Optuna's GPSampler at its
own settings: cold fits, 2048 and 10): its time per trial on a cheap objective, and, on 5
obstacle variations at 120 trials, the best feasible reward after 30, 60 and 120 trials and
the sampler's share of each trial's wall time (the episode is the rest).

`--concurrent [--task NAME --variations N]`: one study's trials two at a time
(`BOSettings.concurrent_trials=2`) against one at a time, on the same variations (LHS seed 11;
obstacle and 5 by default), each run back to back: wall time per variation and its ratio, with
the episode processes started once and kept across the studies (as a campaign keeps them) and
with each study starting its own (their start-up in its wall time), best feasible reward after
30, 60 and 120 trials,
the sampler's share of a sequential trial, two sequential studies at once on 2 processes (the
machine's ceiling for any 2-process speed-up); for obstacle also the CPU time of one GP ask
with a trial running, Optuna's q-batch acquisition against the believer that
`learn_variation` uses, beside an ask with none."""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np
import optuna
from optuna.distributions import FloatDistribution
from optuna.trial import TrialState

from benchmarks.harness import Figure, samples_figure
from btmg_oc.learn import BOSettings, Dataset, learn_variation, open_storage, run_campaign
from btmg_oc.learn.bo import believer_ask, fitted_kernels, make_sampler
from btmg_oc.learn.workers import episode_pool, one_thread_per_worker
from btmg_oc.tasks import get_task
from btmg_oc.tasks.registry import task_ref

#: The default GP sampler (`btmg_oc.learn.gp_sampler`) and Optuna's GPSampler at its own settings.
GP_VARIANTS = {"gp-numpy": {}, "optuna": {"sampler": "gp"}}


def _tell_cheap(study: optuna.Study, trial: optuna.trial.Trial, rng: np.random.Generator) -> None:
    """Score `trial` on the cheap constrained 6-D objective (feasible where x0 <= 0.8)."""
    x = np.array(list(trial.params.values()))
    trial.set_constraint("feasibility", float(x[0] - 0.8))
    study.tell(trial, float(-np.sum((x - 0.4) ** 2) + 0.01 * rng.standard_normal()))


def _sampler_overhead(n_trials: int, settings: BOSettings) -> np.ndarray:
    """Seconds per ask+tell of the GP sampler on a cheap 6-D objective, per iteration (a new
    sampler per ask, warm-started as `learn_variation` does when the settings say so)."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize")
    dist = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(6)}
    rng = np.random.default_rng(0)
    times = []
    kernels = None
    for k in range(n_trials):
        t0 = time.perf_counter()
        study.sampler = make_sampler(settings, k, kernels if settings.gp_warm_start else None)
        trial = study.ask(dist)
        kernels = fitted_kernels(study.sampler) or kernels
        _tell_cheap(study, trial, rng)
        times.append(time.perf_counter() - t0)
    return np.array(times)


def storage_rows(n_trials: int = 60) -> list[Figure]:
    """Wall ms per trial of the storage alone (ask with 6 float parameters, 5 user attributes,
    tell; a random sampler), Optuna's journal file backend (an fsync per record) against
    `open_storage`'s journal (one per finished trial), interleaved trial by trial in one folder."""
    from optuna.storages import JournalStorage
    from optuna.storages.journal import JournalFileBackend, JournalFileOpenLock

    optuna.logging.set_verbosity(optuna.logging.ERROR)
    dist = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(6)}
    with tempfile.TemporaryDirectory() as tmp:
        optuna_path = str(Path(tmp) / "optuna.journal")
        storages = {
            "Optuna's file backend": JournalStorage(
                JournalFileBackend(optuna_path, lock_obj=JournalFileOpenLock(optuna_path))
            ),
            "open_storage (synced per finished trial)": open_storage(Path(tmp) / "ours.journal"),
        }
        studies = {
            label: optuna.create_study(storage=st, direction="maximize", sampler=optuna.samplers.RandomSampler(0))
            for label, st in storages.items()
        }
        times: dict[str, list[float]] = {label: [] for label in studies}
        for _ in range(n_trials):
            for label, study in studies.items():
                t0 = time.perf_counter()
                trial = study.ask(dist)
                for a in range(5):
                    trial.set_user_attr(f"a{a}", a)
                study.tell(trial, 1.0)
                times[label].append(time.perf_counter() - t0)
    return [
        samples_figure("learn", f"journal storage per trial, {label}", 1e3 * np.array(t), "ms")
        for label, t in times.items()
    ]


def bo_runs(
    settings: BOSettings, n_variations: int = 5, n_trials: int = 120, task_name: str = "obstacle"
) -> dict[str, np.ndarray]:
    """Constrained BO on `n_variations` variations of `task_name` (LHS seed 11; seed i for the i-th):
    per variation and trial, reward where feasible (-inf otherwise), the episode's wall time
    and the rest of the trial's wall time (sampler, tell, storage), in s. One BLAS and one
    torch thread, as in a campaign's workers."""
    one_thread_per_worker()  # as the campaign's worker processes run
    task = get_task(task_name)
    V = task.sample_variations(n_variations, "lhs", seed=11)
    best, episode, rest = [], [], []
    for i, v in enumerate(V):
        storage = open_storage(Path(tempfile.mkdtemp()) / "bo.journal")
        stamps = [time.perf_counter()]
        learn_variation(
            task,
            v,
            seed=i,
            storage=storage,
            settings=settings,
            on_trial=lambda t, s=stamps: s.append(time.perf_counter()),
        )
        table = Dataset.from_storage(storage).table.sort_values("trial_index")
        best.append(np.where(table["feasible"], table["reward"], -np.inf))
        wall = np.diff(stamps)
        episode.append(table["wall_time_s"].to_numpy())
        rest.append(wall - episode[-1])
    return {"reward": np.array(best), "episode": np.array(episode), "rest": np.array(rest)}


def _cheap_study(n_done: int, seed: int) -> tuple[optuna.Study, dict]:
    """A study of `n_done` finished trials of the cheap constrained 6-D objective (random θ)."""
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    study = optuna.create_study(direction="maximize", sampler=optuna.samplers.RandomSampler(seed))
    dist = {f"x{i}": FloatDistribution(0.0, 1.0) for i in range(6)}
    rng = np.random.default_rng(seed)
    for _ in range(n_done):
        trial = study.ask(dist)
        _tell_cheap(study, trial, rng)
    return study, dist


def pending_ask_rows(points=(30, 60, 110), repeat: int = 5) -> list[Figure]:
    """CPU ms of one GP ask (a new sampler, cold kernel fits) after n finished trials with one
    trial running: Optuna's q-batch acquisition (the running trial seen as running), the
    believer of `learn_variation`, and no trial running (what a sequential study pays); all
    with Optuna's GPSampler, whose q-batch acquisition this compares against."""
    one_thread_per_worker()
    out = []
    settings = BOSettings(sampler="gp")
    warm, dist = _cheap_study(20, 99)  # the first ask of a process pays torch's start-up
    warm.sampler = make_sampler(settings, 0)
    warm.ask(dist)
    for n in points:
        cpu: dict[str, list[float]] = {"none running": [], "Optuna q-batch": [], "believer": []}
        for r in range(repeat):
            study, dist = _cheap_study(n, r)
            running = study.ask(dist)  # its θ drawn at random, left running
            finished = [t for t in study.get_trials() if t.state == TrialState.COMPLETE]
            for mode in cpu:
                sampler = make_sampler(settings, 100 + r)
                if mode == "believer":  # asks a copy of the study: the copy is part of its cost
                    t0 = time.process_time()
                    believer_ask(study, sampler, dist, settings.n_startup)
                else:
                    probe = optuna.create_study(direction="maximize", sampler=sampler)
                    probe.add_trials(finished)
                    if mode == "Optuna q-batch":
                        probe.add_trial(
                            optuna.trial.create_trial(
                                params=running.params, distributions=dist, state=TrialState.RUNNING
                            )
                        )
                    t0 = time.process_time()
                    probe.ask(dist)
                cpu[mode].append(time.process_time() - t0)
        for mode, t in cpu.items():
            out.append(
                samples_figure(
                    "learn", f"GP ask with one trial running, {n} finished, {mode}", 1e3 * np.array(t), "ms CPU"
                )
            )
    return out


def _sequential_wall(task: str, v: np.ndarray, seed: int, n_trials: int) -> float:
    """Wall time (s) of one sequential study on variation v (in a worker process)."""
    storage = open_storage(Path(tempfile.mkdtemp()) / "bo.journal")
    t0 = time.perf_counter()
    learn_variation(get_task(task), v, BOSettings(n_iterations=n_trials), seed=seed, storage=storage)
    return time.perf_counter() - t0


def _warm_worker(name: str) -> None:
    task = get_task(name)
    task.evaluate(task.reference_theta, task.nominal_variation)
    time.sleep(0.5)  # so that the other call goes to the other process


def _sleep_half(_: int) -> None:
    time.sleep(0.5)  # an episode process busy, so that the next call goes to another


def concurrent_rows(
    n_variations: int = 5, n_trials: int = 120, q: int = 2, task_name: str = "obstacle"
) -> list[Figure]:
    """One study's trials q at a time against one at a time on the `bo_runs` variations, each
    pair back to back: wall time per variation and its ratio, best feasible reward after 30, 60
    and 120 trials. Beside it, what the machine gives two processes: two sequential studies
    (variations 0 and 1, 2 and 3) run at once on 2 processes against one after the other, the
    ceiling of any 2-process speed-up of this work here."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    one_thread_per_worker()
    task = get_task(task_name)
    V = task.sample_variations(n_variations, "lhs", seed=11)
    # "kept": the episode processes started once and kept across the studies, as a campaign
    # does; "own": each study starts its own (the seconds of starting them and loading Drake
    # counted in its wall time).
    modes = {"one at a time": (1, False), f"{q} at a time": (q, True), f"{q} at a time, own processes": (q, False)}
    walls: dict[str, list[float]] = {m: [] for m in modes}
    best: dict[str, list[np.ndarray]] = {m: [] for m in modes}
    episode, rest = [], []  # one at a time: per trial, the episode and the rest (sampler, tell)
    with episode_pool(task_ref(task), q) as kept:
        list(kept.map(_sleep_half, range(q)))  # every process up, its task loaded, before any clock starts
        for i, v in enumerate(V):
            for mode, (c, keep) in modes.items():
                storage = open_storage(Path(tempfile.mkdtemp()) / "bo.journal")
                t0 = time.perf_counter()
                stamps = [t0]
                learn_variation(
                    task,
                    v,
                    BOSettings(n_iterations=n_trials, concurrent_trials=c),
                    seed=i,
                    storage=storage,
                    on_trial=lambda _t, s=stamps: s.append(time.perf_counter()),
                    episodes=kept if keep else None,
                )
                walls[mode].append(time.perf_counter() - t0)
                table = Dataset.from_storage(storage).table.sort_values("trial_index")
                best[mode].append(np.where(table["feasible"], table["reward"], -np.inf))
                if c == 1:
                    episode.append(table["wall_time_s"].to_numpy())
                    rest.append(np.diff(stamps) - episode[-1])
    out = _share_rows("gp-numpy", {"episode": np.array(episode), "rest": np.array(rest)}, task_name)
    for mode in modes:
        if mode.endswith("own processes"):  # the same trials as with kept ones (the schedule is fixed)
            continue
        out += _quality_rows(f"gp {mode}", {"reward": np.array(best[mode])})
    for mode in modes:
        out.append(
            samples_figure("learn", f"{task_name} BO, {n_trials} trials of one variation, {mode}", walls[mode], "s")
        )
    for mode, note in ((f"{q} at a time", "budget >= 1.6x"), (f"{q} at a time, own processes", "")):
        ratio = np.array(walls["one at a time"]) / np.array(walls[mode])
        label = f"speed-up of {mode} (wall time ratio)"
        out.append(samples_figure("learn", label, ratio, "x", note=note))
    ceiling = []
    with ProcessPoolExecutor(2, mp_context=get_context("spawn"), initializer=one_thread_per_worker) as pool:
        list(pool.map(_warm_worker, [task_name] * 2))  # both processes up, Drake loaded, before the clock starts
        for a in range(0, n_variations - 1, 2):
            t0 = time.perf_counter()
            list(pool.map(_sequential_wall, [task_name] * 2, V[a : a + 2], [a, a + 1], [n_trials] * 2))
            ceiling.append((walls["one at a time"][a] + walls["one at a time"][a + 1]) / (time.perf_counter() - t0))
    out.append(
        samples_figure(
            "learn",
            "two sequential studies at once on 2 processes against one after the other (the 2-process ceiling)",
            ceiling,
            "x",
        )
    )
    return out


def _quality_rows(label: str, runs: dict[str, np.ndarray], checkpoints=(30, 60, 120)) -> list[Figure]:
    out = []
    n = runs["reward"].shape[0]
    for k in checkpoints:
        col = np.max(runs["reward"][:, :k], axis=1)
        finite = col[np.isfinite(col)]
        med = float(np.median(finite)) if finite.size else float("nan")
        out.append(
            Figure(
                "learn",
                f"best feasible reward after {k} trials, {label}",
                med,
                float(np.percentile(finite, 25)) if finite.size else med,
                float(np.percentile(finite, 75)) if finite.size else med,
                "reward",
                len(col),
                f"{finite.size}/{n} variations with a feasible trial",
            )
        )
    return out


def _share_rows(label: str, runs: dict[str, np.ndarray], task: str = "obstacle") -> list[Figure]:
    """The sampler's time per trial and its share of the trial's wall time, trials 60-120."""
    rest, episode = runs["rest"][:, 60:120].ravel(), runs["episode"][:, 60:120].ravel()
    return [
        samples_figure("learn", f"{task} BO, sampler + tell per trial, trials 60-120, {label}", 1e3 * rest, "ms"),
        samples_figure("learn", f"{task} BO, episode per trial, trials 60-120, {label}", 1e3 * episode, "ms"),
        samples_figure(
            "learn",
            f"{task} BO, sampler share of a trial's wall time, trials 60-120, {label}",
            100 * rest / (rest + episode),
            "%",
            note="budget <= 25 %",
        ),
    ]


#: The committed study whose recorded wall times the study rows read.
STUDY_RUN = Path(__file__).resolve().parents[1] / "docs" / "results"


def study_rows(run: Path = STUDY_RUN) -> list[Figure]:
    """Per task: the study's wall time per repetition, the sum of what the repetition's records
    hold (BO on the training variations, the methods' fits, Learned's BO on the test
    variations, the PerF queries, the evaluation episodes), as if run on one worker. Read from
    a run folder (`btmg-oc study ... --out`), nothing rerun."""
    import json

    out = []
    for task_dir in sorted(p for p in run.iterdir() if p.is_dir() and list(p.glob("rep*/bo_train.json"))):
        totals, parts = [], {"BO training": [], "fits": [], "Learned BO": [], "queries": [], "episodes": []}
        for rep in sorted(task_dir.glob("rep*")):
            fit = json.loads((rep / "fit.json").read_text())["fit_time_s"]
            # perf-smooth reuses perf's fit (the same recorded time): counted once.
            fits = sum({round(t, 9) for t in fit.values()})
            rows = [json.loads(line) for line in (rep / "episodes.jsonl").read_text().splitlines() if line]
            values = {
                "BO training": sum(json.loads((rep / "bo_train.json").read_text()).values()),
                "fits": fits,
                "Learned BO": sum(json.loads((rep / "bo_learned.json").read_text()).values()),
                "queries": sum(
                    r["query_time_s"] for r in rows if r["method"] != "learned" and r["setting"] == "nominal"
                ),
                "episodes": sum(r["episode_wall_time_s"] for r in rows),
            }
            for key, value in values.items():
                parts[key].append(value)
            totals.append(sum(values.values()))
        split = ", ".join(f"{k} {np.median(v) / 60:.3g} min" for k, v in parts.items())
        out.append(
            samples_figure(
                "study",
                f"{task_dir.name}: study wall time per repetition (recorded, one worker)",
                np.array(totals) / 60,
                "min",
                f"{run.name}; medians: {split}",
            )
        )
    return out


def figures(quick: bool = False) -> list[Figure]:
    out = study_rows() if STUDY_RUN.is_dir() else []
    n = 30 if quick else 120
    for label, changes in GP_VARIANTS.items():
        t = _sampler_overhead(n, BOSettings(n_iterations=n, **changes))
        for lo, hi in ((10, 30), (30, 60), (60, 120)):
            if hi <= n:
                seg = t[lo:hi] * 1e3
                out.append(samples_figure("learn", f"GP sampler ask+tell, trials {lo}-{hi}, {label}", seg, "ms"))
    for name in ("obstacle", "push"):
        task = get_task(name)
        t0 = time.perf_counter()
        # quick: 20 iterations (10 random start-up trials and 10 of the GP sampler's)
        n_one = 20 if quick else n
        res = learn_variation(task, task.nominal_variation, seed=0, settings=BOSettings(n_iterations=n_one))
        wall = time.perf_counter() - t0
        budget = {"obstacle": 77, "push": 123}[name]
        out.append(
            Figure(
                "learn",
                f"{name}: one variation, {n_one} iterations",
                wall,
                wall,
                wall,
                "s",
                1,
                f"budget {budget} s at 120; {res.n_feasible} feasible",
            )
        )
    with tempfile.TemporaryDirectory() as tmp:
        V = get_task("obstacle").sample_variations(4, "lhs", seed=0)
        iters = 8 if quick else 30
        rates = {}
        for workers in (1, 2):
            # Both as worker processes with one thread each (the campaign's local executor).
            storage = Path(tmp) / f"w{workers}.journal"
            res = run_campaign(
                "obstacle",
                V,
                storage=storage,
                executor="local",
                workers=workers,
                seed=0,
                progress=False,
                settings=BOSettings(n_iterations=iters),
            )
            rates[workers] = 4 * iters / res.wall_time
            out.append(
                Figure(
                    "learn",
                    f"campaign throughput, {workers} worker(s)",
                    rates[workers],
                    rates[workers],
                    rates[workers],
                    "trials/s",
                    1,
                    f"4 variations x {iters}",
                )
            )
        out.append(
            Figure(
                "learn",
                "throughput ratio 2 workers / 1",
                rates[2] / rates[1],
                rates[2] / rates[1],
                rates[2] / rates[1],
                "x",
                1,
                "budget >= 1.8x",
            )
        )
    out += storage_rows(20 if quick else 60)
    if not quick:
        runs = {label: bo_runs(BOSettings(n_iterations=120, **changes)) for label, changes in GP_VARIANTS.items()}
        runs["random"] = bo_runs(BOSettings(n_iterations=120, sampler="random"))
        for label, r in runs.items():
            out += _quality_rows(label, r)
        for label in GP_VARIANTS:
            out += _share_rows(label, runs[label])
        out += concurrent_rows(n_variations=3)
    return out


def main() -> None:
    """`python -m benchmarks.learn --bo-only [--variants LABEL ...] [--task NAME --variations N]
    [--out FILE.md]`: the BO rows alone (by default GP now, GP before, gp-numpy and random on 5
    obstacle variations; about 25 min on the development machine). `--concurrent`: the
    concurrent trials rows (about 10 min). `--storage`: the journal storage rows (seconds)."""
    import argparse

    from benchmarks.harness import emit, format_table

    parser = argparse.ArgumentParser(prog="python -m benchmarks.learn")
    mode = parser.add_mutually_exclusive_group(required=True)
    mode.add_argument("--bo-only", action="store_true")
    mode.add_argument("--concurrent", action="store_true", help="concurrent trials against sequential")
    mode.add_argument("--storage", action="store_true", help="the journal storage per trial")
    parser.add_argument(
        "--task", default="obstacle", help="with --concurrent or --bo-only: the task (default obstacle)"
    )
    parser.add_argument(
        "--variations", type=int, default=5, help="with --concurrent or --bo-only: how many (default 5)"
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        choices=[*GP_VARIANTS, "random"],
        default=[*GP_VARIANTS, "random"],
        help="with --bo-only: the samplers to run (default all)",
    )
    parser.add_argument("--out")
    args = parser.parse_args()
    if args.storage:
        emit(format_table(storage_rows()), args.out)
        return
    if args.concurrent:
        rows = concurrent_rows(args.variations, task_name=args.task)
        emit(format_table([*pending_ask_rows(), *rows] if args.task == "obstacle" else rows), args.out)
        return
    variants = {label: GP_VARIANTS.get(label, {"sampler": "random"}) for label in args.variants}
    runs = {
        label: bo_runs(BOSettings(n_iterations=120, **changes), args.variations, task_name=args.task)
        for label, changes in variants.items()
    }
    rows = []
    for label, r in runs.items():
        rows += _quality_rows(label, r)
    for label in runs:
        if label in GP_VARIANTS:
            rows += _share_rows(label, runs[label], args.task)
    emit(format_table(rows), args.out)


if __name__ == "__main__":
    main()
