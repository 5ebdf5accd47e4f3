"""Speed of the first-come guard's look-ahead: the flat completion against the process's own.

Every guarded rollout is run twice in one process, interleaved: with today's guard, whose
look-aheads are finished over flat arrays (:mod:`agv_rl.first_come`) and given up early on
bounds, and with the reference guard kept below, which copies the process and finishes the copy
with :meth:`DispatchProcess.finish_first_come` (the guard before the flat completion). Both must
make the same choices and end on the same timetable; the table says so, with the median seconds
of each and their ratio.

    python benchmarks/guard_speed.py                       # factory, 200 and 500 AGVs, seed 7
    python benchmarks/guard_speed.py --agvs 200 --repeats 3 --proposers ppo rule:least_slack@guard
"""

from __future__ import annotations

import argparse
import statistics
import time
from contextlib import contextmanager
from dataclasses import dataclass

import agv_rl.policies.base as rollouts
from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.generators import generate
from agv_rl.policies.base import Rollout, rollout
from agv_rl.policies.guard import FIRST_COME, FirstComeGuard, Outcome
from agv_rl.proposers import ProposerSpec, resolve


class ReferenceGuard(FirstComeGuard):
    """The guard as it was: a copy of the process per look-ahead, finished by the process."""

    def __init__(self, process: DispatchProcess, encoder: Encoder) -> None:
        self._encoder = encoder
        twin = process.clone(bounds=False)
        twin.finish_first_come()
        self.standing = Outcome(twin.window_excess, twin.objective())
        self.checks = 0
        self.overruled = 0

    def vet(self, process: DispatchProcess, action: int) -> int:
        if action == FIRST_COME:
            return action
        twin = process.clone(bounds=False)
        self._encoder.apply(twin, action)
        self.checks += 1
        if twin.finish_first_come(give_up_above=self.standing.window_excess):
            outcome = Outcome(twin.window_excess, twin.objective())
            if outcome.at_least_as_good_as(self.standing):
                self.standing = outcome
                return action
        self.overruled += 1
        return FIRST_COME


@contextmanager
def reference_guard():
    """Rollouts built in this block use :class:`ReferenceGuard`."""
    rollouts.FirstComeGuard = ReferenceGuard
    try:
        yield
    finally:
        rollouts.FirstComeGuard = FirstComeGuard


@dataclass(frozen=True)
class Row:
    proposer: str
    agvs: int
    decisions: int
    overruled: int
    objective: float
    identical: bool
    seconds: float
    reference_seconds: float


def guarded(spec: str, instance) -> Rollout:
    policy, max_agvs = resolve(spec)
    return rollout(policy, instance, max_agvs=max_agvs or None, guard=True)


def measure(spec: str, agvs: int, seed: int, repeats: int) -> Row:
    if not ProposerSpec.parse(spec).guard:
        raise SystemExit(f"{spec} does not run under the first-come guard")
    instance = generate("factory", agvs, seed)
    resolve(spec)  # load a bundle before timing
    new, old = [], []
    identical = True
    for _ in range(repeats):
        start = time.perf_counter()
        fast = guarded(spec, instance)
        new.append(time.perf_counter() - start)
        with reference_guard():
            start = time.perf_counter()
            slow = guarded(spec, instance)
            old.append(time.perf_counter() - start)
        identical &= (fast.actions, fast.zone_orders, fast.objective, fast.window_excess) == (
            slow.actions,
            slow.zone_orders,
            slow.objective,
            slow.window_excess,
        )
    return Row(
        spec,
        agvs,
        fast.decisions,
        fast.overruled,
        fast.objective,
        identical,
        statistics.median(new),
        statistics.median(old),
    )


def table(rows: list[Row]) -> str:
    lines = [
        "| proposer | AGVs | decisions | overruled | objective | same choices | flat s | reference s "
        "| speed-up |",
        "| --- | ---: | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r.proposer} | {r.agvs} | {r.decisions} | {r.overruled} | {r.objective:.2f} | "
            f"{'yes' if r.identical else 'NO'} | {r.seconds:.2f} | {r.reference_seconds:.2f} | "
            f"{r.reference_seconds / r.seconds:.1f}x |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agvs", type=int, nargs="+", default=[200, 500])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--repeats", type=int, default=3, help="runs of each guard (median)")
    parser.add_argument(
        "--proposers", nargs="+", default=["ppo", "rule:fcfs@guard", "rule:least_slack@guard"]
    )
    args = parser.parse_args()
    rows = []
    for agvs in args.agvs:
        for spec in args.proposers:
            rows.append(measure(spec, agvs, args.seed, args.repeats))
            print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    if not all(row.identical for row in rows):
        raise SystemExit("the flat guard chose differently from the reference guard")


if __name__ == "__main__":
    main()
