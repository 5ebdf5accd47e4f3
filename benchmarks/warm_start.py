"""Warm-started against cold CP-SAT on the paper instances, in one process.

Runs ``agv_rl.evaluation`` (the same code as ``agv-rl evaluate``) with every method interleaved,
then reports per instance the median time to the best-known objective of each method and its
ratio to cold's (below 1: faster than cold). A method that never reached the target in a
repeat counts as slower than any that did.

With ``--intervals REFERENCE`` it also gives a 90% bootstrap interval of each median and of the
ratio of REFERENCE's median to the method's (above 1: faster than REFERENCE), resampling the
repeats (a repeat's methods together, as they ran under the same seed). CP-SAT's time to a target
spreads widely between seeds (0.18 to 1.58 s to 17.55 on paper-21agv from FCFS's hint over 21
repeats), so a median of 7 can differ from the next run's by more than the methods differ.

    python benchmarks/warm_start.py --repeats 7 --time-limit 15 --workers 2
    python benchmarks/warm_start.py --instances paper-21agv --repeats 21 --time-limit 4 --workers 2 \
        --methods cold ppo+hint rule:fcfs+hint rule:random@guard+hint --intervals rule:fcfs+hint
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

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


def _times(records: list, instance: str, method: str) -> np.ndarray:
    """Times to the best known by repeat (never reached: infinite)."""
    runs = sorted(
        (r for r in records if r.instance == instance and r.method == method), key=lambda r: r.repeat
    )
    return np.array([np.inf if r.time_to_best_s is None else r.time_to_best_s for r in runs])


def _low(values: np.ndarray) -> float:
    return float(np.quantile(values, 0.05, method="lower"))


def _high(values: np.ndarray) -> float:
    return float(np.quantile(values, 0.95, method="higher"))


def _seconds(value: float) -> str:
    return "never" if np.isinf(value) else f"{value:.3f}"


def intervals(
    records: list,
    instances: list[str],
    methods: list[str],
    reference: str,
    resamples: int = 4000,
    seed: int = 0,
) -> str:
    """90% bootstrap intervals of each method's median and of REFERENCE's median over it."""
    lines = [
        f"| instance | method | median (s) | 90% interval | {reference} / method | 90% interval |",
        "|---|---|---|---|---|---|",
    ]
    rng = np.random.default_rng(seed)
    for name in instances:
        times = {method: _times(records, name, method) for method in methods}
        repeats = min(len(t) for t in times.values())
        draws = rng.integers(0, repeats, size=(resamples, repeats))  # paired: one draw for all methods
        medians = {method: np.median(t[:repeats][draws], axis=1) for method, t in times.items()}
        for method in methods:
            with np.errstate(invalid="ignore"):  # never reached by both: no ratio
                ratio = medians[reference] / medians[method]
            # the order statistics themselves (no interpolation, which a repeat that never
            # reached the target, an infinite time, would turn into nan)
            low, high = _low(medians[method]), _high(medians[method])
            ratio = ratio[~np.isnan(ratio)]
            ratios = "-" if not ratio.size else f"{_low(ratio):.2f} to {_high(ratio):.2f}"
            median, median_reference = float(np.median(times[method])), float(np.median(times[reference]))
            with np.errstate(invalid="ignore"):
                point = median_reference / median
            lines.append(
                f"| {name} | {method} | {_seconds(median)} | {_seconds(low)} to {_seconds(high)} | "
                f"{'-' if np.isnan(point) else f'{point:.2f}'} | {ratios} |"
            )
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
    parser.add_argument(
        "--intervals",
        metavar="REFERENCE",
        help="also give 90%% bootstrap intervals of the medians and of REFERENCE's median over each "
        "method's (REFERENCE: one of --methods)",
    )
    args = parser.parse_args()
    if args.intervals is not None and args.intervals not in args.methods:
        parser.error(f"--intervals: must be one of --methods (got {args.intervals!r})")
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
    if args.intervals is not None:
        print()
        print(intervals(records, args.instances, args.methods, args.intervals))


if __name__ == "__main__":
    main()
