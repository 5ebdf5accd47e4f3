"""``agv-rl generate``: write a seeded, feasible instance of a generator family."""

from __future__ import annotations

import argparse
from pathlib import Path

from agv_rl.cli.core import non_negative_int, positive_int, write_json
from agv_rl.errors import InputError
from agv_rl.generators import FAMILIES, generate


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "generate",
        help="generate a feasible instance (the paper's line, a random factory, a loop with spurs "
        "or a warehouse of aisles)",
        description="Generate an agv-instance/1 file. The same family, size and seed always give "
        "the same instance; d_max is enlarged when needed so that a feasible timetable exists.",
    )
    parser.add_argument("--family", choices=FAMILIES, required=True, help=" or ".join(FAMILIES))
    parser.add_argument("--agvs", type=positive_int, required=True, metavar="N", help="number of AGVs")
    parser.add_argument("--seed", type=non_negative_int, default=0, metavar="S", help="random seed (0)")
    parser.add_argument(
        "--window-slack",
        type=_slack,
        metavar="S",
        help="give every AGV its own window: S times its undisturbed route time, widened to what "
        "FCFS and a random dispatch need (default: one window sized to FCFS)",
    )
    parser.add_argument("--out", type=Path, metavar="FILE", help="write here instead of stdout")
    parser.set_defaults(handler=_generate)


def _generate(args: argparse.Namespace) -> int:
    if args.out is not None and not args.out.parent.exists():
        raise InputError("--out", str(args.out), "its folder does not exist")
    instance = generate(args.family, args.agvs, args.seed, window_slack=args.window_slack)
    if args.out is None:
        print(instance.to_json())
        return 0
    write_json(args.out, instance.to_dict())
    print(
        f"{instance.name}: {len(instance.agvs)} AGVs, {len(instance.zones)} zones, "
        f"{len(instance.lanes)} lanes, d_max {instance.d_max}; written to {args.out}"
    )
    return 0


def _slack(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number") from None
    if not value >= 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"{text!r} must be a finite number >= 0")
    return value
