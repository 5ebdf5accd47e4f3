"""Large fleets: cold CP-SAT, hinted CP-SAT and LNS on generated 100- to 500-AGV instances.

One process runs every method once per instance for the longest time limit and reads the
objective at each shorter limit off that run's history (the best validated objective it had by
then), so a row at 5 s and one at 30 s come from the same run. Per instance and limit it reports
the objective, the ratios to ``cold`` and to ``rule:fcfs+hint`` at the same limit (below 1:
better), the time to the first validated timetable, the time to within 1% of the best known (the
best of all methods at the longest limit, in this run), how far above the best known it is, and
the gap to the best bound available (the best of: a separate CP-SAT run's bound on the whole
model, the CP-SAT runs' own bounds, and the objective if no AGV ever waited).

``--long-limit 300 --long-methods ppo+lns`` runs those methods for 300 s as well, in a run of their
own with a row at 300 s only, and the best known becomes the best of every run at its own limit,
as issue 11 asks ("the best of all methods at 300 s", here with the other methods at the longest
of --limits, to fit the machine). A long run's first 30 s are not what a 30-s run does: the LNS
anneals the start for a share of the time it is given (``LnsSettings.anneal_share``) and takes
what that ends at only then. For the same reason an LNS row at a limit below the longest of
--limits, read off the longer run's history, is what the LNS had by then, not what a run of that
limit gives; run each limit on its own (``--limits 30``, then ``--limits 10``) to compare them.

    nice -n 10 python benchmarks/scale.py --sizes 200 --limits 5 10 30 --long-limit 300

A run at a short limit may differ from the longer run's history at that time in one way: its
proposal may take only 80% of the limit (``agv_rl.proposers.PROPOSAL_SHARE``), which at 500 AGVs
cuts a 5-s run's proposal; ``benchmarks/proposal_budget.py`` runs each limit on its own.

Methods run through :func:`agv_rl.evaluation.run_method`, the code of ``agv-rl evaluate``;
``ppo+...`` methods are listed as n/a while the policy cannot propose for the size.

    nice -n 10 python benchmarks/scale.py --sizes 100 200 500 --seeds 1 --limits 5 10 30

``--first-only`` times the first validated timetable alone: ``rule:fcfs`` as rules now run (reading
the candidates directly), the same rule through the full observation (how every policy without a
direct path runs, and how rules ran before), and ``rule:least_slack@guard``, each rollout plus
our validator.

``--diagram FILE`` draws the space-time diagram of a 100-AGV line plan by ``rule:fcfs+lns``
(agv_rl.plot's figure, without its per-AGV legend and labels, which 100 AGVs crowd out).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import dataclass
from pathlib import Path

from agv_rl.dispatch import DispatchPlan
from agv_rl.errors import AgvRlError
from agv_rl.evaluation import Method, run_method
from agv_rl.generators import generate
from agv_rl.instance import Instance
from agv_rl.policies.base import rollout
from agv_rl.policies.rules import make_policy
from agv_rl.result import Result

METHODS = ["cold", "rule:fcfs+hint", "rule:fcfs+lns", "ppo+hint", "ppo+lns"]


@dataclass
class Run:
    instance: str
    method: str
    result: Result | None
    wall_s: float
    limit: float  # the run's own time limit
    note: str = ""
    long: bool = False  # a --long-limit run: a row at its own limit only

    def objective_at(self, seconds: float) -> float | None:
        value = None
        for at, objective in self.result.history if self.result else ():
            if at <= seconds:
                value = objective
        return value

    @property
    def first_s(self) -> float | None:
        return self.result.history[0][0] if self.result and self.result.history else None

    def time_to(self, target: float) -> float | None:
        for at, objective in self.result.history if self.result else ():
            if objective <= target:
                return at
        return None


def run_all(instance: Instance, plan: list[tuple[str, float, bool]], workers: int, seed: int) -> list[Run]:
    """Every (method, limit, long) of ``plan`` once."""
    runs = []
    for name, limit, long in plan:
        began = time.perf_counter()
        try:
            result = run_method(
                Method.parse(name), instance, time_limit=limit, workers=workers, seed=seed, samples=1
            )
            note = ""
        except AgvRlError as error:  # e.g. the policy's AGV cap: reported, not hidden
            result, note = None, f"n/a: {error}"
        label = f"{name} ({limit:g} s run)" if long else name
        run = Run(instance.name, label, result, time.perf_counter() - began, limit, note, long)
        runs.append(run)
        status = result.status if result else "-"
        found = f"{status} {run.objective_at(limit)} (first at {run.first_s})"
        print(f"  {name}: {found}, wall {run.wall_s:.1f} s {note}", flush=True)
    return runs


def whole_model_bound(instance: Instance, limit: float, workers: int) -> float | None:
    """CP-SAT's lower bound on the whole tight model after ``limit`` seconds, found or not (the
    library reports a bound only with a timetable, so the benchmark asks CP-SAT itself)."""
    from ortools.sat.python import cp_model

    from agv_rl.formulations.tight import TightFormulation
    from agv_rl.solvers.cpsat import objective_weights

    model = cp_model.CpModel()
    built = TightFormulation(instance, model).build()
    weights, scale = objective_weights(instance)
    model.minimize(sum(weights[a.id] * built.leave[(a.id, a.route[-1])] for a in instance.agvs))
    solver = cp_model.CpSolver()
    solver.parameters.max_time_in_seconds = limit
    solver.parameters.num_workers = workers
    status = solver.solve(model)
    if status == cp_model.MODEL_INVALID:
        return None
    return solver.best_objective_bound / scale


def best_bound(instance: Instance, runs: list[Run], whole: float | None) -> float:
    """The best lower bound at hand: CP-SAT's, or the objective if nobody waited."""
    bounds = [DispatchPlan.of(instance).initial_bound] + ([whole] if whole is not None else [])
    bounds += [r.result.bound for r in runs if r.result is not None and r.result.bound is not None]
    return max(bounds)


def best_known(runs: list[Run]) -> float | None:
    """The best objective of any run, each at its own (longest) limit."""
    finals = [r.result.objective for r in runs if r.result is not None and r.result.history]
    return min((v for v in finals if v is not None), default=None)


def table(
    instance: Instance, runs: list[Run], limits: list[float], whole: float | None, long_limit: float | None
) -> list[str]:
    best = best_known(runs)
    bound = best_bound(instance, runs, whole)
    rows = []
    for limit in limits + ([long_limit] if long_limit else []):
        by_method = {r.method: r.objective_at(limit) for r in runs}
        cold, hint = by_method.get("cold"), by_method.get("rule:fcfs+hint")
        for run in runs:
            if limit > run.limit or (run.long and limit != run.limit):
                continue  # the long runs have a row at the long limit only
            value = by_method[run.method]
            if run.result is None:
                rows.append(f"| {instance.name} | {limit:g} | {run.method} | {run.note[:60]} | | | | | |")
                continue
            reach = run.time_to(best * 1.01) if best is not None else None
            rows.append(
                f"| {instance.name} | {limit:g} | {run.method} | {_f(value)} | {_ratio(value, cold)} | "
                f"{_ratio(value, hint)} | {_f(run.first_s, 2)} | {_f(reach, 1)} | "
                f"{_excess(value, best)} | {_gap(value, bound)} |"
            )
    return rows


def _f(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


def _ratio(value: float | None, base: float | None) -> str:
    return "-" if value is None or not base else f"{value / base:.3f}"


def _excess(value: float | None, best: float | None) -> str:
    return "-" if value is None or not best else f"{100 * (value / best - 1):+.2f}%"


def _gap(value: float | None, bound: float) -> str:
    return "-" if value is None else f"{100 * (value - bound) / value:.1f}%"


class ThroughObservation:
    """A rule behind ``predict`` only, so that rollouts build every observation for it."""

    def __init__(self, name: str) -> None:
        self._rule = make_policy(name)

    def predict(self, observation, state=None, episode_start=None, deterministic=True, action_masks=None):  # type: ignore[no-untyped-def]
        return self._rule.predict(observation, state, episode_start, deterministic, action_masks)


def first_timetables(instance: Instance) -> list[str]:
    """Seconds to a validated timetable by a rule, its slow path and a guarded rule."""
    rows = []
    cases = [
        ("rule:fcfs", make_policy("fcfs"), False),
        ("rule:fcfs via observations", ThroughObservation("fcfs"), False),
        ("rule:least_slack@guard", make_policy("least_slack"), True),
    ]
    for name, policy, guard in cases:
        began = time.perf_counter()
        outcome = rollout(policy, instance, guard=guard)
        valid = not outcome.schedule.violations()
        seconds = time.perf_counter() - began
        rows.append(f"| {instance.name} | {name} | {seconds:.2f} | {outcome.objective:.2f} | {valid} |")
        print(rows[-1], flush=True)
    return rows


def diagram(path: Path, limit: float, window_slack: float | None) -> None:
    from agv_rl import plot
    from agv_rl.proposers import propose
    from agv_rl.warmstart import solve_warm

    instance = generate("line", 100, 1, window_slack=window_slack)
    result = solve_warm(instance, propose("rule:fcfs", instance), mode="lns", time_limit=limit, workers=1)
    result = result.checked()
    start = result.info["warm_start"]["objective"]
    title = (
        f"{instance.name}: rule:fcfs+lns, {limit:g} s, objective {result.objective:.2f} (FCFS {start:.2f})"
    )
    fig = plot.figure(result.schedule, title=title)
    ax = fig.axes[0]
    if ax.get_legend() is not None:
        ax.get_legend().remove()  # one entry per AGV leaves no room for the diagram
    for text in list(ax.texts):
        text.remove()  # the AGV numbers at every stroke are unreadable at 100 AGVs
    fig.set_size_inches(16, 5.5)
    fig.savefig(path, dpi=110)
    print(f"{title}: {path}")


HEADER = [
    "| instance | limit (s) | method | objective | / cold | / fcfs+hint | first timetable (s) "
    "| within 1% of best (s) | above best known | gap to best bound |",
    "|---|---|---|---|---|---|---|---|---|---|",
]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--families", nargs="*", default=["factory", "line"])
    parser.add_argument("--sizes", nargs="*", type=int, default=[100, 200, 500])
    parser.add_argument("--seeds", nargs="*", type=int, default=[1, 2, 3, 4, 5])
    parser.add_argument("--limits", nargs="*", type=float, default=[5, 10, 30])
    parser.add_argument("--methods", nargs="*", default=METHODS)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument(
        "--long-limit",
        type=float,
        default=None,
        help="run --long-methods this long as well, in runs of their own (the best known is then "
        "the best of all runs, each at its own limit)",
    )
    parser.add_argument("--long-methods", nargs="*", default=["ppo+lns"])
    parser.add_argument(
        "--window-slack",
        type=float,
        default=None,
        help="own window per AGV (agv_rl.generators); default: one window sized to FCFS",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/scale"))
    parser.add_argument("--first-only", action="store_true", help="time the first timetable only")
    parser.add_argument(
        "--bound-limit", type=float, default=None, help="CP-SAT's bound run (default: longest limit)"
    )
    parser.add_argument("--diagram", type=Path, default=None, help="draw a 100-AGV LNS plan here and stop")
    args = parser.parse_args()
    if args.diagram is not None:
        diagram(args.diagram, max(args.limits), args.window_slack)
        return
    if args.first_only:
        rows = [
            "| instance | how | seconds (rollout + validator) | objective | valid |",
            "|---|---|---|---|---|",
        ]
        for family in args.families:
            for size in args.sizes:
                for seed in args.seeds:
                    rows += first_timetables(generate(family, size, seed, window_slack=args.window_slack))
        print("\n".join(rows))
        return
    limits = sorted(args.limits)
    plan = [(m, limits[-1], False) for m in args.methods]
    if args.long_limit:
        plan += [(m, args.long_limit, True) for m in args.long_methods]
    lines = list(HEADER)
    raw = []
    for family in args.families:
        for size in args.sizes:
            for seed in args.seeds:
                instance = generate(family, size, seed, window_slack=args.window_slack)
                print(f"{instance.name} (d_max {instance.d_max})", flush=True)
                runs = run_all(instance, plan, args.workers, seed)
                whole = whole_model_bound(instance, args.bound_limit or limits[-1], args.workers)
                no_wait = DispatchPlan.of(instance).initial_bound
                print(f"  whole-model bound: {whole} (no-waiting bound {no_wait})", flush=True)
                rows = table(instance, runs, limits, whole, args.long_limit)
                lines += rows
                print("\n".join(rows), flush=True)
                raw += [
                    {
                        "instance": r.instance,
                        "method": r.method,
                        "status": r.result.status if r.result else None,
                        "note": r.note,
                        "wall_s": r.wall_s,
                        "limit_s": r.limit,
                        "history": list(r.result.history) if r.result else [],
                        "bound": r.result.bound if r.result else None,
                        "whole_model_bound": whole,
                        "lns": r.result.info.get("lns") if r.result else None,
                    }
                    for r in runs
                ]
    text = "\n".join(lines)
    print(text)
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "table.md").write_text(text + "\n")
    (args.out / "runs.json").write_text(json.dumps(raw, indent=1, default=str))


if __name__ == "__main__":
    main()
