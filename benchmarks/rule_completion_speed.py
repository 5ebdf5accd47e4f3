"""How much faster the compiled rule completion makes the auto guard: ``ppo`` (the shipped policy
under the auto guard) rolled out with the rules' look-ahead completions in Python, compiled one
after the other, and compiled side by side on threads (:mod:`agv_rl.rule_completion_jit`,
:data:`agv_rl.policies.completion.LOOK_AHEAD_THREADS`), on selection instances apart from the
held-out ones (by default the 30 that chose the look-aheads: seeds 13,000,000 on, sizes by seed
7), in one process.

Every way must give the same rollout, action for action (asserted); reported per size band: the
mean seconds a rollout each way and the mean ratio of each way's time to the first way's.

    python benchmarks/rule_completion_speed.py
    python benchmarks/rule_completion_speed.py --agvs 101 200 --instances 6
    python benchmarks/rule_completion_speed.py --ways compiled threads   # threads against one
"""

from __future__ import annotations

import argparse
import os
import statistics
import time

from learning import add_generated_arguments, chosen_generated

from agv_rl.policies import completion
from agv_rl.policies.policy_guard import auto_guarded_rollout
from agv_rl.proposers import resolve

SELECTION_SEED = 13_000_000
BANDS = ((20, 40), (41, 100), (101, 200))
WAYS = {  # name -> (compiled, look-ahead threads; None: the CPUs there are)
    "python": (False, 1),
    "compiled": (True, 1),
    "threads": (True, None),
}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_generated_arguments(parser)
    parser.set_defaults(instances=30, seed=7, first_seed=SELECTION_SEED)
    parser.add_argument("--policy", default="ppo")
    parser.add_argument("--ways", nargs="+", choices=list(WAYS), default=list(WAYS))
    cpus = len(os.sched_getaffinity(0))
    parser.add_argument("--threads", type=int, default=cpus, help="for the threads way (default: the CPUs)")
    args = parser.parse_args()
    policy, max_agvs = resolve(args.policy)
    rows: list[tuple[int, list[float]]] = []
    for instance in chosen_generated(args):
        seconds, found = [], []
        for way in args.ways:
            compiled, threads = WAYS[way]
            completion.USE_COMPILED = compiled
            completion.LOOK_AHEAD_THREADS = args.threads if threads is None else threads
            started = time.perf_counter()
            found.append(auto_guarded_rollout(policy, instance, max_agvs=max_agvs))
            seconds.append(time.perf_counter() - started)
        for way, other in zip(args.ways[1:], found[1:], strict=True):
            assert other.actions == found[0].actions, f"{instance.name}: {way}'s rollout differs"
            assert other.schedule.violations() == found[0].schedule.violations()
        rows.append((len(instance.agvs), seconds))
        shown = ", ".join(
            f"{way} {s:.2f} s" + (f" ({s / seconds[0]:.3f})" if k else "")
            for k, (way, s) in enumerate(zip(args.ways, seconds, strict=True))
        )
        print(f"{instance.name}: {shown}", flush=True)
    _table(args.ways, rows, args.threads)


def _table(ways: list[str], rows: list[tuple[int, list[float]]], threads: int) -> None:
    names = [f"{way} ({threads} threads)" if way == "threads" else way for way in ways]
    print("\n| AGVs | instances | " + " | ".join(f"{name} s" for name in names), end="")
    print("".join(f" | {name} / {ways[0]}" for name in names[1:]) + " |")
    print("|---|---|" + "---|" * (2 * len(ways) - 1))
    for low, high in (*BANDS, (0, 10**6)):
        band = [row for row in rows if low <= row[0] <= high]
        if band:
            label = "all" if high == 10**6 else f"{low}-{high}"
            means = [statistics.mean(row[1][k] for row in band) for k in range(len(ways))]
            ratios = [statistics.mean(row[1][k] / row[1][0] for row in band) for k in range(1, len(ways))]
            cells = [f"{m:.2f}" for m in means] + [f"{r:.3f}" for r in ratios]
            print(f"| {label} | {len(band)} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
