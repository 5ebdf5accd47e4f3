"""LNS at a fixed time limit, the behaviour before against now, in one process (issue 11).

Every instance runs the LNS twice from the same proposal, with the same seed and limit: once
with ``LnsSettings`` switched back to the behaviour before (``--old``'s flags) and once with
the defaults, old first on every other instance and new first on the rest. Per instance and
variant it reports the steps, steps per second, where the seconds went (building sub-models,
CP-SAT, accepting), and the objective at 10 s and at the limit (read off the run's history);
then the ratio new/old per instance and their mean.

    nice -n 5 python benchmarks/lns_speed.py --seeds 1 2 3 4 5 --limit 30

The proposal (``rule:fcfs`` by default, as ``rule:fcfs+lns``) is made once per instance and
its seconds count against the limit, as in ``agv-rl evaluate``. ``--old '{}' --new JSON``
compares a change of settings against today's defaults instead.

Pure speed-ups that build the very same sub-model (tests/test_lns_submodel_start.py) are in
both variants, so steps per second here show only what the flags change; so is the compiled
earliest timetable (agv_rl.timetable_jit), unless ``--old-plain-timetable`` gives the old
variant the plain one. Runs are timed on a shared machine: the same configuration twice differs
by up to 5% on one instance at 30 s, so read the mean over instances, not one row.
"""

from __future__ import annotations

import argparse
import json
import statistics
from dataclasses import replace
from pathlib import Path

from agv_rl import timetable
from agv_rl.evaluation import objective_at
from agv_rl.generators import generate
from agv_rl.lns import solve_lns
from agv_rl.lns.search import LnsSettings
from agv_rl.proposers import propose

# the behaviour before this benchmark's changes, flag by flag (each documented on LnsSettings)
OLD = {
    "relabel_identical": False,
    "hint_literals": False,
    "sub_probing_level": None,
    "parallel": 1,
    "pipelined": False,
}


def run(
    instance, proposal, settings: LnsSettings, limit: float, workers: int, seed: int, compiled: bool = True
) -> dict:  # type: ignore[no-untyped-def]
    timetable.USE_COMPILED = compiled  # the earliest timetables by agv_rl.timetable_jit, or plain
    budget = max(0.05, limit - proposal.seconds)
    result = solve_lns(instance, proposal, time_limit=budget, workers=workers, seed=seed, settings=settings)
    assert result.schedule is not None and result.schedule.violations() == []
    lns = result.info["lns"]
    kinds = lns["kinds"].values()
    steps = lns["steps"]
    seconds = result.runtime - proposal.seconds
    return {
        "steps": steps,
        "steps_per_s": steps / seconds,
        "build_s": sum(k["mean_build_s"] * k["tries"] for k in kinds),
        "solve_s": sum(k["mean_solve_s"] * k["tries"] for k in kinds),
        "accept_s": lns["accept_s"],
        "improvements": lns["improvements"],
        "rejected_invalid": lns["rejected_invalid"],
        "merged": lns.get("merged", 0),  # improvements merged in from a round's other sub-models
        "at_10": objective_at(result, 10.0),
        "at_limit": result.objective,
    }


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--families", nargs="*", default=["factory", "line"])
    parser.add_argument("--agvs", type=int, default=200)
    parser.add_argument("--seeds", nargs="*", type=int, default=[1, 2, 3, 4, 5])
    parser.add_argument("--window-slack", type=float, default=1.0)
    parser.add_argument("--limit", type=float, default=30.0)
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--proposer", default="rule:fcfs")
    parser.add_argument(
        "--old", default=json.dumps(OLD), help="LnsSettings fields of the old behaviour (JSON)"
    )
    parser.add_argument("--new", default="{}", help="LnsSettings fields changed from the defaults (JSON)")
    parser.add_argument(
        "--old-plain-timetable",
        action="store_true",
        help="the old variant takes its earliest timetables by the plain path, not the compiled one",
    )
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results/lns_speed.json"))
    args = parser.parse_args()
    variants = {
        "old": replace(LnsSettings(), **json.loads(args.old)),
        "new": replace(LnsSettings(), **json.loads(args.new)),
    }
    rows = []
    for family in args.families:
        for seed in args.seeds:
            instance = generate(family, args.agvs, seed, window_slack=args.window_slack)
            proposal = propose(args.proposer, instance, seed=seed, samples=1, fallback=True)
            row = {"instance": f"{family}-{args.agvs}-s{seed}"}
            # which variant runs first alternates: the second run of an instance in a process
            # measured slower to build its sub-models in most pairs (an A/B with old first only)
            order = list(variants.items()) if len(rows) % 2 == 0 else list(reversed(variants.items()))
            for name, settings in order:
                compiled = not (name == "old" and args.old_plain_timetable)
                row[name] = run(instance, proposal, settings, args.limit, args.workers, seed, compiled)
                print(row["instance"], name, json.dumps(row[name], default=lambda v: round(v, 3)), flush=True)
            rows.append(row)
    print_table(rows, args.limit)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps({"args": {**vars(args), "out": str(args.out)}, "rows": rows}, indent=1))


def print_table(rows: list[dict], limit: float) -> None:
    print(f"\nLNS, old vs new, limit {limit:g} s (o/n: old/new; ratio: new/old, below 1 is better)")
    print(
        f"{'instance':16s} {'steps o/n':>11s} {'steps/s o/n':>12s} {'@10 s o/n':>17s} {'@limit o/n':>17s}",
        end="",
    )
    print(f" {'ratio@10':>9s} {'ratio@lim':>9s}")
    ratios: dict[str, list[float]] = {"steps_per_s": [], "at_10": [], "at_limit": []}
    for row in rows:
        old, new = row["old"], row["new"]
        r = {k: new[k] / old[k] if old[k] and new[k] is not None else None for k in ratios}
        for k, v in r.items():
            if v is not None:
                ratios[k].append(v)
        steps = f"{old['steps']:5d}/{new['steps']:<5d} {old['steps_per_s']:5.2f}/{new['steps_per_s']:<6.2f}"
        objectives = f"{_f(old['at_10'])}/{_f(new['at_10'])} {_f(old['at_limit'])}/{_f(new['at_limit'])}"
        print(
            f"{row['instance']:16s} {steps} {objectives} {_f(r['at_10'], 4):>9s} {_f(r['at_limit'], 4):>9s}"
        )
    means = {k: statistics.mean(v) if v else None for k, v in ratios.items()}
    print(f"mean ratio new/old: steps/s {_f(means['steps_per_s'], 3)}, ", end="")
    print(f"objective at 10 s {_f(means['at_10'], 4)}, at {limit:g} s {_f(means['at_limit'], 4)}")


def _f(value: float | None, digits: int = 2) -> str:
    return "-" if value is None else f"{value:.{digits}f}"


if __name__ == "__main__":
    main()
