"""Cold-start CP-SAT on the paper instances, both formulations, several seeds.

For each run: time to reach the published CPLEX objective (from the improving-solution
history), time to prove optimality (if proven), final objective and bound. Both formulations
run interleaved in one process, so their ratio is measured under the same machine load.

    python benchmarks/cold_start.py --time-limit 60 --seeds 0 1 2 --workers 2
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

from agv_rl.catalog import bundled_names, load_instance, published_objective
from agv_rl.solvers import solve


def time_to_reach(history: tuple[tuple[float, float], ...], target: float) -> float | None:
    for seconds, objective in history:
        if objective <= target + 1e-9:
            return seconds
    return None


def run(names: list[str], seeds: list[int], time_limit: float, workers: int) -> list[dict]:
    records = []
    for name in names:
        target = published_objective(load_instance(name))  # by content: an edited file has none
        for seed in seeds:
            for formulation in ("tight", "paper"):
                result = solve(
                    name, formulation=formulation, time_limit=time_limit, workers=workers, seed=seed
                )
                record = {
                    "instance": name,
                    "formulation": formulation,
                    "seed": seed,
                    "status": result.status,
                    "objective": result.objective,
                    "bound": result.bound,
                    "runtime_s": round(result.runtime, 3),
                    "time_to_cplex_s": None if target is None else time_to_reach(result.history, target),
                    "proved_s": round(result.runtime, 3) if result.status == "optimal" else None,
                }
                records.append(record)
                print(json.dumps(record), file=sys.stderr, flush=True)
    return records


def _median(values: list[float | None]) -> str:
    known = [v for v in values if v is not None]
    if len(known) < len(values):  # some runs never got there: the median is not a number
        return f"{statistics.median(known):.2f} ({len(known)}/{len(values)})" if known else "never"
    return f"{statistics.median(known):.2f}"


def table(records: list[dict]) -> str:
    lines = [
        "| instance | CPLEX | formulation | best objective | final bound | median time to CPLEX value (s) "
        "| median time to proof (s) |",
        "|---|---|---|---|---|---|---|",
    ]
    for name in dict.fromkeys(r["instance"] for r in records):
        for formulation in ("tight", "paper"):
            runs = [r for r in records if r["instance"] == name and r["formulation"] == formulation]
            objectives = [r["objective"] for r in runs if r["objective"] is not None]
            bounds = [r["bound"] for r in runs if r["bound"] is not None]
            lines.append(
                f"| {name} | {published_objective(load_instance(name)) or '-'} | {formulation} "
                f"| {min(objectives) if objectives else '-'} | {max(bounds) if bounds else '-'} "
                f"| {_median([r['time_to_cplex_s'] for r in runs])} "
                f"| {_median([r['proved_s'] for r in runs])} |"
            )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--instances", nargs="*", default=None, help="default: every paper instance")
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--time-limit", type=float, default=60.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/cold_start.json"))
    args = parser.parse_args()
    names = args.instances or bundled_names()
    records = run(names, args.seeds, args.time_limit, args.workers)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(records, indent=2))
    print(table(records))


if __name__ == "__main__":
    main()
