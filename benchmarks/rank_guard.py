"""How many runner-ups should the ranked guard try? The shipped policy under the ranked guard
with 0 (the first-come guard alone), 1, 2 and 4 runner-ups, on the first held-out generated
instances of benchmarks/learning.py, in one process.

Reported per count: the mean ratio to the best of the guarded rules and guarded random of the
same instance (``rule:NAME@guard``, as learning.py's yardstick without ``@rankguard``), the
instances where it beats all of them, and the mean seconds.

    python benchmarks/rank_guard.py --instances 20
"""

from __future__ import annotations

import argparse
import statistics
import time

from learning import generated_instances, heuristics

from agv_rl.policies import rollout
from agv_rl.proposers import resolve, rollout_result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--instances", type=int, default=20)
    parser.add_argument("--agvs", type=int, nargs=2, default=(20, 200), metavar=("LOW", "HIGH"))
    parser.add_argument("--counts", type=int, nargs="*", default=[0, 1, 2, 4])
    parser.add_argument("--policy", default="ppo")
    args = parser.parse_args()
    policy, max_agvs = resolve(args.policy)
    ratios: dict[int, list[float]] = {k: [] for k in args.counts}
    seconds: dict[int, list[float]] = {k: [] for k in args.counts}
    for instance in generated_instances(args.instances, tuple(args.agvs), 1.0, 0):
        yardstick = min(rollout_result(instance, h).objective for h in heuristics(ranked=False))
        row = []
        for count in args.counts:
            started = time.perf_counter()
            outcome = rollout(policy, instance, max_agvs=max_agvs, guard=True, runner_ups=count)
            seconds[count].append(time.perf_counter() - started)
            assert outcome.schedule.violations() == []  # the guard keeps every window here
            ratios[count].append(outcome.objective / yardstick)
            row.append(f"{count}: {ratios[count][-1]:.4f}")
        print(instance.name, *row, flush=True)
    print("\n| runner-ups | mean ratio to the best guarded heuristic | beats all | mean s |")
    print("|---|---|---|---|")
    for count in args.counts:
        wins = sum(r < 1 - 1e-9 for r in ratios[count])
        mean_ratio, mean_s = statistics.mean(ratios[count]), statistics.mean(seconds[count])
        print(f"| {count} | {mean_ratio:.4f} | {wins}/{len(ratios[count])} | {mean_s:.2f} |")


if __name__ == "__main__":
    main()
