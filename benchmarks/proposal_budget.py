"""A warm start's proposal under a time limit: cut at a share of it, or let it run to its end.

Before, a warm start's proposal always ran to its end and the solver had what was left: at 500
AGVs the guarded policy takes 5 to 12 s to propose, so ``--time-limit 5`` was overrun and the LNS
never ran. Now the proposal may take ``PROPOSAL_SHARE`` of the limit and then finishes first
come, first served (``agv_rl.proposers.propose(time_budget=...)``). Per instance and limit, in
one process, this runs ``rule:fcfs+lns`` (the baseline), ``ppo+lns`` with its proposal uncut
(the old behaviour) and ``ppo+lns`` with each share given, and reports the objective, the wall
time (did it keep the limit?), the decisions the policy made before the cut and the LNS steps,
and the ratio of each objective to ``rule:fcfs+lns``'s (below 1: better).

    python benchmarks/proposal_budget.py --size 500 --seeds 1 2 3 4 5 --limits 5 10 --shares 0.5 0.8 0.9
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from pathlib import Path

from agv_rl.generators import generate
from agv_rl.instance import Instance
from agv_rl.proposers import propose
from agv_rl.warmstart import solve_warm

BASELINE, UNCUT = "rule:fcfs+lns", "ppo+lns uncut"


def one_run(instance: Instance, limit: float, share: float | None, proposer: str, workers: int) -> dict:
    """``proposer+lns`` under ``limit``, the proposal cut at ``share`` of it (None: never)."""
    began = time.perf_counter()
    budget = None if share is None else share * limit
    proposal = propose(proposer, instance, fallback=True, time_budget=budget)
    result = solve_warm(
        instance, proposal, mode="lns", time_limit=max(0.05, limit - proposal.seconds), workers=workers
    ).checked()
    return {
        "objective": result.objective,
        "wall_s": round(time.perf_counter() - began, 2),
        "propose_s": round(proposal.seconds, 2),
        "cut_after": proposal.cut_after,
        "steps": result.info["lns"]["steps"],
        "start": result.info["lns"]["start"]["objective"],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--size", type=int, default=500, help="AGVs per instance (default 500)")
    parser.add_argument("--families", nargs="+", default=["factory", "line"], help="(default factory line)")
    parser.add_argument("--seeds", type=int, nargs="+", default=[1, 2, 3, 4, 5], help="(default 1 to 5)")
    parser.add_argument("--limits", type=float, nargs="+", default=[5.0, 10.0], help="seconds (default 5 10)")
    parser.add_argument(
        "--shares",
        type=float,
        nargs="+",
        default=[0.5, 0.8, 0.9],
        help="proposal shares (default 0.5 0.8 0.9)",
    )
    parser.add_argument("--workers", type=int, default=2, help="CP-SAT workers (default 2)")
    parser.add_argument("--window-slack", type=float, default=1.0, help="the generators' (default 1)")
    parser.add_argument("--out", type=Path, default=None, help="write every run as JSON lines here")
    args = parser.parse_args()
    propose("ppo", generate("factory", 30, 1))  # load the bundle and compile, outside the timings
    variants = [(BASELINE, "rule:fcfs", None), (UNCUT, "ppo", None)]
    variants += [(f"ppo+lns share {share:g}", "ppo", share) for share in args.shares]
    rows = []
    for family in args.families:
        for seed in args.seeds:
            instance = generate(family, args.size, seed, window_slack=args.window_slack)
            for limit in args.limits:
                for name, proposer, share in variants:
                    row = {"instance": instance.name, "limit": limit, "method": name}
                    row.update(one_run(instance, limit, share, proposer, args.workers))
                    rows.append(row)
                    print(json.dumps(row), flush=True)
    if args.out is not None:
        args.out.write_text("".join(json.dumps(row) + "\n" for row in rows))
    print(summary(rows, [name for name, _, _ in variants], args.limits))


def summary(rows: list[dict], methods: list[str], limits: list[float]) -> str:
    lines = [
        "| limit | method | mean ratio to rule:fcfs+lns | better on | mean wall s (max) | proposal cut on |",
        "|---|---|---|---|---|---|",
    ]
    for limit in limits:
        at = [r for r in rows if r["limit"] == limit]
        base = {r["instance"]: r["objective"] for r in at if r["method"] == BASELINE}
        for method in methods:
            mine = [r for r in at if r["method"] == method]
            ratios = [r["objective"] / base[r["instance"]] for r in mine]
            better = sum(ratio < 1 - 1e-9 for ratio in ratios)
            walls = [r["wall_s"] for r in mine]
            cut = sum(r["cut_after"] is not None for r in mine)
            lines.append(
                f"| {limit:g} s | {method} | {statistics.mean(ratios):.4f} | {better} of {len(mine)} | "
                f"{statistics.mean(walls):.2f} ({max(walls):.2f}) | {cut} of {len(mine)} |"
            )
    return "\n".join(lines)


if __name__ == "__main__":
    main()
