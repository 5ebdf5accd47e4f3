"""Warm-started against cold CP-SAT on the paper instances, in one process.

Runs ``agv_rl.evaluation`` (the same code as ``agv-rl evaluate``) with every method interleaved,
then reports per instance the median time to the best-known objective of each method and its
ratio to cold's (below 1: faster than cold). A method that never reached the target in a
repeat counts as slower than any that did.

    python benchmarks/warm_start.py --repeats 7 --time-limit 15 --workers 2
"""

from __future__ import annotations

import argparse
from pathlib import Path

from agv_rl.catalog import load_instance
from agv_rl.evaluation import evaluate, markdown_table, median_missing_last, stderr_progress, write_outputs

# ppo is guarded by default (agv_rl.policies.guard); the @raw policy and guarded non-learned
# choosers (a rule, and random choices) show how much of a warm start is the policy's own
METHODS = [
    "cold",
    "ppo@raw+hint",
    "ppo+hint",
    "ppo+fix",
    "rule:least_slack+hint",
    "rule:shortest_remaining@guard+hint",
    "rule:random@guard+hint",
]


def speedups(records: list, instances: list[str], methods: list[str]) -> str:
    lines = ["| instance | method | median time to best known (s) | cold / method |", "|---|---|---|---|"]
    for name in instances:
        cold = median_missing_last(
            [r.time_to_best_s for r in records if r.instance == name and r.method == "cold"]
        )
        for method in methods:
            median = median_missing_last(
                [r.time_to_best_s for r in records if r.instance == name and r.method == method]
            )
            if median is None:
                ratio = "never (median)"
            elif cold is None:
                ratio = "cold never did"
            else:
                ratio = f"{cold / median:.2f}x"
            lines.append(f"| {name} | {method} | {'-' if median is None else f'{median:.3f}'} | {ratio} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument(
        "--instances",
        nargs="*",
        default=["paper-12agv", "paper-15agv", "paper-21agv"],
        help="bundled names or paths (default: paper-12agv paper-15agv paper-21agv)",
    )
    parser.add_argument(
        "--methods", nargs="*", default=METHODS, help=f"evaluation methods (default: {' '.join(METHODS)})"
    )
    parser.add_argument("--repeats", type=int, default=7, help="repeats of every method (default: 7)")
    parser.add_argument("--time-limit", type=float, default=15.0, help="seconds per run (default: 15)")
    parser.add_argument("--workers", type=int, default=2, help="CP-SAT workers (default: 2)")
    parser.add_argument("--samples", type=int, default=1, help="policy rollouts per proposal (default: 1)")
    parser.add_argument(
        "--out",
        type=Path,
        default=Path("benchmarks/results/warm_start"),
        help="folder for results.json, table.md and the plot (default: benchmarks/results/warm_start)",
    )
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    args = parser.parse_args()
    instances = [load_instance(name) for name in args.instances]
    records = evaluate(
        instances,
        args.methods,
        time_limit=args.time_limit,
        repeats=args.repeats,
        workers=args.workers,
        samples=args.samples,
        progress=None if args.quiet else stderr_progress,  # stderr: stdout carries only the tables
    )
    write_outputs(records, args.out)
    print(markdown_table(records))
    print()
    print(speedups(records, args.instances, args.methods))


if __name__ == "__main__":
    main()
