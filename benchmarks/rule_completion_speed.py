"""How much faster the compiled rule completion makes the auto guard: ``ppo`` (the shipped policy
under the auto guard) rolled out with the rules' look-ahead completions in Python and compiled
(:mod:`agv_rl.rule_completion_jit`), on selection instances apart from the held-out ones (by
default the 30 that chose the look-aheads: seeds 13,000,000 on, sizes by seed 7), in one process.

Both ways must give the same rollout, action for action (asserted); reported per size band: the
mean seconds a rollout each way and the mean ratio of the compiled time to the Python one.

    python benchmarks/rule_completion_speed.py
    python benchmarks/rule_completion_speed.py --agvs 101 200 --instances 6
"""

from __future__ import annotations

import argparse
import statistics
import time

from learning import add_generated_arguments, chosen_generated

from agv_rl.policies import completion
from agv_rl.policies.policy_guard import auto_guarded_rollout
from agv_rl.proposers import resolve

SELECTION_SEED = 13_000_000
BANDS = ((20, 40), (41, 100), (101, 200))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_generated_arguments(parser)
    parser.set_defaults(instances=30, seed=7, first_seed=SELECTION_SEED)
    parser.add_argument("--policy", default="ppo")
    args = parser.parse_args()
    policy, max_agvs = resolve(args.policy)
    rows: list[tuple[int, float, float]] = []
    for instance in chosen_generated(args):
        seconds, found = {}, {}
        for compiled in (False, True):
            completion.USE_COMPILED = compiled
            started = time.perf_counter()
            found[compiled] = auto_guarded_rollout(policy, instance, max_agvs=max_agvs)
            seconds[compiled] = time.perf_counter() - started
        assert found[True].actions == found[False].actions, f"{instance.name}: the rollouts differ"
        assert found[True].schedule.violations() == found[False].schedule.violations()
        rows.append((len(instance.agvs), seconds[False], seconds[True]))
        print(
            f"{instance.name}: python {seconds[False]:.2f} s, compiled {seconds[True]:.2f} s "
            f"({seconds[True] / seconds[False]:.3f})",
            flush=True,
        )
    print("\n| AGVs | instances | python s | compiled s | compiled / python |")
    print("|---|---|---|---|---|")
    for low, high in (*BANDS, (0, 10**6)):
        band = [row for row in rows if low <= row[0] <= high]
        if band:
            label = "all" if high == 10**6 else f"{low}-{high}"
            python = statistics.mean(row[1] for row in band)
            fast = statistics.mean(row[2] for row in band)
            ratio = statistics.mean(row[2] / row[1] for row in band)
            print(f"| {label} | {len(band)} | {python:.2f} | {fast:.2f} | {ratio:.3f} |")


if __name__ == "__main__":
    main()
