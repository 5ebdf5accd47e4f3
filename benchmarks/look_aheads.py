"""Which heuristics should finish the auto guard's look-aheads? The shipped policy under the auto
guard's policy guard with several sets of look-aheads, on selection instances apart from the
held-out ones (by default the 30 that chose them: seeds 13,000,000 on, sizes by seed 7), in one
process.

Every variant starts from the same two rollouts (the look-ahead guard's and the ranked guard's,
run once per instance, their time counted in every variant's), so only the look-aheads differ.
Reported per variant against the first one named: the mean objective ratio, the instances where
it is better and worse, and the mean seconds a rollout; per size band as well.

    python benchmarks/look_aheads.py                                  # auto against before
    python benchmarks/look_aheads.py --agvs 20 40 --instances 24 --first-seed 13500000 --seed 11
    python benchmarks/look_aheads.py --validation --variants before auto smith-and-slack

The twenty-second stop chose ``auto`` (``agv_rl.policies.policy_guard.auto_look_aheads``) with
scratch scripts that did what this does; the figures are in that module's docstring.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable, Sequence

from learning import add_generated_arguments, chosen_generated

from agv_rl.instance import Instance
from agv_rl.policies import rollout
from agv_rl.policies.base import Policy
from agv_rl.policies.guard import RUNNER_UPS
from agv_rl.policies.policy_guard import (
    DEFAULT_BUDGET,
    FINISHING_RULES,
    LOOK_AHEAD_AGVS,
    LookAhead,
    auto_look_aheads,
    policy_guarded_rollout,
)
from agv_rl.proposers import resolve

SMITH, SLACK = FINISHING_RULES[:2]
SELECTION_SEED = 13_000_000
BANDS = ((20, 40), (41, 100), (101, 200))


def _before(policy: Policy, agvs: int) -> tuple[LookAhead, ...]:
    """The twenty-first stop's: the policy's own up to 40 AGVs, Smith's rule (150) above."""
    return (LookAhead(policy, DEFAULT_BUDGET),) if agvs <= LOOK_AHEAD_AGVS else (LookAhead(SMITH, 150),)


VARIANTS: dict[str, Callable[[Policy, int], Sequence[LookAhead]]] = {
    "auto": auto_look_aheads,
    "before": _before,
    "policy": lambda policy, agvs: (LookAhead(policy, DEFAULT_BUDGET),),
    "smith": lambda policy, agvs: (LookAhead(SMITH, 150),),
    "smith-300": lambda policy, agvs: (LookAhead(SMITH, 300),),
    "smith-and-slack": lambda policy, agvs: (LookAhead(SMITH, 150), LookAhead(SLACK, 150)),
    "five-rules": lambda policy, agvs: tuple(LookAhead(rule, 150) for rule in FINISHING_RULES),
    "five-rules-300": lambda policy, agvs: tuple(LookAhead(rule, 300) for rule in FINISHING_RULES),
    "smith-and-slack-600": lambda policy, agvs: (LookAhead(SMITH, 600), LookAhead(SLACK, 600)),
    "smith-and-slack-100": lambda policy, agvs: (LookAhead(SMITH, 100), LookAhead(SLACK, 100)),
    "none": lambda policy, agvs: (),  # no policy guard: the better of the two rollouts it starts from
}


def _variant(name: str) -> str:
    variant, plus, runner_ups = name.partition("+r")
    if variant not in VARIANTS or (plus and not runner_ups.isdigit()):
        raise argparse.ArgumentTypeError(f"{name!r}: choose from {', '.join(VARIANTS)}, each with +rK or not")
    return name


def _instances(args: argparse.Namespace) -> list[Instance]:
    if not args.validation:
        return chosen_generated(args)
    from training.config import load_config
    from training.train import validation_instances

    return [instance for instance, _ in validation_instances(load_config("training/configs/bundled.toml"))]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    add_generated_arguments(parser)
    parser.set_defaults(instances=30, seed=7, first_seed=SELECTION_SEED)
    parser.add_argument(
        "--validation", action="store_true", help="the bundle's 16 validation instances instead"
    )
    parser.add_argument(
        "--variants",
        nargs="+",
        default=["before", "auto"],
        type=_variant,
        help="look-ahead sets to compare, the first the reference (default: before auto); a suffix "
        "+rK also looks ahead from the policy's K likeliest runner-ups at each decision (auto+r1)",
    )
    parser.add_argument("--policy", default="ppo")
    parser.add_argument(
        "--only-agvs",
        type=int,
        nargs=2,
        metavar=("LOW", "HIGH"),
        help="of the chosen instances, only those of LOW to HIGH AGVs (the set itself stays the same)",
    )
    args = parser.parse_args()
    policy, max_agvs = resolve(args.policy)
    rows: list[tuple[int, dict[str, tuple[float, float]]]] = []
    for instance in _instances(args):
        if args.only_agvs and not args.only_agvs[0] <= len(instance.agvs) <= args.only_agvs[1]:
            continue
        started = time.perf_counter()
        options = {"max_agvs": max_agvs, "guard": True, "runner_ups": RUNNER_UPS}
        starts = (rollout(policy, instance, look_ahead=True, **options), rollout(policy, instance, **options))
        start_seconds = time.perf_counter() - started
        agvs, row = len(instance.agvs), {}
        for name in args.variants:
            started = time.perf_counter()
            variant, _, runner_ups = name.partition("+r")
            look_aheads = VARIANTS[variant](policy, agvs)
            found = (
                policy_guarded_rollout(
                    policy,
                    instance,
                    base="best",
                    max_agvs=max_agvs,
                    also_from=starts,
                    look_aheads=look_aheads,
                    runner_ups=int(runner_ups or 0),
                )
                if look_aheads
                else min(starts, key=lambda done: done.score)
            )
            # our validator: the guard keeps every window where FCFS does, as on these instances
            assert found.schedule.violations() == [], f"{instance.name}: {name} broke a window"
            row[name] = (found.objective, start_seconds + time.perf_counter() - started)
        rows.append((agvs, row))
        reference = row[args.variants[0]][0]
        cells = " ".join(f"{name} {row[name][0] / reference:.4f} / {row[name][1]:.1f} s" for name in row)
        print(f"{instance.name}: {cells}", flush=True)
    _report(rows, args.variants)


def _report(rows: list[tuple[int, dict[str, tuple[float, float]]]], variants: list[str]) -> None:
    reference = variants[0]
    print(f"\n| AGVs | instances | variant | mean ratio to {reference} | better | worse | mean s |")
    print("|---|---|---|---|---|---|---|")
    for low, high in (*BANDS, (0, 10**6)):
        band = [row for agvs, row in rows if low <= agvs <= high]
        if not band:
            continue
        label = "all" if high == 10**6 else f"{low}-{high}"
        for name in variants:
            ratios = [row[name][0] / row[reference][0] for row in band]
            better = sum(r < 1 - 1e-9 for r in ratios)
            worse = sum(r > 1 + 1e-9 for r in ratios)
            seconds = statistics.mean(row[name][1] for row in band)
            mean = statistics.mean(ratios)
            print(f"| {label} | {len(band)} | {name} | {mean:.4f} | {better} | {worse} | {seconds:.2f} |")


if __name__ == "__main__":
    main()
