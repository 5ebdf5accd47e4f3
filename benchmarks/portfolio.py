"""Two searches as one: which share of a search's time should the policy's rollouts get, beside
Smith's rule's? Read from recorded rollouts (``benchmarks/search_curves.py --save``), no solving.

A best-of-K proposal draws its rollouts one after another from one seeded generator, so a
search that takes its next rollout from one of two such sequences (the policy's and Smith's rule
as a distribution, each in its own order) makes exactly the rollouts the two recorded sequences
hold, at the seconds they took. This reads, per instance, each schedule's best within a time
budget against the control's (Smith's rule's sampled search alone) best within the same budget.
The budget is the seconds of the method's first ``--budget-rollouts`` rollouts (default: all it
recorded), as ``search_curves.py`` reads "same time".

Schedules (``--schedules``; each rollout that does not fit in the budget ends the schedule):

``method``       the policy's rollouts alone (``search_curves.py``'s own read)
``control``      Smith's rule's alone (1.0 by definition: the check)
``alternate``    the policy's greedy, Smith's greedy, then one of each in turn
``greedy+control``  the policy's greedy rollout, then Smith's rollouts
``race``         both greedy rollouts, then the rest from the search whose greedy rollout was
                 better (the policy's on a tie): ``ppo-race`` (:mod:`agv_rl.race`), which makes
                 exactly these rollouts (``tests/test_race.py``)

    python benchmarks/search_curves.py --instances 20 --first-seed 30000000 --samples 8 \\
        --control-samples 14 --save runs/curves-tuning.jsonl
    python benchmarks/portfolio.py runs/curves-tuning.jsonl
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
from collections.abc import Callable, Sequence

from against_control import summary
from search_curves import Curve, ratio

SCHEDULES = ("method", "control", "alternate", "greedy+control", "race")


# which search the next rollout comes from (0: the method's, 1: the control's), given the rollouts
# taken so far from each and each one's best so far
Chooser = Callable[[list[int], list[float]], int]


def _alternate(taken: list[int], best: list[float]) -> int:
    return 0 if taken[0] <= taken[1] else 1


def _greedy_then_control(taken: list[int], best: list[float]) -> int:
    return 0 if taken[0] == 0 else 1


def _race(taken: list[int], best: list[float]) -> int:
    """``ppo-race``'s schedule (:func:`agv_rl.race.next_runner`): both greedy rollouts, then only
    the search whose greedy rollout was better (while it runs, its best only falls, so the best
    so far picks the same search)."""
    if taken[0] == 0 or taken[1] == 0:
        return 0 if taken[0] == 0 else 1
    return 0 if best[0] <= best[1] else 1


CHOOSERS: dict[str, Chooser] = {
    "method": lambda taken, best: 0,
    "control": lambda taken, best: 1,
    "alternate": _alternate,
    "greedy+control": _greedy_then_control,
    "race": _race,
}


def best_within(searches: Sequence[Curve], choose: Chooser, budget: float) -> tuple[float, list[int]]:
    """The best objective a schedule reaches within ``budget`` seconds (at least its first
    rollout), and how many rollouts it took from each search."""
    taken, best, spent = [0, 0], [math.inf, math.inf], 0.0
    while True:
        arm = choose(taken, best)
        search = searches[arm]
        if taken[arm] == len(search.objectives):  # this search's record ran out
            if spent >= budget - 1e-9:  # the budget is spent anyway: no more would fit
                return min(best), taken
            raise RecordTooShort(arm)
        took = search.seconds[taken[arm]]
        if sum(taken) and spent + took > budget + 1e-9:
            return min(best), taken
        best[arm] = min(best[arm], search.objectives[taken[arm]])
        taken[arm] += 1
        spent += took


class RecordTooShort(Exception):
    """A schedule wanted more rollouts of one search than were recorded."""


def read(path: str) -> list[dict]:
    with open(path) as lines:
        return [json.loads(line) for line in lines if line.strip()]


def _recorded(search: dict) -> Curve:
    """One search's rollouts as ``search_curves.py --save`` wrote them (a broken window as null)."""
    objectives = tuple(math.inf if value is None else value for value in search["objectives"])
    return Curve(objectives, tuple(search["seconds"]))


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("records", nargs="+", help="files written by search_curves.py --save")
    parser.add_argument("--schedules", nargs="+", default=list(SCHEDULES), choices=SCHEDULES)
    parser.add_argument(
        "--budget-rollouts", type=int, help="the budget: the seconds of the method's first K rollouts"
    )
    args = parser.parse_args()
    if args.budget_rollouts is not None and args.budget_rollouts < 1:
        parser.error(f"--budget-rollouts: must be at least 1 (got {args.budget_rollouts})")
    rows: list[dict] = []
    for path in args.records:
        try:
            rows += read(path)
        except (OSError, ValueError, KeyError) as error:
            parser.error(f"{path}: {error}")
    if not rows:
        parser.error("no recorded instances")
    for name in dict.fromkeys(row["set"] for row in rows):
        _table(name, [row for row in rows if row["set"] == name], args)


def _table(name: str, rows: list[dict], args: argparse.Namespace) -> None:
    ratios: dict[str, list[float]] = {schedule: [] for schedule in args.schedules}
    shares: dict[str, list[float]] = {schedule: [] for schedule in args.schedules}
    method_name, control_name = rows[0]["searches"]
    skipped: list[str] = []
    families: list[str] = []  # each read instance's layout family (its name's first word)
    for row in rows:
        method, control = (_recorded(row["searches"][key]) for key in (method_name, control_name))
        count = len(method.seconds) if args.budget_rollouts is None else args.budget_rollouts
        budget = sum(method.seconds[:count])
        try:
            reference, _ = best_within((method, control), CHOOSERS["control"], budget)
            found = {
                schedule: best_within((method, control), CHOOSERS[schedule], budget)
                for schedule in args.schedules
            }
        except RecordTooShort as short:
            which = (method_name, control_name)[short.args[0]]
            skipped.append(f"{row['instance']} ({which})")
            continue
        for schedule, (best, taken) in found.items():
            ratios[schedule].append(ratio(best, reference))
            shares[schedule].append(taken[0] / sum(taken))
        families.append(row["instance"].split("-")[0])
    read_count = len(rows) - len(skipped)
    print(f"\n{read_count} {name} instances, against {control_name}'s search in the same seconds")
    if skipped:
        print(f"left out, a record too short for the budget (record more rollouts): {', '.join(skipped)}")
    if not read_count:
        return
    kinds = sorted(set(families))
    by_family = " | ".join(kinds)
    print(
        "| schedule | mean / median / better / worse | sign test p | the method's share of the rollouts "
        f"| {by_family} |"
    )
    print("|---|---|---:|---:|" + "---|" * len(kinds))
    for schedule in args.schedules:
        found = ratios[schedule]
        parts = [summary([r for r, f in zip(found, families, strict=True) if f == kind]) for kind in kinds]
        print(
            f"| {schedule} | {summary(found)} | {sign_test(found):.3f} | "
            f"{statistics.mean(shares[schedule]):.2f} | {' | '.join(parts)} |"
        )


def sign_test(ratios: Sequence[float]) -> float:
    """The two-sided exact sign test's p of as many ratios below 1 against above (ties left out):
    how often a fair coin would split at least this unevenly."""
    better = sum(r < 1 - 1e-9 for r in ratios)
    worse = sum(r > 1 + 1e-9 for r in ratios)
    count, fewer = better + worse, min(better, worse)
    if count == 0:
        return 1.0
    tail = sum(math.comb(count, k) for k in range(fewer + 1)) / 2**count
    return min(1.0, 2 * tail)


if __name__ == "__main__":
    main()
