"""Speed of the first-come guard's look-ahead: today's completion against a reference one.

Every guarded rollout is run twice in one process, interleaved: with today's guard, whose
look-aheads are finished over arrays by the compiled kernel (:mod:`agv_rl.first_come_jit`, when
numba is installed) and given up early on bounds, and with a reference, ``--reference``:

* ``python``: the same flat completion in plain Python (:func:`agv_rl.first_come.finish_python`);
* ``process``: the guard before the flat completion, kept below, which copies the process and
  finishes the copy with :meth:`DispatchProcess.finish_first_come`;
* ``each``: the one-step look-ahead (``@lookguard``'s fallback, ``rule:lookahead``, the auto
  guard's look-ahead guard) reading the process afresh for every candidate it lets pass, as it did
  before :meth:`DispatchProcess.first_come_outcomes` read it once for all of them.

Both must make the same choices and end on the same timetable; the table says so, with the
median seconds of each and their ratio. Proposers run as they do as solvers (``ppo`` under the
auto guard, ``ppo@rankguard`` under the ranked guard, ``ppo@guard`` under the first-come guard
alone), greedy.

    python benchmarks/guard_speed.py                       # factory, 200 and 500 AGVs, seed 7
    python benchmarks/guard_speed.py --reference python --window-slack 1 --families factory line
    python benchmarks/guard_speed.py --reference each --window-slack 1 --families factory line \
        --agvs 450 200 60 --proposers ppo rule:fcfs@lookguard rule:weighted_shortest@autoguard
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass

import agv_rl.policies.base as rollouts
from agv_rl import first_come
from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.generators import generate
from agv_rl.policies.base import Rollout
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

    def _stands(self, process: DispatchProcess, action: int) -> bool:
        if action == FIRST_COME:
            return True
        twin = process.clone(bounds=False)
        self._encoder.apply(twin, action)
        self.checks += 1
        if twin.finish_first_come(give_up_above=self.standing.window_excess):
            outcome = Outcome(twin.window_excess, twin.objective())
            if outcome.at_least_as_good_as(self.standing):
                self.standing = outcome
                return True
        return False


def outcomes_read_each_time(process: DispatchProcess) -> Callable[..., tuple[float, float] | None]:
    """:meth:`DispatchProcess.first_come_outcomes` as it was: every rank's completion reads the
    process again (:meth:`DispatchProcess.first_come_outcome`)."""
    return lambda rank, **limits: process.first_come_outcome(rank, **limits)


@contextmanager
def reference(kind: str):
    """Rollouts run in this block use the reference look-ahead ``kind``."""
    compiled = first_come.USE_COMPILED
    outcomes = DispatchProcess.first_come_outcomes
    if kind == "process":
        rollouts.FirstComeGuard = ReferenceGuard
    elif kind == "each":
        DispatchProcess.first_come_outcomes = outcomes_read_each_time  # type: ignore[method-assign]
    else:
        first_come.USE_COMPILED = False
    try:
        yield
    finally:
        rollouts.FirstComeGuard = FirstComeGuard
        DispatchProcess.first_come_outcomes = outcomes  # type: ignore[method-assign]
        first_come.USE_COMPILED = compiled


@dataclass(frozen=True)
class Row:
    proposer: str
    instance: str
    decisions: int
    overruled: int
    objective: float
    identical: bool
    seconds: float
    reference_seconds: float


def guarded(spec: str, instance) -> Rollout:
    """The proposer's greedy rollout, as ``agv-rl solve --solver SPEC`` runs it."""
    policy, max_agvs = resolve(spec)
    return ProposerSpec.parse(spec).best_rollout_of(
        policy, instance, max_agvs=max_agvs or 0, samples=1, seed=0
    )


def measure(spec: str, instance, repeats: int, kind: str) -> Row:
    if not ProposerSpec.parse(spec).guard:
        raise SystemExit(f"{spec} does not run under the first-come guard")
    resolve(spec)  # load a bundle before timing
    guarded(spec, instance)  # and compile the kernel
    new, old = [], []
    identical = True
    for _ in range(repeats):
        start = time.perf_counter()
        fast = guarded(spec, instance)
        new.append(time.perf_counter() - start)
        with reference(kind):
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
        instance.name,
        fast.decisions,
        fast.overruled,
        fast.objective,
        identical,
        statistics.median(new),
        statistics.median(old),
    )


def table(rows: list[Row]) -> str:
    lines = [
        "| proposer | instance | decisions | overruled | objective | same choices | today s | reference s "
        "| speed-up |",
        "| --- | --- | ---: | ---: | ---: | --- | ---: | ---: | ---: |",
    ]
    for r in rows:
        lines.append(
            f"| {r.proposer} | {r.instance} | {r.decisions} | {r.overruled} | {r.objective:.2f} | "
            f"{'yes' if r.identical else 'NO'} | {r.seconds:.2f} | {r.reference_seconds:.2f} | "
            f"{r.reference_seconds / r.seconds:.1f}x |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--agvs", type=int, nargs="+", default=[200, 500])
    parser.add_argument("--families", nargs="+", default=["factory"])
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--window-slack", type=float, default=None, help="per-AGV windows (generators)")
    parser.add_argument("--reference", choices=("process", "python", "each"), default="process")
    parser.add_argument("--repeats", type=int, default=3, help="runs of each guard (median)")
    parser.add_argument(
        "--proposers", nargs="+", default=["ppo@rankguard", "rule:fcfs@guard", "rule:least_slack@guard"]
    )
    args = parser.parse_args()
    rows = []
    if args.reference == "python" and first_come.compiled_kernel() is None:
        raise SystemExit("--reference python needs the compiled kernel: pip install 'agv-rl[fast]'")
    # today's side runs the kernel at every size, as a process does once it has met a large
    # instance (first_come.COMPILED_FROM_PASSAGES): else a small instance is the plain loop on both
    first_come.COMPILED_FROM_PASSAGES = 0
    for family in args.families:
        for agvs in args.agvs:
            instance = generate(family, agvs, args.seed, window_slack=args.window_slack)
            for spec in args.proposers:
                rows.append(measure(spec, instance, args.repeats, args.reference))
                print(table(rows[-1:]).splitlines()[-1], flush=True)
    print()
    print(table(rows))
    if not all(row.identical for row in rows):
        raise SystemExit("today's guard chose differently from the reference guard")


if __name__ == "__main__":
    main()
