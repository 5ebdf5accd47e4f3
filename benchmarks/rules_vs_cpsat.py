"""Every dispatching rule against CP-SAT's best, on the paper instances and generated ones.

For each instance, CP-SAT (tight formulation, one worker, a modest time limit) gives the
reference objective; each rule's objective is reported with its ratio to that reference,
measured in this one run. A rule whose timetable leaves a window is infeasible: its ratio is
not counted, its objective ignoring the windows is shown in brackets.

    python benchmarks/rules_vs_cpsat.py --time-limit 10 --seeds 5
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.generators import generate
from agv_rl.instance import Instance
from agv_rl.policies import rule_names, solve_with_rule
from agv_rl.solvers import solve


@dataclass(frozen=True)
class RuleRun:
    rule: str
    feasible: bool
    objective: float  # ignoring windows when infeasible
    seconds: float


@dataclass(frozen=True)
class Row:
    group: str
    instance: str
    agvs: int
    cpsat_status: str
    cpsat_objective: float | None
    cpsat_bound: float | None
    rules: tuple[RuleRun, ...]

    def ratio(self, run: RuleRun) -> float | None:
        if not run.feasible or not self.cpsat_objective:
            return None
        return run.objective / self.cpsat_objective


def run_rule(instance: Instance, rule: str) -> RuleRun:
    result = solve_with_rule(instance, rule)
    if result.objective is not None:
        return RuleRun(rule, True, result.objective, result.runtime)
    return RuleRun(rule, False, result.info["objective_ignoring_windows"], result.runtime)


def measure(group: str, instance: Instance, time_limit: float) -> Row:
    cpsat = solve(instance, "cpsat", time_limit=time_limit, workers=1)
    row = Row(
        group=group,
        instance=instance.name,
        agvs=len(instance.agvs),
        cpsat_status=cpsat.status,
        cpsat_objective=cpsat.objective,
        cpsat_bound=cpsat.bound,
        rules=tuple(run_rule(instance, rule) for rule in rule_names()),
    )
    print(json.dumps(asdict(row)), file=sys.stderr, flush=True)
    return row


def instances(seeds: int) -> list[tuple[str, Instance]]:
    chosen = [("paper", load_instance(name)) for name in bundled_names()]
    for family in ("line", "factory"):
        for agvs in (40, 64):
            chosen += [(f"{family}-{agvs}", generate(family, agvs, seed)) for seed in range(seeds)]
    return chosen


def _cell(row: Row, run: RuleRun) -> str:
    if not run.feasible:
        return f"infeasible [{run.objective:.2f}]"
    ratio = row.ratio(run)
    return f"{run.objective:.3f}" + ("" if ratio is None else f" ({ratio:.3f})")


def instance_table(rows: list[Row]) -> str:
    rules = rule_names()
    lines = [
        "| instance | AGVs | CP-SAT | " + " | ".join(rules) + " |",
        "|---|---:|---|" + "---|" * len(rules),
    ]
    for row in rows:
        cpsat = "-" if row.cpsat_objective is None else f"{row.cpsat_objective:.3f} {row.cpsat_status}"
        cells = " | ".join(_cell(row, run) for run in row.rules)
        lines.append(f"| {row.instance} | {row.agvs} | {cpsat} | {cells} |")
    return "\n".join(lines)


def summary_table(rows: list[Row]) -> str:
    groups = list(dict.fromkeys(row.group for row in rows))
    lines = [
        "| rule | " + " | ".join(groups) + " |",
        "|---|" + "---|" * len(groups),
    ]
    for index, rule in enumerate(rule_names()):
        cells = []
        for group in groups:
            members = [row for row in rows if row.group == group]
            ratios = [r for row in members if (r := row.ratio(row.rules[index])) is not None]
            feasible = sum(row.rules[index].feasible for row in members)
            mean = f"{statistics.mean(ratios):.3f}" if ratios else "-"
            cells.append(f"{feasible}/{len(members)} feasible, mean ratio {mean}")
        lines.append(f"| {rule} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--time-limit", type=float, default=10.0, help="CP-SAT seconds per instance")
    parser.add_argument("--seeds", type=int, default=5, help="generated instances per family and size")
    parser.add_argument("--json", type=Path, help="also write the rows here")
    args = parser.parse_args()
    rows = [measure(group, instance, args.time_limit) for group, instance in instances(args.seeds)]
    print(f"CP-SAT: tight formulation, 1 worker, {args.time_limit:g} s per instance.")
    print("Cells: rule objective (ratio to CP-SAT); [objective ignoring windows] when infeasible.\n")
    print(instance_table(rows))
    print()
    print(summary_table(rows))
    if args.json is not None:
        args.json.write_text(json.dumps([asdict(row) for row in rows], indent=2) + "\n")


if __name__ == "__main__":
    main()
