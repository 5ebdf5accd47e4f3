"""Re-planning paper-21agv after one delay: a validated timetable in under a second.

A base plan is solved once; then, for several moments ``now`` and several AGVs still to move,
one AGV is delayed at the next zone it has not entered, and the plan is re-made with
``Scheduler(time_limit=..., workers=2).reschedule``. For each re-plan: the wall time of the
whole call (the figure that must stay under 1 s), when the first validated timetable existed
(the repaired previous plan, or else the solver's first solution), its objective, and the final
objective. A cold re-plan (no warm start) runs alongside for comparison, and with ``--policy``
(``rule:fcfs``, ``bundled``, ...) a re-plan whose policy also proposes the future (the better of
its plan and the repaired one is the hint): how often its plan was valid and was the hint.

    python benchmarks/reschedule.py --time-limit 0.7 --workers 2 --out reschedule.json
    python benchmarks/reschedule.py --policy rule:fcfs bundled

``--time-limit`` is the re-plan's whole budget (preparation included); building the CP-SAT
model comes on top, which is why 0.7 s leaves margin under the 1 s target on a loaded machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

from agv_rl.changes import Delay
from agv_rl.result import Result
from agv_rl.schedule import Schedule
from agv_rl.scheduler import Scheduler


def delays_at(plan: Schedule, now: int, count: int, amount: int) -> list[Delay]:
    """The first ``count`` AGVs (by id) with a zone still ahead: delay their next one."""
    chosen = []
    for agv in plan.instance.agvs:
        ahead = [zone for zone in agv.route if plan.enter[(agv.id, zone)] >= now]
        if ahead:
            chosen.append(Delay(agv.id, ahead[0], plan.enter[(agv.id, ahead[0])] + amount))
        if len(chosen) == count:
            break
    return chosen


def measure(scheduler: Scheduler, plan: Result, now: int, delay: Delay) -> dict:
    began = time.perf_counter()
    result = scheduler.reschedule(plan, now=now, changes=[delay])
    wall = time.perf_counter() - began
    valid = result.schedule is not None and not result.schedule.violations()
    timings = result.info["timings"]
    replan = result.info["replan"]
    warm = result.info.get("warm_start") or {}
    hints = [replan["hint_objective"] if replan["hint_feasible"] else None, warm.get("objective")]
    valid_hints = [h for h in hints if h is not None]
    from_hint = scheduler.warm_start is not None and valid_hints  # cold runs ignore the hints
    first_objective = min(valid_hints) if from_hint else (result.history[0][1] if result.history else None)
    return {
        "now": now,
        "delay": delay.to_dict(),
        "status": result.status,
        "validated": valid,
        "wall_s": round(wall, 4),
        "first_valid_s": timings["first_valid_s"],
        "first_objective": first_objective,
        "final_objective": result.objective,
        "committed": len(replan["committed"]),
        "repaired_objective": replan["hint_objective"],
        "policy_objective": warm.get("objective"),
        "policy_hint": warm.get("used_as_hint"),
        "policy_s": warm.get("propose_s"),
    }


def run(args: argparse.Namespace) -> list[dict]:
    base = Scheduler(time_limit=args.base_time_limit, workers=args.workers).schedule(args.instance)
    print(f"base plan: {base.status}, objective {base.objective:.6g} ({args.base_time_limit} s)")
    warm = Scheduler(time_limit=args.time_limit, workers=args.workers, warm_start="hint")
    cold = Scheduler(time_limit=args.time_limit, workers=args.workers, warm_start=None)
    starts = [("warm", warm), ("cold", cold)] + [
        (policy, Scheduler(policy=policy, time_limit=args.time_limit, workers=args.workers))
        for policy in args.policy
    ]
    records = []
    for now in args.now:
        for delay in delays_at(base.schedule, now, args.per_moment, args.amount):
            for name, scheduler in starts:
                record = {"start": name, **measure(scheduler, base, now, delay)}
                records.append(record)
                print(
                    f"  now={now:>3} delay AGV {delay.agv!s:>3} at {delay.zone} to {delay.earliest_enter:>3}"
                    f"  {name}: wall {record['wall_s']:.3f} s, first valid {record['first_valid_s']} s "
                    f"(obj {record['first_objective']}), final {record['final_objective']} "
                    f"[{record['status']}, validated={record['validated']}]"
                )
    return records


def summary(records: list[dict], policies: list[str]) -> dict:
    out = {}
    for start in ["warm", "cold", *policies]:
        rows = [r for r in records if r["start"] == start]
        firsts = [r["first_valid_s"] for r in rows if r["first_valid_s"] is not None]
        out[start] = {
            "runs": len(rows),
            "all_validated": all(r["validated"] for r in rows),
            "max_wall_s": max(r["wall_s"] for r in rows),
            "median_first_valid_s": statistics.median(firsts) if firsts else None,
            "max_first_valid_s": max(firsts) if firsts else None,
            "median_final_objective": statistics.median(r["final_objective"] for r in rows),
        }
        if start in policies:
            out[start].update(
                policy_plan_valid=sum(r["policy_objective"] is not None for r in rows),
                policy_plan_was_hint=sum(bool(r["policy_hint"]) for r in rows),
                median_policy_s=statistics.median(r["policy_s"] for r in rows),
                final_no_worse_than_warm=sum(
                    r["final_objective"] <= w["final_objective"] + 1e-9
                    for r, w in zip(rows, [q for q in records if q["start"] == "warm"], strict=True)
                ),
            )
    return out


def main() -> int:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--instance", default="paper-21agv")
    parser.add_argument(
        "--time-limit", type=float, default=0.7, help="re-plan budget, preparation included (s)"
    )
    parser.add_argument("--base-time-limit", type=float, default=10.0, help="base plan solve limit (s)")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--now", type=int, nargs="+", default=[5, 10, 15, 20])
    parser.add_argument("--per-moment", type=int, default=3, help="delayed AGVs tried per moment")
    parser.add_argument("--amount", type=int, default=8, help="delay in time units")
    parser.add_argument(
        "--policy", nargs="*", default=[], help="policies that also propose the future (rule:NAME, bundled)"
    )
    parser.add_argument("--out", type=Path)
    args = parser.parse_args()
    records = run(args)
    figures = summary(records, args.policy)
    print(json.dumps(figures, indent=2))
    if args.out:
        args.out.write_text(json.dumps({"summary": figures, "runs": records}, indent=2) + "\n")
    return 0 if figures["warm"]["all_validated"] and figures["warm"]["max_wall_s"] < 1.0 else 1


if __name__ == "__main__":
    sys.exit(main())
