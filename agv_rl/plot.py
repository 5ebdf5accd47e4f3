"""Space-time diagrams of timetables, drawn like the paper's figures.

Time runs along the x axis and the zone line along the y axis. Each AGV is one coloured
polyline: a thick horizontal stroke while it is inside a zone (enter to leave), a thin line while
it travels a lane. Single-track lanes are shaded between their two zones; window violations (and
any other broken constraint) are circled in red with the window drawn as a bracket.

matplotlib is imported lazily and used through its object API with the Agg canvas, so nothing
global (no pyplot, no backend switch) changes in the caller's process; servers may call
:func:`render` from several threads.
"""

from __future__ import annotations

import io
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agv_rl.errors import InputError, MissingDependency
from agv_rl.instance import Instance
from agv_rl.schedule import Schedule, Violation

FORMATS = ("png", "svg", "pdf")
_LOCK = threading.Lock()  # matplotlib's font and text caches are not documented as thread-safe


def zone_line(instance: Instance) -> list[str]:
    """The zones in the order of the lane network, so that neighbours are drawn next to each other.

    A chain of lanes (the paper's factory) is drawn end to end; any other network in depth-first
    order from its first zone, each component after the previous one.
    """
    neighbours: dict[str, list[str]] = {zone: [] for zone in instance.zones}
    for lane in instance.lanes:
        neighbours[lane.from_zone].append(lane.to_zone)
        neighbours[lane.to_zone].append(lane.from_zone)
    order: list[str] = []
    for zone in _component_starts(instance.zones, neighbours):
        if zone not in order:
            _depth_first(zone, neighbours, order)
    return order


def _component_starts(zones: Sequence[str], neighbours: dict[str, list[str]]) -> list[str]:
    """Ends of chains first (zones with one neighbour), so a chain is walked from one end."""
    return [z for z in zones if len(neighbours[z]) == 1] + [z for z in zones if len(neighbours[z]) != 1]


def _depth_first(start: str, neighbours: dict[str, list[str]], order: list[str]) -> None:
    stack = [start]
    while stack:
        zone = stack.pop()
        if zone in order:
            continue
        order.append(zone)
        stack.extend(reversed([n for n in neighbours[zone] if n not in order]))


def _matplotlib() -> tuple[Any, Any]:
    try:
        from matplotlib import colormaps
        from matplotlib.figure import Figure
    except ImportError:
        raise MissingDependency("matplotlib", "plot") from None
    return Figure, colormaps


def figure(schedule: Schedule, *, now: int | None = None, title: str | None = None) -> Any:
    """A matplotlib Figure with the space-time diagram of ``schedule``."""
    Figure, colormaps = _matplotlib()
    instance = schedule.instance
    line = zone_line(instance)
    position = {zone: index for index, zone in enumerate(line)}
    width = min(16.0, 7.0 + 0.12 * _horizon(schedule))
    fig = Figure(figsize=(width, 1.2 + 0.62 * len(line)), layout="constrained")
    ax = fig.add_subplot()
    _draw_single_tracks(ax, instance, position)
    colours = _colours(colormaps, len(instance.agvs))
    for agv, colour in zip(instance.agvs, colours, strict=True):
        _draw_agv(ax, schedule, agv, position, colour)
    violations = schedule.violations()
    _draw_window_breaks(ax, schedule, position)
    _draw_violations(ax, schedule, violations, position)
    start, end = _time_range(schedule)
    ax.set_xlim(start, end)
    if now is not None:
        ax.axvspan(start, now, color="0.5", alpha=0.1, lw=0, label="frozen past", zorder=0)
        ax.axvline(now, color="0.3", ls="--", lw=1)
        ax.annotate(
            f"now = {now}",
            (now, len(line) - 0.5),
            xytext=(3, 0),
            textcoords="offset points",
            fontsize=8,
            color="0.3",
            va="top",
        )
    _decorate(ax, schedule, line, violations, title)
    return fig


def _time_range(schedule: Schedule) -> tuple[float, float]:
    first, last = min(schedule.enter.values()), max(schedule.leave.values())
    margin = max(1.0, 0.03 * (last - first))
    return first - margin, last + margin


def _horizon(schedule: Schedule) -> int:
    return max(schedule.leave.values()) - min(schedule.enter.values())


def _colours(colormaps: Any, count: int) -> list[Any]:
    """Distinct qualitative colours: tab10 for few AGVs, tab20 (then tab20b) for more."""
    if count <= 10:
        return [colormaps["tab10"](i) for i in range(count)]
    palette = [colormaps["tab20"](i) for i in range(20)] + [colormaps["tab20b"](i) for i in range(20)]
    return [palette[i % len(palette)] for i in range(count)]


def _draw_single_tracks(ax: Any, instance: Instance, position: dict[str, int]) -> None:
    labelled = False
    for lane in instance.lanes:
        if not lane.single_track:
            continue
        low, high = sorted((position[lane.from_zone], position[lane.to_zone]))
        if high - low != 1:
            continue  # not adjacent on the drawn line: shading would cover other zones
        ax.axhspan(
            low,
            high,
            color="#f2d7a6",
            alpha=0.45,
            lw=0,
            hatch="//",
            ec="#d9a441",
            label=None if labelled else "single track",
            zorder=0,
        )
        labelled = True


def _draw_agv(ax: Any, schedule: Schedule, agv: Any, position: dict[str, int], colour: Any) -> None:
    xs: list[float] = []
    ys: list[float] = []
    for zone in agv.route:
        y = position[zone]
        enter, leave = schedule.enter[(agv.id, zone)], schedule.leave[(agv.id, zone)]
        xs += [enter, leave]
        ys += [y, y]
        ax.plot([enter, leave], [y, y], color=colour, lw=4, solid_capstyle="butt", zorder=3)
    ax.plot(xs, ys, color=colour, lw=1.6, marker="o", ms=2.5, zorder=2, label=f"AGV {agv.id}")
    ax.annotate(
        str(agv.id),
        (xs[0], ys[0]),
        xytext=(-4, 3),
        textcoords="offset points",
        fontsize=7,
        color=colour,
        ha="right",
        fontweight="bold",
    )


def _draw_window_breaks(ax: Any, schedule: Schedule, position: dict[str, int]) -> None:
    """Each time outside its window: a red ring on it, and the visit's window as a bracket below."""
    instance = schedule.instance
    labelled = False
    for agv in instance.agvs:
        for zone in agv.route:
            key, y = (agv.id, zone), position[zone]
            enter_window, leave_window = instance.enter_bounds(agv, zone), instance.leave_bounds(agv, zone)
            broken = [
                time
                for time, (low, high) in (
                    (schedule.enter[key], enter_window),
                    (schedule.leave[key], leave_window),
                )
                if not low <= time <= high
            ]
            if not broken:
                continue
            ax.plot(
                broken,
                [y] * len(broken),
                ls="none",
                marker="o",
                ms=13,
                mfc="none",
                mec="red",
                mew=2,
                zorder=5,
                label=None if labelled else "outside its window",
            )
            low, high = enter_window[0], leave_window[1]  # the visit must lie within [low, high]
            ax.plot(
                [low, low, high, high],
                [y - 0.14, y - 0.22, y - 0.22, y - 0.14],
                color="red",
                lw=1.2,
                zorder=5,
                label=None if labelled else "its window",
            )
            labelled = True


def _draw_violations(
    ax: Any, schedule: Schedule, violations: Sequence[Violation], position: dict[str, int]
) -> None:
    """Other broken constraints (exclusivity, headway, ...): a red square on each AGV involved."""
    labelled = False
    for violation in violations:
        if violation.family == "window":
            continue  # drawn with its window by _draw_window_breaks
        y = position[violation.zone]
        for agv_id in violation.agvs:
            x = schedule.enter[(agv_id, violation.zone)]
            ax.plot(
                [x],
                [y],
                ls="none",
                marker="s",
                ms=12,
                mfc="none",
                mec="red",
                mew=2,
                zorder=5,
                label=None if labelled else "broken constraint",
            )
            labelled = True


def _decorate(
    ax: Any, schedule: Schedule, line: list[str], violations: Sequence[Violation], title: str | None
) -> None:
    ax.set_yticks(range(len(line)), line)
    ax.set_ylim(-0.6, len(line) - 0.4)
    ax.grid(axis="y", color="0.75", lw=0.8)
    ax.grid(axis="x", color="0.9", lw=0.5)
    ax.set_axisbelow(True)
    ax.set_xlabel("time")
    ax.set_ylabel("zone")
    verdict = schedule.status if not violations else f"INVALID, {len(violations)} violations"
    heading = title or f"{schedule.instance.name}: objective {schedule.objective:.6g} ({verdict})"
    ax.set_title(heading, fontsize=11)
    columns = 1 if len(schedule.instance.agvs) <= 14 else 2
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=8, frameon=False, ncols=columns)


def output_format(path: Path | str) -> str:
    """The image format named by a file's suffix; InputError for anything else."""
    suffix = Path(path).suffix.lower().lstrip(".")
    if suffix not in FORMATS:
        raise InputError("--out", str(path), f"must end in one of {', '.join('.' + f for f in FORMATS)}")
    return suffix


def render(
    schedule: Schedule, image_format: str = "png", *, now: int | None = None, title: str | None = None
) -> bytes:
    """The diagram as image bytes (png, svg or pdf)."""
    if image_format not in FORMATS:
        raise InputError("format", image_format, f"must be one of {', '.join(FORMATS)}")
    with _LOCK:
        fig = figure(schedule, now=now, title=title)
        buffer = io.BytesIO()
        fig.savefig(buffer, format=image_format, dpi=150)
    return buffer.getvalue()


def save(schedule: Schedule, path: Path | str, *, now: int | None = None, title: str | None = None) -> Path:
    """Write the diagram to ``path``; the suffix picks the format."""
    target = Path(path)
    data = render(schedule, output_format(target), now=now, title=title)
    temporary = target.with_name(target.name + ".tmp")
    temporary.write_bytes(data)  # written whole, then renamed: no half-written image on failure
    temporary.replace(target)
    return target
