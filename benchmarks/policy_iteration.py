"""How much would one step of policy iteration over the policy gain? The ceiling of cloning it.

Expert iteration (issue 10's lever "expert iteration with the guarded rollout as the expert") can
at best teach the network what its expert does. The expert measured here is the strongest cheap
one to build on the policy: the policy under the look-ahead guard (``ppo@lookguard``), improved by
one step of policy iteration where it disagrees with the one-step look-ahead. At every such
decision both choices are carried out on copies of the process and each copy is finished by
``ppo@lookguard`` itself; the better finish decides (the rollout algorithm of Bertsekas, Tsitsiklis
and Wu with the guarded policy as its base, at the disagreements only). Its objective against
``ppo@lookguard``'s is what a network cloned on it could gain at most; against the policy's
best-of-K (``ppo``, the auto guard, one greedy and K-1 sampled) it says whether that search is
worth distilling at all.

Instances: generated selection instances (seeds 13,000,000 on by default, not the held-out ones
of benchmarks/learning.py). One process; ratios of the same instance.

    python benchmarks/policy_iteration.py --instances 8 --agvs 20 60
"""

from __future__ import annotations

import argparse
import statistics
import time

from learning import generated_instances

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.instance import Instance
from agv_rl.policies.base import decide, finish, rollout_encoder
from agv_rl.policies.guard import FIRST_COME, RUNNER_UPS, Outcome
from agv_rl.policies.lookahead import LookaheadGuard, best_completion
from agv_rl.proposers import resolve, rollout_result

BASE = "ppo@lookguard"


def guarded_choice(policy, process: DispatchProcess, encoder: Encoder, guard: LookaheadGuard) -> int:
    """What ``ppo@lookguard`` carries out in this state (its guard's standing completion moves on)."""
    return decide(policy, process, encoder, guard, runner_ups=RUNNER_UPS)[0]


def finished(policy, process: DispatchProcess, encoder: Encoder) -> tuple[float, float]:
    """Finish ``process`` (in place) with ``ppo@lookguard``, from a guard fresh at this state."""
    finish(policy, process, encoder, guard=True, runner_ups=RUNNER_UPS, look_ahead=True)
    return process.window_excess, process.objective()


def improved(policy, instance: Instance, max_agvs: int) -> tuple[float, float, int, int]:
    """The expert's (window excess, objective), its disagreements and where it switched."""
    encoder = rollout_encoder(policy, instance, max_agvs)
    process = DispatchProcess(instance)
    guard = LookaheadGuard(process, encoder)
    disagreements = switched = 0
    while not process.done:
        action = guarded_choice(policy, process, encoder, guard)
        look_ahead, _ = best_completion(process, Outcome(*process.first_come_outcome(FIRST_COME)))
        if action != look_ahead:
            disagreements += 1
            finishes = {}
            for choice in (action, look_ahead):
                twin = process.clone()
                encoder.apply(twin, choice)
                finishes[choice] = finished(policy, twin, encoder)
            if finishes[look_ahead] < finishes[action]:
                action, switched = look_ahead, switched + 1
                guard = None  # off the base's trajectory: a fresh guard after this step
        encoder.apply(process, action)
        if guard is None:
            guard = LookaheadGuard(process, encoder)
    return process.window_excess, process.objective(), disagreements, switched


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    parser.add_argument("--instances", type=int, default=8)
    parser.add_argument("--agvs", type=int, nargs=2, default=(20, 60), metavar=("LOW", "HIGH"))
    parser.add_argument("--window-slack", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=7, help="draws the sizes of the instances")
    parser.add_argument("--first-seed", type=int, default=13_000_000)
    parser.add_argument("--samples", type=int, default=8, help="K of the policy's best-of-K")
    args = parser.parse_args()
    instances = generated_instances(
        args.instances, tuple(args.agvs), args.window_slack, args.seed, first_seed=args.first_seed
    )
    policy, max_agvs = resolve(BASE)
    ratios: dict[str, list[float]] = {"expert": [], f"ppo best-of-{args.samples}": []}
    seconds: dict[str, list[float]] = {"base": [], "expert": [], f"ppo best-of-{args.samples}": []}
    print(f"| instance | AGVs | {BASE} | expert | disagreements / switched | expert s |")
    print("|---|---|---|---|---|---|")
    for instance in instances:
        base = rollout_result(instance, BASE)
        started = time.perf_counter()
        excess, objective, disagreements, switched = improved(policy, instance, max_agvs)
        took = time.perf_counter() - started
        sampled = rollout_result(instance, "ppo", samples=args.samples)
        if base.objective is None or excess > 0 or sampled.objective is None:
            print(f"| {instance.name} | {len(instance.agvs)} | a window broken: left out | | | |")
            continue
        ratios["expert"].append(objective / base.objective)
        ratios[f"ppo best-of-{args.samples}"].append(sampled.objective / base.objective)
        seconds["base"].append(base.runtime)
        seconds["expert"].append(took)
        seconds[f"ppo best-of-{args.samples}"].append(sampled.runtime)
        print(
            f"| {instance.name} | {len(instance.agvs)} | {base.objective:.4f} | {objective:.4f} "
            f"| {disagreements} / {switched} | {took:.1f} |"
        )
    print(f"\nmean objective to {BASE}'s ({len(ratios['expert'])} instances), mean seconds:")
    print(f"  {BASE}: 1, {statistics.mean(seconds['base']):.2f} s")
    for name, values in ratios.items():
        print(f"  {name}: {statistics.mean(values):.4f}, {statistics.mean(seconds[name]):.2f} s")


if __name__ == "__main__":
    main()
