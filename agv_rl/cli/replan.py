"""``agv-rl reschedule``: re-plan a timetable at time ``now`` after changes (:mod:`agv_rl.scheduler`).

The past before ``now`` is kept exactly; the repaired previous plan warm-starts CP-SAT, and with
``--warm-start`` a policy or rule also orders the future, the better of the two plans being the
hint. ``--out`` writes the new timetable, ``--instance-out`` the re-plan's instance (releases
and windows as moved), which the next ``reschedule`` of that timetable needs.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from agv_rl.catalog import load_instance
from agv_rl.cli.core import non_negative_int, positive_float, positive_int, print_summary, write_json
from agv_rl.errors import InputError

NO_WARM_START = "none"


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "reschedule",
        help="re-plan a timetable after delays and other changes",
        description="Re-plan SCHEDULE (agv-schedule/1 for INSTANCE) at time --now after the changes "
        "in --changes (a JSON list: {kind: delay|add_agv|remove_agv|change_route, ...}). Every time "
        "before --now is kept. A summary goes to stdout; exit 1 if no timetable is found.",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path of the plan's instance")
    parser.add_argument("schedule", metavar="SCHEDULE", type=Path, help="the previous agv-schedule/1 file")
    parser.add_argument(
        "--now", type=non_negative_int, required=True, metavar="T", help="the time of the re-plan"
    )
    parser.add_argument("--changes", type=Path, metavar="FILE", help="JSON list of changes (default: none)")
    parser.add_argument(
        "--warm-start",
        metavar="PROPOSER",
        default=None,
        help="also let a proposer order the future: ppo (the shipped policy), ppo:BUNDLE, rule:NAME "
        "(@guard or @raw as for solve); none = solve cold, without the repaired plan either "
        "(default: the repaired previous plan alone)",
    )
    parser.add_argument(
        "--mode",
        choices=("hint", "fix", "lns"),
        default="hint",
        help="hint = the better plan is CP-SAT's complete hint (default); fix = its orders of AGVs "
        "no change names are fixed for half the time, then released; lns re-plans as hint",
    )
    parser.add_argument(
        "--time-limit",
        type=positive_float,
        default=10.0,
        metavar="S",
        help="whole re-plan budget (default 10)",
    )
    parser.add_argument(
        "--workers", type=positive_int, default=2, metavar="N", help="CP-SAT workers (default 2)"
    )
    parser.add_argument(
        "--elastic-windows",
        action="store_true",
        help="let every window grow as far as the repaired previous plan needs",
    )
    parser.add_argument("--out", type=Path, metavar="FILE", help="write the new agv-schedule/1 JSON here")
    parser.add_argument(
        "--instance-out", type=Path, metavar="FILE", help="write the re-plan's agv-instance/1 JSON here"
    )
    parser.add_argument("--json", action="store_true", help="print the result JSON to stdout")
    parser.set_defaults(handler=_reschedule)


def _reschedule(args: argparse.Namespace) -> int:
    from agv_rl.cli.core import _read_schedule
    from agv_rl.scheduler import Scheduler

    for flag, path in (("--out", args.out), ("--instance-out", args.instance_out)):
        if path is not None and not path.parent.exists():
            raise InputError(flag, str(path), "its folder does not exist")
    instance = load_instance(args.instance)
    previous = _read_schedule(args.schedule, instance)
    if isinstance(previous, str):
        raise InputError("SCHEDULE", str(args.schedule), previous)
    changes = _read_changes(args.changes) if args.changes is not None else []
    cold = args.warm_start == NO_WARM_START
    scheduler = Scheduler(
        policy=None if cold else _policy(args.warm_start),
        time_limit=args.time_limit,
        workers=args.workers,
        warm_start=None if cold else args.mode,
        elastic_windows=args.elastic_windows,
    )
    result = scheduler.reschedule(previous, now=args.now, changes=changes)
    if args.out is not None and result.schedule is not None:
        write_json(args.out, result.to_dict())
    if args.instance_out is not None and result.schedule is not None:
        write_json(args.instance_out, result.schedule.instance.to_dict())
    if args.json:
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print_summary(result, result.schedule.instance if result.schedule is not None else instance)
        print("  " + _replan_text(result.info))
    return 0 if result.schedule is not None else 1


def _policy(text: str | None) -> str | None:
    """A proposer name for the Scheduler; its errors name --warm-start."""
    if text is None:
        return None
    from agv_rl.proposers import ProposerSpec, resolve

    try:
        ProposerSpec.parse(text)
        resolve(text)
    except InputError as error:
        raise InputError("--warm-start", text, error.problem) from None
    return text


def _read_changes(path: Path) -> list[Any]:
    from agv_rl.changes import change_from_dict
    from agv_rl.jsonio import decode

    data = decode(path.read_bytes(), "--changes")
    if not isinstance(data, list):
        raise InputError("--changes", str(path), "must hold a JSON list of changes")
    return [change_from_dict(item, f"changes[{i}]") for i, item in enumerate(data)]


def _replan_text(info: dict[str, Any]) -> str:
    """Where the first valid timetable came from, and what the proposer contributed."""
    replan = info.get("replan", {})
    text = f"re-planned at {replan.get('now')}: {replan.get('frozen_times')} past times kept"
    if replan.get("hint_objective") is not None:
        text += f", repaired previous plan {replan['hint_objective']:.6g}"
    warm = info.get("warm_start")
    if warm:
        own = (
            "unusable"
            if warm.get("unusable")
            else ("breaks a window" if warm.get("objective") is None else f"{warm['objective']:.6g}")
        )
        text += f"; {warm['source']}'s plan {own} in {warm['propose_s']:.3f} s, hint: {warm['hint']}"
    return text
