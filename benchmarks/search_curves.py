"""Two searches at the same time: a method's best of k rollouts against a control's best of as
many as fit in the same seconds, for every k, from one run of each, in one process.

``agv-rl solve F --solver SPEC --samples K`` runs one greedy rollout and then K - 1 sampled ones
from one seeded generator, in order, so its best of k is the best of the first k of its K. This
records every rollout (objective, validated, and the seconds it took; one that breaks a window
counts as infinitely bad) and reads, per instance, the method's best of k against the control's
best of the first j, where j is the most rollouts whose seconds add up to no more than the
method's first k (at least one: its greedy rollout). Why: a best of K fixed in advance matches
the time only on average, and a rollout of the policy costs more than one of Smith's rule on some
instances and less on others.

    python benchmarks/search_curves.py --instances 20 --samples 8 --control-samples 12
    python benchmarks/search_curves.py --instances 30 --first-seed 13000000 --seed 7 \\
        --method ppo:runs/x/policy.safetensors
    python benchmarks/search_curves.py --instances 0 --loop-instances 10
    python benchmarks/search_curves.py --instances 0 --aisles-instances 10

The default instances are :mod:`learning`'s held-out set; the default pair is ``ppo`` against
Smith's rule as a distribution under the same auto guard.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import TextIO

from against_control import summary
from learning import add_family_arguments, add_generated_arguments, chosen_families, chosen_generated

from agv_rl.instance import Instance
from agv_rl.policies.base import Rollout
from agv_rl.proposers import ProposerSpec, resolve

METHOD = "ppo"
CONTROL = "rule:weighted_shortest_sampled@autoguard"


@dataclass(frozen=True)
class Curve:
    """One search's rollouts on one instance, in the order it made them."""

    objectives: tuple[float, ...]  # inf where a rollout breaks a window or fails validation
    seconds: tuple[float, ...]

    def best_of(self, count: int) -> float:
        return min(self.objectives[:count])

    def within(self, seconds: float) -> int:
        """How many of the first rollouts fit in ``seconds`` (at least one)."""
        spent, count = 0.0, 0
        for took in self.seconds:
            if spent + took > seconds + 1e-9:
                break
            spent, count = spent + took, count + 1
        return max(count, 1)


def search(spec: str, instance: Instance, samples: int) -> Curve:
    """Every rollout of ``agv-rl solve --solver SPEC --samples SAMPLES`` on ``instance``."""
    policy, max_agvs = resolve(spec)
    objectives: list[float] = []
    seconds: list[float] = []
    last = [time.perf_counter()]

    def record(done: Rollout) -> None:
        now = time.perf_counter()
        seconds.append(now - last[0])
        kept = done.window_excess == 0 and not done.schedule.violations()
        objectives.append(done.objective if kept else math.inf)
        last[0] = time.perf_counter()  # the validation above is not the search's time

    ProposerSpec.parse(spec).best_rollout_of(
        policy, instance, max_agvs=max_agvs or 0, samples=samples, seed=0, each=record
    )
    return Curve(tuple(objectives), tuple(seconds))


def _save(out: TextIO, name: str, instance: Instance, curves: dict[str, Curve]) -> None:
    """One JSON line: the set, the instance, and each search's rollouts (inf as null)."""
    searches = {
        spec: {
            "objectives": [value if math.isfinite(value) else None for value in curve.objectives],
            "seconds": list(curve.seconds),
        }
        for spec, curve in curves.items()
    }
    out.write(json.dumps({"set": name, "instance": instance.name, "searches": searches}) + "\n")
    out.flush()


def ratio(objective: float, control: float) -> float:
    if math.isfinite(control):
        return objective / control
    return 1.0 if objective == control else 0.0


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_generated_arguments(parser)
    parser.add_argument("--method", default=METHOD, help="the search read (%(default)s)")
    parser.add_argument("--control", default=CONTROL, help="the search it is read against (%(default)s)")
    parser.add_argument("--samples", type=int, default=8, help="the method's rollouts (%(default)s)")
    parser.add_argument(
        "--control-samples",
        type=int,
        default=12,
        help="the control's rollouts, enough to match (%(default)s)",
    )
    add_family_arguments(parser)
    parser.add_argument(
        "--save",
        type=argparse.FileType("w"),
        help="write every rollout's objective and seconds here, one JSON line per instance "
        "(benchmarks/portfolio.py reads it)",
    )
    args = parser.parse_args()
    for option, value in (("--samples", args.samples), ("--control-samples", args.control_samples)):
        if value < 1:
            parser.error(f"{option}: must be at least 1 (got {value})")
    for name in (args.method, args.control):
        try:
            resolve(name)
        except Exception as error:  # an unknown name, a missing bundle: one line, exit 2
            parser.error(f"{name!r}: {error}")
    sets = {"generated": chosen_generated(args) if args.instances else [], **chosen_families(args)}
    if not any(sets.values()):
        parser.error("--instances, --loop-instances and --aisles-instances are all 0: nothing to compare")
    first = next(instances[0] for instances in sets.values() if instances)
    for spec in (args.method, args.control):  # warm: compiled kernels, the plan's static arrays
        search(spec, first, 1)
    for name, instances in sets.items():
        if instances:
            _compare(name, instances, args)


def _compare(name: str, instances: Sequence[Instance], args: argparse.Namespace) -> None:
    """Read ``instances`` (one set) and print its table."""
    # per k: the method's best of k against the control's best within the same seconds
    same_time: dict[int, list[float]] = {k: [] for k in range(1, args.samples + 1)}
    same_count: dict[int, list[float]] = {
        k: [] for k in range(1, min(args.samples, args.control_samples) + 1)
    }
    fitted: dict[int, list[int]] = {k: [] for k in same_time}
    short = 0  # instances where the control ran out of rollouts before the method's time
    for instance in instances:
        method = search(args.method, instance, args.samples)
        control = search(args.control, instance, args.control_samples)
        for k in same_time:
            spent = sum(method.seconds[:k])
            j = control.within(spent)
            fitted[k].append(j)
            same_time[k].append(ratio(method.best_of(k), control.best_of(j)))
        for k in same_count:
            same_count[k].append(ratio(method.best_of(k), control.best_of(k)))
        short += control.within(sum(method.seconds)) == args.control_samples
        if args.save is not None:
            _save(args.save, name, instance, {args.method: method, args.control: control})
        print(
            f"{instance.name}: {args.method} best of {args.samples} {method.best_of(args.samples):.2f} "
            f"({sum(method.seconds):.1f} s) | {args.control} best of {fitted[args.samples][-1]} in that time "
            f"{control.best_of(fitted[args.samples][-1]):.2f} | ratio {same_time[args.samples][-1]:.4f}",
            flush=True,
        )
    print(f"\n{args.method} against {args.control}, {len(instances)} {name} instances")
    print(
        "| method's rollouts k | same time: mean / median / better / worse "
        "| control's rollouts in that time (mean) | same rollouts: mean / median / better / worse |"
    )
    print("|---:|---|---:|---|")
    for k in same_time:
        counted = summary(same_count[k]) if k in same_count else "-"
        print(f"| {k} | {summary(same_time[k])} | {statistics.mean(fitted[k]):.1f} | {counted} |")
    if short:
        print(
            f"\non {short} instances the control used all {args.control_samples} of its rollouts within the "
            f"method's time: raise --control-samples to read the same time there"
        )
    print(flush=True)


if __name__ == "__main__":
    main()
