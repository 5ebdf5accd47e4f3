"""The earliest timetable of given zone orders: the compiled path against the plain one (issue 11).

    python benchmarks/timetable_speed.py --sizes 100 200 500 --repeats 21

For each generated instance (factory, line and loop layouts, window slack 1) the zone orders of
an FCFS rollout and of that rollout with a few adjacent pairs swapped (infeasible orders, which
the compiled path hands to the plain one for its error) are turned into their earliest
timetable by both paths, alternately, in one process. It reports the median milliseconds of
each and their ratio, and checks that both give the same times (or the same error). Large-
neighbourhood search takes one such timetable per kept sub-solution and per merge it tries.
"""

from __future__ import annotations

import argparse
import random
import statistics
import time

from agv_rl import timetable
from agv_rl.errors import OrdersInfeasible
from agv_rl.generators import generate
from agv_rl.policies.base import rollout
from agv_rl.policies.rules import make_policy
from agv_rl.timetable import earliest_timetable


def timed(instance, orders, compiled: bool):  # type: ignore[no-untyped-def]
    timetable.USE_COMPILED = compiled
    began = time.perf_counter()
    try:
        found = earliest_timetable(instance, orders)
        outcome = (dict(found.enter), dict(found.leave))
    except OrdersInfeasible as error:
        outcome = str(error)
    return time.perf_counter() - began, outcome


def swapped(orders, rng: random.Random):  # type: ignore[no-untyped-def]
    changed = {zone: list(order) for zone, order in orders.items()}
    busy = [zone for zone, order in changed.items() if len(order) > 1]
    for _ in range(3):
        order = changed[rng.choice(busy)]
        i = rng.randrange(len(order) - 1)
        order[i], order[i + 1] = order[i + 1], order[i]
    return changed


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--families", nargs="*", default=["factory", "line", "loop"])
    parser.add_argument("--sizes", nargs="*", type=int, default=[100, 200, 500])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--repeats", type=int, default=21)
    args = parser.parse_args()
    timetable.COMPILED_FROM_VISITS = 0
    print("| instance | orders | plain (ms) | compiled (ms) | ratio | same result |")
    print("|---|---|---:|---:|---:|---|")
    for family in args.families:
        for size in args.sizes:
            instance = generate(family, size, args.seed, window_slack=1)
            start = rollout(make_policy("fcfs"), instance).zone_orders
            cases = {"FCFS": start, "3 pairs swapped": swapped(start, random.Random(args.seed))}
            for label, orders in cases.items():
                timed(instance, orders, True)  # loads the kernel and builds the instance's tables
                seconds: dict[bool, list[float]] = {True: [], False: []}
                outcomes = set()
                for _ in range(args.repeats):
                    for compiled in (False, True):
                        spent, outcome = timed(instance, orders, compiled)
                        seconds[compiled].append(spent)
                        outcomes.add(repr(outcome))
                plain, fast = (1000 * statistics.median(seconds[c]) for c in (False, True))
                print(
                    f"| {family}-{size} | {label} | {plain:.2f} | {fast:.2f} | {fast / plain:.3f} "
                    f"| {'yes' if len(outcomes) == 1 else 'NO'} |",
                    flush=True,
                )
    timetable.USE_COMPILED = True


if __name__ == "__main__":
    main()
