"""qubo-sa cold vs warm-started on the paper instances, next to the paper's D-Wave figures.

Every run samples the paper's QUBO (dimod.cqm_to_bqm, penalty 5: the paper's Table 1 model)
with dwave-samplers' simulated annealing and judges every read with our validator:

* cold: random initial states, dwave-samplers' default beta range;
* warm, orders fixed: a dispatching rule's orders fix every order variable (the QUBO keeps
  only the timing part) and every read starts from the rule's earliest timetable, annealed at
  low temperature (``warm_beta_range``);
* warm, orders free: the full QUBO, every read starting from the same timetable.

The paper's columns come from ``reference.json``: D-Wave's hybrid CQM solver (median run time,
mean feasible share, median and minimum best objective over 10 runs) and CPLEX's objective.

    .venv/bin/python benchmarks/qubo.py --reads 16 --seed 0 --out benchmarks/results/qubo.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

from agv_rl.catalog import load_instance, published
from agv_rl.solvers import solve

INSTANCES = [
    "paper-2agv",
    "paper-4agv",
    "paper-6agv",
    "paper-7agv",
    "paper-12agv",
    "paper-15agv",
    "paper-21agv",
]


def sample(name: str, reads: int, sweeps: int, seed: int, **options: Any) -> dict[str, Any]:
    started = time.perf_counter()
    result = solve(name, "qubo-sa", num_reads=reads, num_sweeps=sweeps, seed=seed, **options)
    info = result.info
    return {
        "feasible_share": info["feasible_share"],
        "sampler_feasible_share": info["sampler_feasible_share"],
        "best": result.objective,
        "seconds": round(time.perf_counter() - started, 2),
        "qubo_variables": info["qubo"]["variables"],
        "beta_range": info["parameters"]["beta_range"],
        "warm_start": info["warm_start"],
    }


def run(names: list[str], reads: int, sweeps: int, seed: int, rule: str) -> list[dict[str, Any]]:
    records = []
    for name in names:
        warm_source = solve(name, rule)  # computed once, used by both warm runs
        figures = published(load_instance(name))  # by content, not by name
        record: dict[str, Any] = {
            "instance": name,
            "paper": figures.get("dwave_cqm"),
            "cplex_objective": figures.get("cplex_objective"),
            "rule": rule,
            "rule_objective": warm_source.objective,
            "cold": sample(name, reads, sweeps, seed),
        }
        if warm_source.schedule is not None:
            record["warm_fixed"] = sample(name, reads, sweeps, seed, warm_start=warm_source, fix_share=1.0)
            record["warm_free"] = sample(name, reads, sweeps, seed, warm_start=warm_source, fix_share=0.0)
        records.append(record)
        print(json.dumps(record), file=sys.stderr, flush=True)
    return records


def _share(run: dict[str, Any] | None) -> str:
    return "-" if run is None else f"{100 * run['feasible_share']:.0f}%"


def _objective(value: float | None) -> str:
    return "none" if value is None else f"{value:.4g}"


def _rule_cell(record: dict[str, Any]) -> str:
    """The rule's objective, and how many paper-model rows its (valid) timetable breaks: the
    rows that the paper's M cuts, which keep a warm start with free orders out of the QUBO."""
    text = f"{record['rule']} {_objective(record['rule_objective'])}"
    warm = (record.get("warm_fixed") or {}).get("warm_start")
    if warm and warm["rows_cut_by_big_m"]:
        text += f" ({warm['rows_cut_by_big_m']} rows cut by M)"
    return text


def table(records: list[dict[str, Any]], reads: int, sweeps: int) -> str:
    header = (
        "| instance | D-Wave CQM (paper): s / feasible / median best / min best | CPLEX "
        "| qubo-sa cold: feasible / best / s | rule | qubo-sa warm, orders fixed: feasible / best / s "
        "| qubo-sa warm, orders free: feasible / best / s |"
    )
    lines = [
        f"qubo-sa: {reads} reads x {sweeps} sweeps per run; feasible = share of reads our validator accepts",
        "",
        header,
        "|" + "---|" * 7,
    ]
    for r in records:
        paper = r["paper"] or {}
        best = (_objective(paper.get("median_best_objective")), _objective(paper.get("min_best_objective")))
        dwave = (
            f"{paper.get('median_run_time_s', '-')} / {100 * paper.get('feasible_fraction', 0):.0f}% / "
            f"{best[0]} / {best[1]}"
        )
        cells = [r["instance"], dwave, _objective(r["cplex_objective"])]
        for key in ("cold", "warm_fixed", "warm_free"):
            run = r.get(key)
            cell = "-" if run is None else f"{_share(run)} / {_objective(run['best'])} / {run['seconds']}"
            cells.append(cell)
            if key == "cold":
                cells.append(_rule_cell(r))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--instances", nargs="+", default=INSTANCES)
    parser.add_argument("--reads", type=int, default=16)
    parser.add_argument("--sweeps", type=int, default=1000)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--rule", default="rule:fcfs", help="warm-start source (any solver name)")
    parser.add_argument("--out", type=Path, help="also write the records as JSON here")
    args = parser.parse_args()
    records = run(args.instances, args.reads, args.sweeps, args.seed, args.rule)
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(records, indent=2) + "\n", encoding="utf-8")
    print(table(records, args.reads, args.sweeps))
    return 0


if __name__ == "__main__":
    sys.exit(main())
