"""The evaluation's picture: objective over time, one panel per instance, one style per method.

Each method's line is the median over repeats of the best objective found by each time (a
repeat without a timetable yet counts as worse than any, as in the table), and a band spans the
best to the worst repeat. Every panel has the same time axis, from the first timetable any run
found to the time limit, so panels can be compared at a glance; the axis is logarithmic with
ticks at 1, 2 and 5 times a power of ten (fewer when the range is wide) and no minor labels.
Methods differ in colour, dash pattern, marker and width (the first drawn widest), so that two
methods with the same curve stay visible as a wide line with a narrower one on top.

matplotlib is imported lazily and used through its object API (no pyplot state), as in
:mod:`agv_rl.plot`.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from agv_rl.errors import MissingDependency
from agv_rl.evaluation import Record, best_known, median_missing_last, objective_at

STYLES = ("-", "--", ":", "-.", (0, (5, 1, 1, 1, 1, 1)), (0, (1, 3)))
MARKERS = ("o", "s", "^", "D", "v", "P", "X", "*")
SMALLEST_TIME = 1e-3  # a log axis needs a positive start; 1 ms is below any solve's first answer
MAX_TIME_TICKS = 6  # labelled ticks per panel: readable in a 5-inch-wide panel
DPI = 110  # of the saved PNG
MARGIN = 1.15  # factor of room left and right of the time range on the log axis


def time_range(records: Sequence[Record]) -> tuple[float, float]:
    """From the first timetable any run found to the time limit (or the longest run)."""
    firsts = [r.history[0][0] for r in records if r.history]
    start = max(SMALLEST_TIME, min(firsts, default=SMALLEST_TIME))
    limits = [r.time_limit for r in records if r.time_limit is not None]
    end = max(limits) if limits else max((r.wall_s for r in records), default=1.0)
    end = max(end, max((t for r in records for t, _ in r.history), default=end))
    if end <= start * 1.5:  # a degenerate range (all at once): give the axis some width
        end = start * 10
    return start, end


def time_ticks(start: float, end: float) -> list[float]:
    """Ticks at 1-2-5 times powers of ten within [start, end], thinned to at most
    MAX_TIME_TICKS (1-2-5, then 1-3, then powers of ten, then every other power)."""
    low, high = math.floor(math.log10(start)), math.ceil(math.log10(end))
    for steps in ((1, 2, 5), (1, 3), (1,)):
        ticks = [m * 10.0**e for e in range(low, high + 1) for m in steps]
        ticks = [t for t in ticks if start <= t * (1 + 1e-9) and t <= end * (1 + 1e-9)]
        if len(ticks) <= MAX_TIME_TICKS:
            return ticks
    stride = math.ceil(len(ticks) / MAX_TIME_TICKS)
    return ticks[::stride]


def _tick_text(value: float) -> str:
    return f"{value:g}"


def median_curve(
    runs: Sequence[Record], times: Sequence[float]
) -> tuple[list[float | None], list[float | None], list[float | None]]:
    """At each time: the median over runs (missing counts worst), the best and the worst of the
    runs that have a timetable by then (None where none has)."""
    medians, lows, highs = [], [], []
    for t in times:
        values = [objective_at(r, t) for r in runs]
        present = [v for v in values if v is not None]
        medians.append(median_missing_last(values))
        lows.append(min(present) if present else None)
        highs.append(max(present) if present else None)
    return medians, lows, highs


def _sample_times(runs: Sequence[Record], start: float, end: float) -> list[float]:
    """Every time a run improved, inside the range, plus both ends: the curves are steps."""
    times = {start, end}
    times.update(min(max(t, start), end) for r in runs for t, _ in r.history)
    return sorted(times)


def figure(records: Sequence[Record]) -> Any:
    """A matplotlib Figure of the evaluation (see the module docstring)."""
    Figure, colormaps, ticker = _matplotlib()
    instances = list(dict.fromkeys(r.instance for r in records))
    methods = list(dict.fromkeys(r.method for r in records))
    repeats = len({r.repeat for r in records})
    columns = min(3, max(1, len(instances)))
    rows = math.ceil(len(instances) / columns) if instances else 1
    fig = Figure(figsize=(5.2 * columns, 3.5 * rows + 0.9), layout="constrained")
    axes = fig.subplots(rows, columns, squeeze=False, sharex=True)
    start, end = time_range(records)
    ticks = time_ticks(start, end)
    colours = colormaps["tab10"]
    for panel, instance in zip(axes.flat, instances, strict=False):
        for index, method in enumerate(methods):
            runs = [r for r in records if r.instance == instance and r.method == method]
            _draw_method(panel, runs, index, len(methods), colours(index % 10), start, end, repeats)
        target = best_known(records, instance)
        if target is not None:
            panel.axhline(target, color="0.45", ls=(0, (1, 2)), lw=1, zorder=1)
        _fit_objectives(panel)
        _decorate(panel, instance, target, ticker, ticks, start, end)
    for panel in list(axes.flat)[len(instances) :]:
        panel.set_visible(False)
    # every method once, from whichever panel drew it: a method without a timetable on some
    # instance has no line in that panel
    legend: dict[str, Any] = {}
    for panel in axes.flat:
        for handle, label in zip(*panel.get_legend_handles_labels(), strict=True):
            legend.setdefault(label, handle)
    if legend:
        ordered = [label for label in methods if label in legend]
        fig.legend(
            [legend[label] for label in ordered],
            ordered,
            loc="outside lower center",
            ncols=min(len(ordered), 4),
            fontsize=9,
        )
    spread = "1 repeat" if repeats == 1 else f"median of {repeats} repeats, band: best to worst repeat"
    fig.suptitle(f"best objective over time ({spread}; dotted: best known)", fontsize=11)
    return fig


def _draw_method(
    panel: Any,
    runs: Sequence[Record],
    index: int,
    count: int,
    colour: Any,
    start: float,
    end: float,
    repeats: int,
) -> None:
    if not any(r.history for r in runs):
        return
    times = _sample_times(runs, start, end)
    medians, lows, highs = median_curve(runs, times)
    width = 1.4 + 1.6 * (count - 1 - index) / max(1, count - 1)  # the first method widest
    changes = [
        i for i in range(len(times)) if medians[i] is not None and (i == 0 or medians[i] != medians[i - 1])
    ]
    panel.step(
        times,
        [math.nan if v is None else v for v in medians],
        where="post",
        color=colour,
        ls=STYLES[index % len(STYLES)],
        lw=width,
        marker=MARKERS[index % len(MARKERS)],
        markevery=changes,
        ms=3.5 + width,
        mfc="white",
        alpha=0.95,
        zorder=3 + index,
        label=runs[0].method,
    )
    if repeats > 1:
        present = [low is not None for low in lows]
        panel.fill_between(
            times,
            [math.nan if v is None else v for v in lows],
            [math.nan if v is None else v for v in highs],
            where=present,
            step="post",
            color=colour,
            alpha=0.15,
            lw=0,
            zorder=2,
        )


def _fit_objectives(panel: Any) -> None:
    """The y range of the median lines and the target: a worst repeat's first timetable (the
    band's top) can be far above, and would squeeze the lines into a strip."""
    values = [y for line in panel.get_lines() for y in line.get_ydata() if math.isfinite(y)]
    if not values:
        return
    low, high = min(values), max(values)
    room = 0.06 * (high - low) if high > low else max(0.05 * abs(high), 0.05)
    panel.set_ylim(low - room, high + room)


def _decorate(
    panel: Any, instance: str, target: float | None, ticker: Any, ticks: list[float], start: float, end: float
) -> None:
    panel.set_xscale("log")
    panel.set_xlim(start / MARGIN, end * MARGIN)  # a little room, so the first point is not on the frame
    panel.xaxis.set_major_locator(ticker.FixedLocator(ticks))
    panel.xaxis.set_major_formatter(ticker.FuncFormatter(lambda value, _: _tick_text(value)))
    panel.xaxis.set_minor_locator(ticker.NullLocator())
    panel.tick_params(axis="x", labelbottom=True, labelsize=8)  # every panel labelled, not only the lowest
    panel.tick_params(axis="y", labelsize=8)
    panel.yaxis.set_major_locator(ticker.MaxNLocator(nbins=5))
    panel.yaxis.set_major_formatter(ticker.ScalarFormatter(useOffset=False))
    panel.grid(color="0.9", lw=0.6)
    suffix = "" if target is None else f" (best known {target:g})"
    panel.set_title(instance + suffix, fontsize=10)
    panel.set_xlabel("seconds", fontsize=9)
    panel.set_ylabel("objective", fontsize=9)


def save(records: Sequence[Record], path: Path) -> Path:
    """Write the figure (PNG, or whatever the suffix names) and return ``path``."""
    fig = figure(records)
    fig.savefig(path, dpi=DPI)
    return path


def _matplotlib() -> tuple[Any, Any, Any]:
    try:
        from matplotlib import colormaps, ticker
        from matplotlib.figure import Figure
    except ImportError:
        raise MissingDependency("matplotlib", "plot") from None
    return Figure, colormaps, ticker
