"""``agv-rl plot INSTANCE SCHEDULE --out FILE.png|svg``: the space-time diagram of a timetable."""

from __future__ import annotations

import argparse
from pathlib import Path

from agv_rl.catalog import load_instance
from agv_rl.cli.core import non_negative_int
from agv_rl.errors import InputError, ScheduleError
from agv_rl.schedule import Schedule


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plot",
        help="draw a timetable's space-time diagram",
        description="Draw SCHEDULE (agv-schedule/1 JSON) for INSTANCE as a space-time diagram: time "
        "across, the zone line up, one coloured polyline per AGV, single tracks shaded, times "
        "outside their windows and other broken constraints circled in red.",
    )
    parser.add_argument("instance", metavar="INSTANCE", help="bundled name or path")
    parser.add_argument("schedule", metavar="SCHEDULE", type=Path, help="agv-schedule/1 JSON file")
    parser.add_argument(
        "--out", type=Path, required=True, metavar="FILE", help="image to write (.png, .svg, .pdf)"
    )
    parser.add_argument(
        "--now", type=non_negative_int, default=None, metavar="T", help="mark time T (a re-plan)"
    )
    parser.add_argument("--title", default=None, help="replace the default title")
    parser.set_defaults(handler=_plot)


def check_target(path: Path, option: str = "--out") -> None:
    """Fail before any work if the image cannot be written where asked."""
    from agv_rl.plot import output_format

    try:
        output_format(path)
    except InputError as error:
        raise InputError(option, str(path), error.problem) from None
    if not path.parent.exists():
        raise InputError(option, str(path), "its folder does not exist")


def _plot(args: argparse.Namespace) -> int:
    from agv_rl.plot import save

    check_target(args.out)
    instance = load_instance(args.instance)
    try:
        text = args.schedule.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise ScheduleError("SCHEDULE", str(args.schedule), f"cannot be read: {error}") from None
    schedule = Schedule.from_json(text, instance)
    save(schedule, args.out, now=args.now, title=args.title)
    problems = schedule.violations()
    verdict = "valid" if not problems else f"{len(problems)} violations highlighted"
    print(f"diagram written to {args.out} ({verdict})")
    return 0
