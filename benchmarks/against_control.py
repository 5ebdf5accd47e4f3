"""Methods against a control, instance by instance, on generated instances, in one process.

Each instance is rolled out (greedy, validated) by the control and by every method; reported per
method: the mean and median ratio of its objective to the control's, the instances where it is
better and worse, the same by family, and the mean seconds a rollout. A rollout that breaks a
window counts as infinitely worse. The default is what the learned part adds over Smith's rule
under the same search (``ppo`` against ``rule:weighted_shortest@autoguard``); the defaults of
the instance options are :mod:`learning`'s held-out set, so for large fleets say the sizes:

    python benchmarks/against_control.py --instances 20 --agvs 300 500 \\
        --methods ppo ppo-alone@autoguard rule:fcfs
    python benchmarks/against_control.py --instances 30 --first-seed 13000000 --seed 7 \\
        --methods ppo:runs/x/policy.safetensors --control ppo
    python benchmarks/against_control.py --instances 0 --loop-instances 10 --loop-agvs 300 500

``--loop-instances`` adds :mod:`learning`'s held-out loop family (a layout no training saw),
``--aisles-instances`` its held-out aisles set.
``--samples K`` reads each method's best of K rollouts (one greedy, K - 1 sampled, seed 0)
against the control's best of ``--control-samples`` (default: K); a sampled policy's search
control is Smith's rule as a distribution, whose greedy rollout is the rule's:

    python benchmarks/against_control.py --instances 20 --loop-instances 10 --samples 8 \
        --methods ppo --control rule:weighted_shortest_sampled@autoguard

``--skip N`` leaves out the first N of the generated instances, so a long read goes in parts
(``--instances 50 --skip 20``: the last 30 of the 50, the same instances as in the whole set).
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

from learning import add_family_arguments, add_generated_arguments, chosen_families, chosen_generated

from agv_rl.instance import Instance
from agv_rl.proposers import resolve, rollout_result

CONTROL = "rule:weighted_shortest@autoguard"


def objective_and_seconds(instance: Instance, method: str, samples: int = 1) -> tuple[float, float]:
    """The method's validated best of ``samples`` rollouts (the greedy one alone by default): its
    objective (inf if it breaks a window) and seconds."""
    start = time.perf_counter()
    result = rollout_result(instance, method, samples=samples).checked()
    seconds = time.perf_counter() - start
    return (result.objective if result.status == "feasible" else math.inf), seconds


def summary(ratios: list[float]) -> str:
    finite = [r for r in ratios if math.isfinite(r)]
    mean = statistics.mean(finite) if len(finite) == len(ratios) else math.inf
    better = sum(r < 1 - 1e-9 for r in ratios)
    worse = sum(r > 1 + 1e-9 for r in ratios)
    return f"{mean:.4f} / {statistics.median(ratios):.4f} / {better} / {worse}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    add_generated_arguments(parser)
    parser.add_argument("--methods", nargs="+", default=["ppo"], help="proposer names (default: %(default)s)")
    parser.add_argument("--control", default=CONTROL, help="what each method is read against (%(default)s)")
    add_family_arguments(parser)
    parser.add_argument("--samples", type=int, default=1, help="each method's best of K rollouts (1)")
    parser.add_argument("--control-samples", type=int, help="the control's best of K (default: --samples)")
    parser.add_argument(
        "--skip", type=int, default=0, help="leave out the first N generated instances (a set read in parts)"
    )
    args = parser.parse_args()
    control_samples = args.samples if args.control_samples is None else args.control_samples
    for option, value in (("--samples", args.samples), ("--control-samples", control_samples)):
        if value < 1:
            parser.error(f"{option}: must be at least 1 (got {value})")
    if not 0 <= args.skip <= args.instances:
        parser.error(f"--skip: must be from 0 to --instances ({args.instances}) (got {args.skip})")
    for name in [*args.methods, args.control]:
        try:
            resolve(name)
        except Exception as error:  # an unknown name, a missing bundle: one line, exit 2
            parser.error(f"{name!r}: {error}")
    ratios: dict[str, list[tuple[str, float]]] = {name: [] for name in args.methods}
    seconds: dict[str, list[float]] = {name: [] for name in [args.control, *args.methods]}
    # the same instances as the whole set's, the first --skip of them left out
    instances = chosen_generated(args)[args.skip :] if args.instances else []
    instances += [instance for family in chosen_families(args).values() for instance in family]
    if not instances:
        parser.error("--instances, --loop-instances and --aisles-instances are all 0: nothing to compare")
    for instance in instances:
        control, took = objective_and_seconds(instance, args.control, control_samples)
        seconds[args.control].append(took)
        line = [f"{instance.name}: control {control:.2f} ({took:.1f} s)"]
        for name in args.methods:
            objective, took = objective_and_seconds(instance, name, args.samples)
            seconds[name].append(took)
            ratio = objective / control if math.isfinite(control) else (1.0 if objective == control else 0.0)
            ratios[name].append((instance.name.split("-")[0], ratio))
            line.append(f"{name} {objective:.2f} ({ratio:.4f}, {took:.1f} s)")
        print(" | ".join(line), flush=True)
    families = sorted({family for family, _ in next(iter(ratios.values()))})
    sampled = f", best of {args.samples} against best of {control_samples}" if args.samples > 1 else ""
    print(f"\nagainst {args.control} (mean s {statistics.mean(seconds[args.control]):.1f}{sampled}):")
    header = " | ".join(f"{family}: mean / median / better / worse" for family in families)
    print(f"| method | all: mean / median / better / worse | {header} | mean s |")
    print("|---|---|" + "---|" * len(families) + "---|")
    for name, found in ratios.items():
        by_family = " | ".join(summary([r for f, r in found if f == family]) for family in families)
        row = f"| {name} | {summary([r for _, r in found])} | {by_family}"
        print(f"{row} | {statistics.mean(seconds[name]):.1f} |")


if __name__ == "__main__":
    main()
