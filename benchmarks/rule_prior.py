"""How strong should Smith's rule be as a prior on the network's choices? (agv_rl/policies/rule_prior.py)

The shipped network under the ranked guard with the rule prior at each ``--strengths`` value (0:
the network alone), against ``rule:weighted_shortest@rankguard`` (the rule itself under the same
guard) on the same instances, in one process. The default instances are tuning instances: line
and factory, seeds from 30,000,000 on, apart from benchmarks/learning.py's held-out ones (10,000,000
and 11,000,000 on) and from training's. ``--sizes`` instead takes fixed sizes, five seeds each
(``--seeds``), as benchmarks/scale.py draws them.

    python benchmarks/rule_prior.py --instances 30 --strengths 0 1 2 4 8     # how 4 was chosen
    python benchmarks/rule_prior.py --sizes 200 500 --strengths 0 4           # large fleets
    python benchmarks/rule_prior.py --guard auto --instances 30 --strengths 0 2 4 8   # ppo as it runs

``--guard auto`` reads the strengths as ``ppo`` runs as a solver, under the auto guard
(``@autoguard``, its look-aheads and all), against Smith's rule under the same guard.

``--sampled K`` reads the strengths of Smith's rule as a distribution instead, without the
network (``rule:weighted_shortest_sampled``, :class:`agv_rl.policies.rule_prior.SampledSmith`):
its best of K rollouts (the rule's greedy one and K - 1 draws, seed 0) against the rule's greedy
rollout under the same guard:

    python benchmarks/rule_prior.py --guard auto --sampled 8 --instances 8 --agvs 20 200 \
        --strengths 1 2 4 8                                     # how its strength 2 was chosen

Reported per strength: the mean ratio of the guarded greedy rollout's objective (with
``--sampled``, the best of K) to the rule's,
the instances where it is better and worse, and the mean seconds of a rollout.
"""

from __future__ import annotations

import argparse
import statistics
import time

from learning import generated_instances

from agv_rl.generators import generate
from agv_rl.instance import Instance
from agv_rl.policies import rollout
from agv_rl.policies.policy_guard import guarded_rollout
from agv_rl.policies.rule_prior import SampledSmith, WithRulePrior
from agv_rl.proposers import ProposerSpec, resolve, rollout_result

TUNING_SEED = 30_000_000
REFERENCE = "rule:weighted_shortest@rankguard"
REFERENCES = {"rank": REFERENCE, "auto": "rule:weighted_shortest@autoguard"}


def tuning_instances(count: int, agvs: tuple[int, int], slack: float, seed: int) -> list[Instance]:
    return generated_instances(count, agvs, slack, seed, first_seed=TUNING_SEED)


def sized_instances(sizes: list[int], seeds: list[int], slack: float) -> list[Instance]:
    return [
        generate(family, size, seed, window_slack=slack)
        for size in sizes
        for family in ("factory", "line")
        for seed in seeds
    ]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--instances", type=int, default=30, help="tuning instances (without --sizes)")
    parser.add_argument("--agvs", type=int, nargs=2, default=(20, 195), metavar=("LOW", "HIGH"))
    parser.add_argument("--sizes", type=int, nargs="*", default=None, help="fixed sizes instead")
    parser.add_argument("--seeds", type=int, nargs="*", default=[1, 2, 3, 4, 5], help="with --sizes")
    parser.add_argument("--strengths", type=float, nargs="*", default=[0, 1, 2, 4, 8])
    parser.add_argument("--window-slack", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0, help="draws the sizes of the tuning instances")
    parser.add_argument(
        "--guard",
        choices=sorted(REFERENCES),
        default="rank",
        help="the guard of every rollout: the ranked guard (default) or the auto guard, ppo's own",
    )
    parser.add_argument(
        "--sampled",
        type=int,
        default=0,
        metavar="K",
        help="read Smith's rule as a distribution, best of K, at each strength (no network)",
    )
    args = parser.parse_args()
    if args.sampled < 0:
        parser.error(f"--sampled: must be 0 (the network with the prior) or more (got {args.sampled})")
    reference_name = REFERENCES[args.guard]
    network, max_agvs = resolve("ppo-alone")
    if args.sizes:
        instances = sized_instances(args.sizes, args.seeds, args.window_slack)
    else:
        instances = tuning_instances(args.instances, tuple(args.agvs), args.window_slack, args.seed)
    ratios: dict[float, list[float]] = {s: [] for s in args.strengths}
    seconds: dict[float, list[float]] = {s: [] for s in args.strengths}
    reference_s = []
    for instance in instances:
        reference = rollout_result(instance, reference_name)
        reference_s.append(reference.runtime)
        row = [f"{instance.name}: {reference_name} {reference.objective:.4f}"]
        for strength in args.strengths:
            policy = WithRulePrior(network, strength)
            started = time.perf_counter()
            if args.sampled:
                spec = ProposerSpec.parse(f"rule:weighted_shortest_sampled@{args.guard}guard")
                outcome = spec.best_rollout_of(
                    SampledSmith(strength), instance, max_agvs=0, samples=args.sampled, seed=0
                )
            elif args.guard == "auto":
                outcome = guarded_rollout(policy, instance, "auto", max_agvs=max_agvs)
            else:
                outcome = rollout(policy, instance, max_agvs=max_agvs, guard=True, runner_ups=2)
            seconds[strength].append(time.perf_counter() - started)
            ratios[strength].append(outcome.objective / reference.objective)
            row.append(f"{strength:g}: {outcome.objective:.4f}")
        print("  ".join(row), flush=True)
    mean_s = statistics.mean(reference_s)
    print(f"\n{len(instances)} instances; {reference_name}: mean {mean_s:.2f} s a rollout")
    print("| strength | mean ratio to the rule | better | worse | mean s |")
    print("|---|---|---|---|---|")
    for strength in args.strengths:
        found = ratios[strength]
        better = sum(r < 1 - 1e-9 for r in found)
        worse = sum(r > 1 + 1e-9 for r in found)
        mean_s = statistics.mean(seconds[strength])
        print(f"| {strength:g} | {statistics.mean(found):.4f} | {better} | {worse} | {mean_s:.2f} |")


if __name__ == "__main__":
    main()
