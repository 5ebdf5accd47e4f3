"""``agv-rl evaluate``: warm-started against cold exact solves on many instances."""

from __future__ import annotations

import argparse
from pathlib import Path

from agv_rl.catalog import bundled_names, load_instance
from agv_rl.cli.core import non_negative_int, positive_float, positive_int
from agv_rl.errors import InputError
from agv_rl.instance import Instance

DEFAULT_METHODS = "cold,rule:fcfs,rule:fcfs+hint,ppo,ppo+hint,ppo+fix"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "evaluate",
        help="compare warm-started and cold solves",
        description="Run every method on every instance and repeat (interleaved, same workers "
        "and seeds) and write results.json, table.md and objective_over_time.png to --out.",
    )
    parser.add_argument(
        "--instances",
        default="paper",
        help="comma-separated bundled names or paths; 'paper' = every paper instance; "
        "a folder = every *.json in it (default: paper)",
    )
    parser.add_argument(
        "--methods",
        default=DEFAULT_METHODS,
        help="comma-separated methods: cold, PROPOSER (its rollout alone), PROPOSER+hint, PROPOSER+fix, "
        "SOLVER or SOLVER+PROPOSER; a PROPOSER is ppo, ppo:BUNDLE, ppo-alone (the network without the "
        "rule prior), ppo-race (its search raced against Smith's rule's) or rule:NAME, suffixed "
        "@guard or @raw "
        "to choose the first-come guard (ppo runs guarded and rules raw unless told; ppo also "
        "takes @rankguard, @autoguard, @fullguard, @selfguard, @bestguard or @learnedguard; unsuffixed, the "
        "method ppo is ppo@autoguard and ppo+hint hints from ppo@rankguard) "
        f"(default: {DEFAULT_METHODS})",
    )
    parser.add_argument(
        "--time-limit",
        type=positive_float,
        default=5.0,
        metavar="S",
        help="seconds per run, proposing included: a proposal may take 80%% of them, then finishes "
        "first come, first served (default: 5)",
    )
    parser.add_argument(
        "--repeats",
        type=positive_int,
        default=1,
        metavar="R",
        help="runs of every method on every instance, with seeds seed..seed+R-1; the table and "
        "plot show medians over them (default: 1)",
    )
    parser.add_argument(
        "--workers",
        type=positive_int,
        default=2,
        metavar="N",
        help="CP-SAT search workers of every run (default: 2)",
    )
    parser.add_argument(
        "--seed",
        type=non_negative_int,
        default=0,
        metavar="N",
        help="seed of repeat 0; repeat r uses seed + r (default: 0)",
    )
    parser.add_argument(
        "--samples",
        type=positive_int,
        default=1,
        metavar="K",
        help="policy rollouts per proposal: 1 = greedy, K > 1 = best of greedy and K-1 sampled; "
        "rule:random: the best of K draws; rule:weighted_shortest_sampled: Smith's rule and K-1 "
        "draws near it (default: 1)",
    )
    parser.add_argument(
        "--deterministic-time",
        type=positive_float,
        metavar="UNITS",
        help="also bound CP-SAT by its deterministic work units: with --workers 1 the objectives "
        "are reproducible under any load, here or on Ray (not for PROPOSER+lns; proposals then "
        "run to their end, not cut at 80%% of --time-limit)",
    )
    parser.add_argument(
        "--ray",
        nargs="?",
        const="local",
        metavar="ADDRESS",
        help="run every record as a Ray task reserving --workers CPUs (a rollout alone: 1): "
        "'local' (the default) starts Ray here, 'auto' or ray://HOST:PORT joins a cluster "
        "(needs agv-rl[cluster])",
    )
    parser.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="DIR",
        help="folder for results.json, table.md and objective_over_time.png (made if missing)",
    )
    parser.add_argument("--no-plot", action="store_true", help="skip objective_over_time.png")
    parser.add_argument("--quiet", action="store_true", help="no progress lines on stderr")
    parser.set_defaults(handler=_evaluate)


def instance_list(spec: str) -> list[Instance]:
    """Instances from 'paper', bundled names, files, or folders of *.json."""
    instances: list[Instance] = []
    for item in filter(None, (part.strip() for part in spec.split(","))):
        if item == "paper":
            instances += [load_instance(name) for name in bundled_names() if name != "paper-tiny"]
        elif Path(item).is_dir():
            files = sorted(Path(item).glob("*.json"))
            if not files:
                raise InputError("--instances", item, "folder holds no *.json instances")
            instances += [load_instance(path) for path in files]
        else:
            instances.append(load_instance(item))
    if not instances:
        raise InputError("--instances", spec, "names no instance")
    unique: list[Instance] = []  # "paper,paper-21agv" runs paper-21agv once, not twice as often
    for instance in instances:
        if not any(instance == kept for kept in unique):
            unique.append(instance)
    return unique


def _evaluate(args: argparse.Namespace) -> int:
    from agv_rl.cluster import executor_for, progress_bar
    from agv_rl.evaluation import Method, evaluate, markdown_table, write_outputs

    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for method in methods:
        Method.parse(method)  # refuse a bad name before any solve runs
    instances = instance_list(args.instances)
    if args.out.exists() and not args.out.is_dir():
        raise InputError("--out", str(args.out), "exists and is not a folder")
    total = args.repeats * len(instances) * len(methods)
    with executor_for(args.ray) as executor, progress_bar(total, "evaluate", enabled=not args.quiet) as step:
        records = evaluate(
            instances,
            methods,
            time_limit=args.time_limit,
            repeats=args.repeats,
            workers=args.workers,
            seed=args.seed,
            samples=args.samples,
            deterministic_time=args.deterministic_time,
            progress=step,
            map_records=lambda run, tasks: executor.map(run, tasks, cpus=lambda task: task.cpus),
        )
    written = write_outputs(records, args.out, plot=not args.no_plot)
    print(markdown_table(records))
    print("wrote " + ", ".join(str(path) for path in written))
    return 0
