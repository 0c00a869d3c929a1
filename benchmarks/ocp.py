"""The optimal-control motion generator against the Ruckig one on the obstacle task.

`python -m benchmarks.ocp [--variations N] [--seed S] [--codegen none c] [--out docs/results/ocp.md]`

Both run the obstacle task's scene at the same N test variations (Latin hypercube, seed S,
drawn once for both), each with its task's reference theta: `obstacle` (three Ruckig moves
switched by the tree's thresholds) and `obstacle-ocp` (one IPOPT plan, `btmg_oc.mg.ocp`).
Per variation: success, feasibility, the least tool-obstacle clearance (exact box distance),
the finish time, the reward. Planning time per plan:

- OCP warm: the plans of the episodes, run one after another on one task, so each solve
  starts from the previous variation's solution (what a campaign or a study does);
- OCP cold: the same requests solved again from the cold initial guess (no previous
  solution; the solver already built); the build itself is reported once;
- Ruckig: the first update after each `set_target` (the call that computes the whole
  jerk-limited trajectory), replayed for the tree's three targets of each variation; cold
  is the first target of a new generator, warm the later ones.

With `--codegen none c` the OCP is timed in both forms (C code compiled once into the cache
folder; the compile time is reported). `figures(quick)` gives the `benchmarks` table rows.

The warm plan's CPU time is reported against its budget, `WARM_BUDGET_S`, beside the former
formulation's (`OcpSettings.knot_variables_at_knots=False` with `FORMER_WARM_START_OPTIONS`;
with the virtual machine only, as its C takes minutes to compile): both planners solve the
same requests, alternated request by request in one run, so that the ratio holds on a busy
machine where the absolute figures drift.
"""

from __future__ import annotations

import argparse
import os
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from benchmarks.harness import Figure, samples_figure
from btmg_oc.mg.ocp import FORMER_WARM_START_OPTIONS, OcpPlanner, OcpSolverCache
from btmg_oc.mg.trajectory import CartesianMotionGenerator
from btmg_oc.tasks import get_task

# s of CPU time a warm plan may take (a plan per episode start or new scene, on one core)
WARM_BUDGET_S = 0.050
# the planner's settings before the knot variables and the warm multipliers (for comparison)
FORMER = {"knot_variables_at_knots": False, "warm_options": FORMER_WARM_START_OPTIONS}


def _quartiles(x) -> str:
    """median [q1, q3] of seconds, in ms"""
    x = np.asarray(x, dtype=float) * 1e3
    if x.size == 0:
        return "-"
    return f"{np.median(x):.1f} [{np.percentile(x, 25):.1f}, {np.percentile(x, 75):.1f}]"


def _stats(x) -> str:
    x = np.asarray(x, dtype=float) * 1e3
    if x.size == 0:
        return "-"
    return f"{np.median(x):.1f} / {np.percentile(x, 95):.1f}"


def ruckig_plan_times(task, variations) -> tuple[list[float], list[float]]:
    """(cold, warm) wall times (s) of Ruckig's first update after each of the tree's targets."""
    from btmg_oc.bt import ROTATION_DOWN

    cold, warm = [], []
    start = task.to_world(-task.start_distance, task.start_height)
    for _ in variations:  # the Ruckig targets do not depend on v (the thresholds switch them)
        board = task.blackboard(task.reference_theta)
        gen = CartesianMotionGenerator(task.sim_config.control_period, task.sim_config.limits)
        gen.reset(start, ROTATION_DOWN)
        for i, target in enumerate((board.get("via_1"), board.get("via_2"), task.goal)):
            t0 = time.perf_counter()
            gen.set_target(target, ROTATION_DOWN)
            gen.step()
            (cold if i == 0 else warm).append(time.perf_counter() - t0)
            for _ in range(150):  # move on, so that the next target starts from motion
                gen.step()
    return cold, warm


def compare(n: int, seed: int, codegens: tuple[str, ...]) -> dict:
    obstacle, ocp = get_task("obstacle"), get_task("obstacle-ocp")
    variations = obstacle.sample_variations(n, method="lhs", seed=seed)
    rows = []
    load = [os.getloadavg()[0]]
    for v in variations:
        a = obstacle.evaluate(obstacle.reference_theta, v)
        b = ocp.evaluate(ocp.reference_theta, v)
        rows.append((v, a, b))
    # the episodes' plans: each warm from the previous variation's solution (the first cold)
    episode_plans = [r for _, r in list(ocp.planner.history)]
    requests = [q for q, _ in list(ocp.planner.history)]
    timings = {}
    for mode in codegens:
        planner = OcpPlanner(
            ocp.planner.robot, ocp.planner.tool, replace(ocp.ocp_settings, codegen=mode), cache=OcpSolverCache()
        )
        # the former formulation with the virtual machine only: its C took minutes to compile
        former = (
            OcpPlanner(
                ocp.planner.robot,
                ocp.planner.tool,
                replace(ocp.ocp_settings, codegen=mode, **FORMER),  # type: ignore[arg-type]
                cache=OcpSolverCache(),
            )
            if mode == "none"
            else None
        )
        _, build = planner.solver_for(1, 0)
        cold = [planner.plan(ocp.start_q, q, warm=False) for q in requests]
        planner.cache.forget_solutions()
        # the warm chain, the former planner's plan of each request right after this one's
        warm_chain, former_chain = [], []
        for q in requests:
            warm_chain.append(planner.plan(ocp.start_q, q, warm=True))
            if former is not None:
                former_chain.append(former.plan(ocp.start_q, q, warm=True))
        # a campaign's case: the same variation, a new theta (two random draws per variation)
        same_v = []
        thetas = ocp.sample_parameters(2 * len(requests), seed=seed)
        for i, q in enumerate(requests):
            planner.plan(ocp.start_q, q, warm=True)
            for th in thetas[2 * i : 2 * i + 2]:
                clearance, bias, weight = (float(x) for x in th)
                base = q.obstacles[0].raised(-float(ocp.reference_theta[1]))
                new = replace(q, obstacles=(base.raised(bias),), clearance=clearance, time_weight=weight)
                same_v.append(planner.plan(ocp.start_q, new, warm=True))
        timings[mode] = {
            "build": build,
            "former_warm_cpu": [r.cpu_time for r in former_chain[1:]],
            "former_warm_iter": [r.iterations for r in former_chain[1:]],
            "former_same": max(
                (abs(a.cost - b.cost) for a, b in zip(warm_chain, former_chain) if a.success and b.success),
                default=float("nan"),
            ),
            "cold": [r.solve_time for r in cold],
            "warm": [r.solve_time for r in warm_chain[1:]],
            "cold_cpu": [r.cpu_time for r in cold],
            "warm_cpu": [r.cpu_time for r in warm_chain[1:]],
            "cold_iter": [r.iterations for r in cold],
            "warm_iter": [r.iterations for r in warm_chain[1:]],
            "same_v": [r.solve_time for r in same_v],
            "same_v_cpu": [r.cpu_time for r in same_v],
            "same_v_iter": [r.iterations for r in same_v],
            "same": max(
                (abs(c.plan.duration - w.plan.duration) for c, w in zip(cold, warm_chain) if c.success and w.success),
                default=float("nan"),
            ),
        }
    r_cold, r_warm = ruckig_plan_times(obstacle, variations)
    load.append(os.getloadavg()[0])
    return {
        "rows": rows,
        "episode_plans": episode_plans,
        "timings": timings,
        "ruckig": (r_cold, r_warm),
        "load": load,
        "n": n,
        "seed": seed,
        "ocp": ocp,
    }


def report(res: dict, command: str) -> str:
    rows, ocp = res["rows"], res["ocp"]
    lines = [
        "# Optimal-control motion generator vs Ruckig on the obstacle task",
        "",
        f"Made by `{command}` (all figures below were measured by it). The machine was busy: a shared 2-core "
        f"machine with other jobs running (1-minute load average {res['load'][0]:.1f} at the start, "
        f"{res['load'][1]:.1f} at the end), so wall times are inflated; ratios within one run compare.",
        "",
        f"{res['n']} test variations of the obstacle task (Latin hypercube, seed {res['seed']}), the same for "
        "both; each task's reference theta: `obstacle` (Ruckig, theta = "
        f"{np.round(get_task('obstacle').reference_theta, 3).tolist()}) and `obstacle-ocp` (IPOPT, theta = "
        f"(clearance, height_bias, time_weight) = {np.round(ocp.reference_theta, 3).tolist()}). "
        "Clearance: the exact least distance between the tool's box and the obstacle over the episode "
        f"(feasible: success and >= {ocp.min_clearance:g} m).",
        "",
        "## Per variation",
        "",
        "| v (height, width, position) m | Ruckig: success / clearance mm / finish s / reward "
        "| OCP: success / clearance mm / finish s / reward | OCP plan ms (iterations) |",
        "|---|---|---|---|",
    ]
    plans = res["episode_plans"]
    for i, (v, a, b) in enumerate(rows):
        p = plans[i] if i < len(plans) else None

        def cell(r) -> str:
            m = r.metrics
            ok = "yes" if r.feasible else ("success, infeasible" if r.success else f"no ({r.failure_reason})")
            return f"{ok} / {1e3 * m['min_clearance_m']:.1f} / {m['finish_time_s']:.2f} / {r.reward:.0f}"

        plan = f"{1e3 * p.solve_time:.0f} ({p.iterations}{', cold' if not p.warm else ''})" if p else "-"
        lines.append(f"| {np.round(v, 3).tolist()} | {cell(a)} | {cell(b)} | {plan} |")

    def summary(k: int) -> tuple[float, float, float, float, float]:
        rs = [row[k] for row in rows]
        return (
            float(np.mean([r.success for r in rs])),
            float(np.mean([r.feasible for r in rs])),
            float(np.min([r.metrics["min_clearance_m"] for r in rs])),
            float(np.median([r.metrics["finish_time_s"] for r in rs])),
            float(np.mean([r.reward for r in rs])),
        )

    lines += [
        "",
        "## Summary",
        "",
        "| motion generator | success | feasible | least clearance mm | median finish s | mean reward |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for name, k in (("Ruckig (obstacle)", 1), ("OCP (obstacle-ocp)", 2)):
        s, f, c, t, r = summary(k)
        lines.append(f"| {name} | {s:.0%} | {f:.0%} | {1e3 * c:.1f} | {t:.2f} | {r:.0f} |")
    lines += [
        "",
        "## Planning time per plan (ms, median / p95)",
        "",
        "Wall: the wall-clock time of the solve; CPU: this process's CPU time over it (on this busy machine "
        "the wall time also counts waiting for a core, so CPU time is the nearer figure for an idle one).",
        "",
        "| planner | warm wall | warm CPU | cold wall | cold CPU | build (once) | iterations warm / cold (median) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    ep_warm = [p.solve_time for p in plans if p.warm]
    ep_cold = [p.solve_time for p in plans if not p.warm]
    ep_warm_cpu = [p.cpu_time for p in plans if p.warm]
    ep_cold_cpu = [p.cpu_time for p in plans if not p.warm]
    lines.append(
        f"| OCP in the episodes (virtual machine) | {_stats(ep_warm)} | {_stats(ep_warm_cpu)} | {_stats(ep_cold)} "
        f"| {_stats(ep_cold_cpu)} | - | "
        f"{np.median([p.iterations for p in plans if p.warm]) if ep_warm else '-'} / "
        f"{np.median([p.iterations for p in plans if not p.warm]) if ep_cold else '-'} |"
    )
    for mode, t in res["timings"].items():
        name = {"none": "OCP, CasADi virtual machine", "c": "OCP, generated C (compiled)"}[mode]
        lines.append(
            f"| {name} | {_stats(t['warm'])} | {_stats(t['warm_cpu'])} | {_stats(t['cold'])} | "
            f"{_stats(t['cold_cpu'])} | {t['build']:.1f} s | "
            f"{np.median(t['warm_iter']):.0f} / {np.median(t['cold_iter']):.0f} |"
        )
        lines.append(
            f"| {name}, warm from the same variation with another theta | {_stats(t['same_v'])} | "
            f"{_stats(t['same_v_cpu'])} | - | - | - | {np.median(t['same_v_iter']):.0f} / - |"
        )
    r_cold, r_warm = res["ruckig"]
    lines.append(f"| Ruckig (first update after a new target) | {_stats(r_warm)} | - | {_stats(r_cold)} | - | - | - |")
    lines += [
        "",
        f"## Warm plan CPU time against the budget ({1e3 * WARM_BUDGET_S:.0f} ms)",
        "",
        "Each request of the warm chain solved by this planner and, right after it, by the former one "
        "(the interval's polynomial at the knot check points, `FORMER_WARM_START_OPTIONS`), each warm from its "
        "own previous solution. CPU ms, median [quartiles]; the machine busy, so the ratio is the firmer figure.",
        "",
        "| planner | warm CPU ms | budget ms | within budget (median) | plans | iterations (median) "
        "| former warm CPU ms | former iterations | ratio (medians) | max abs cost difference |",
        "|---|---:|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for mode, t in res["timings"].items():
        name = {"none": "OCP, CasADi virtual machine", "c": "OCP, generated C (compiled)"}[mode]
        med = np.median(t["warm_cpu"])
        if t["former_warm_cpu"]:
            former = (
                f"{_quartiles(t['former_warm_cpu'])} | {np.median(t['former_warm_iter']):.0f} | "
                f"{np.median(t['former_warm_cpu']) / med:.2f} | {t['former_same']:.1e}"
            )
        else:
            former = "- | - | - | -"
        lines.append(
            f"| {name} | {_quartiles(t['warm_cpu'])} | {1e3 * WARM_BUDGET_S:.0f} | "
            f"{'yes' if med <= WARM_BUDGET_S else 'no'} | {len(t['warm_cpu'])} | {np.median(t['warm_iter']):.0f} | "
            f"{former} |"
        )
    lines += [
        "",
        "Warm: the solver's previous solution (the previous test variation's plan) as the initial point "
        "(the primal point and its multipliers, `WARM_START_OPTIONS`); warm from the same variation: each "
        "variation's reference plan, then two random theta (uniform in the bounds, seed as above) each warm "
        "from the one before, as consecutive trials of one BO study are; cold: the initial guess of a first "
        "solve (a smooth joint path to an IK solution of the goal). Build: constructing the NLP and IPOPT (and, "
        "for C, generating and compiling the code; a compiled solver is then loaded from the cache folder in "
        "later processes).",
        "",
    ]
    return "\n".join(lines)


def figures(quick: bool = False) -> list[Figure]:
    """Rows for `python -m benchmarks`: planning time per plan, OCP warm and cold, Ruckig."""
    res = compare(3 if quick else 6, seed=7, codegens=("none",))
    t = res["timings"]["none"]
    r_cold, r_warm = res["ruckig"]
    note = "obstacle task, reference theta; machine shared"
    budget = f"{note}; budget {1e3 * WARM_BUDGET_S:.0f} ms CPU"
    return [
        samples_figure(
            "ocp", "OCP plan, warm (previous solution), CPU, former", np.array(t["former_warm_cpu"]) * 1e3, "ms", budget
        ),
        samples_figure("ocp", "OCP plan, warm (same v, new theta), CPU", np.array(t["same_v_cpu"]) * 1e3, "ms", note),
        samples_figure("ocp", "OCP plan, warm (previous solution), wall", np.array(t["warm"]) * 1e3, "ms", note),
        samples_figure("ocp", "OCP plan, warm (previous solution), CPU", np.array(t["warm_cpu"]) * 1e3, "ms", budget),
        samples_figure("ocp", "OCP plan, cold, wall", np.array(t["cold"]) * 1e3, "ms", note),
        samples_figure("ocp", "OCP plan, cold, CPU", np.array(t["cold_cpu"]) * 1e3, "ms", note),
        samples_figure("ocp", "Ruckig plan (first update after a target)", np.array(r_warm + r_cold) * 1e6, "us", note),
    ]


def main() -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.ocp")
    parser.add_argument("--variations", type=int, default=10)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--codegen", nargs="+", choices=("none", "c"), default=["none"])
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    command = "python -m benchmarks.ocp " + " ".join(
        [f"--variations {args.variations}", f"--seed {args.seed}", "--codegen " + " ".join(args.codegen)]
        + ([f"--out {args.out}"] if args.out else [])
    )
    res = compare(args.variations, args.seed, tuple(args.codegen))
    text = report(res, command)
    print(text)
    for mode, t in res["timings"].items():  # the headline, also when the report goes to a file
        print(
            f"warm plan CPU ({mode}): {_quartiles(t['warm_cpu'])} ms over {len(t['warm_cpu'])} plans, "
            f"budget {1e3 * WARM_BUDGET_S:.0f} ms; former: {_quartiles(t['former_warm_cpu'])} ms"
        )
    if args.out:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(text)


if __name__ == "__main__":
    main()
