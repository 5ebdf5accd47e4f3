"""The evaluation's objective-over-time picture: readable whatever the number of repeats."""

import itertools

import numpy as np
import pytest

from agv_rl.evaluation import Record
from agv_rl.evaluation_plot import DPI as SAVED_DPI
from agv_rl.evaluation_plot import MARGIN, figure, time_range, time_ticks

pytest.importorskip("matplotlib")

INSTANCES = [f"paper-{n}agv" for n in (2, 4, 6, 7, 12, 15, 21)]
TIME_LIMIT = 5.0


# seconds to the first timetable, as CP-SAT takes on the paper instances (2 workers)
FIRST_TIMETABLE = (0.012, 0.01, 0.02, 0.025, 0.13, 0.18, 0.25)


def synthetic_records(repeats: int, *, first: float = 1.0, limit: float = TIME_LIMIT) -> list[Record]:
    """Runs like an evaluation's: cold improves in steps from its first timetable (at
    FIRST_TIMETABLE times ``first`` seconds); ppo+hint starts at the optimum, so the two coincide
    from then on. The largest instance's panel alone spans little more than one decade of time,
    where matplotlib's own log axis labels its minor ticks too."""
    rng = np.random.default_rng(repeats)
    records = []
    for repeat, (index, instance) in itertools.product(range(repeats), enumerate(INSTANCES)):
        optimum = 4.0 + index
        start = first * FIRST_TIMETABLE[index] * rng.uniform(0.8, 1.5)
        steps = [(start * 2**k, optimum + 3.0 / (1 + k)) for k in range(5)] + [(start * 40, optimum)]
        steps = [(min(t, limit), v) for t, v in steps]
        histories = {"cold": steps, "ppo+hint": [(start * 1.1, optimum)]}
        for method, history in histories.items():
            records.append(
                Record(
                    instance=instance,
                    method=method,
                    repeat=repeat,
                    status="feasible",
                    objective=history[-1][1],
                    bound=None,
                    wall_s=limit,
                    history=history,
                    published=optimum if index < 6 else None,
                    time_limit=limit,
                )
            )
    return records


def overlapping_labels(fig) -> list[tuple[str, str]]:
    """Pairs of visible tick labels, titles and axis labels whose boxes intersect once drawn."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    canvas = FigureCanvasAgg(fig)  # the canvas savefig draws PNGs with, at the saved dpi
    fig.set_dpi(SAVED_DPI)
    canvas.draw()
    renderer = canvas.get_renderer()
    texts = []
    for axes in fig.axes:
        if not axes.get_visible():
            continue
        for axis in (axes.xaxis, axes.yaxis):
            low, high = sorted(axis.get_view_interval())
            for tick in [*axis.get_major_ticks(), *axis.get_minor_ticks()]:  # minor labels too
                drawn = low - 1e-9 * abs(low) <= tick.get_loc() <= high + 1e-9 * abs(high)
                label = tick.label1
                if drawn and label.get_visible() and label.get_text():
                    texts.append(label)
        texts += [t for t in (axes.title, axes.xaxis.label, axes.yaxis.label) if t.get_text()]
    boxes = [(t.get_text(), t.get_window_extent(renderer)) for t in texts]
    return [
        (a, b)
        for (a, box_a), (b, box_b) in itertools.combinations(boxes, 2)
        if box_a.width and box_b.width and box_a.overlaps(box_b)
    ]


@pytest.mark.parametrize("repeats", [1, 5])
def test_no_tick_label_overlaps_another_text(repeats):
    fig = figure(synthetic_records(repeats))
    assert overlapping_labels(fig) == []


def test_no_overlap_on_a_wide_time_range():
    fig = figure(synthetic_records(3, first=0.1, limit=600.0))
    assert overlapping_labels(fig) == []
    labels = [t.get_text() for t in fig.axes[0].get_xticklabels() if t.get_text()]
    assert 3 <= len(labels) <= 6


@pytest.mark.parametrize("repeats", [1, 5])
def test_panels_share_the_time_axis_from_first_timetable_to_the_limit(repeats):
    records = synthetic_records(repeats)
    fig = figure(records)
    first = min(r.history[0][0] for r in records)
    shown = [axes for axes in fig.axes if axes.get_visible()]
    assert len(shown) == len(INSTANCES)
    for axes in shown:
        assert axes.get_xlim() == pytest.approx((first / MARGIN, TIME_LIMIT * MARGIN))
        assert axes.get_xscale() == "log"
        assert [t for t in axes.get_xticklabels() if t.get_text()]  # labelled, not only the lowest row


def test_one_median_line_per_method_and_a_band_only_with_repeats():
    for repeats, bands in ((1, 0), (5, 2)):
        fig = figure(synthetic_records(repeats))
        axes = fig.axes[0]
        methods = [line for line in axes.get_lines() if not line.get_label().startswith("_")]
        assert [line.get_label() for line in methods] == ["cold", "ppo+hint"]
        assert len(axes.collections) == bands


def test_the_median_is_taken_over_repeats():
    records = [r for r in synthetic_records(5) if r.instance == "paper-21agv" and r.method == "cold"]
    fig = figure(records)
    line = next(line for line in fig.axes[0].get_lines() if line.get_label() == "cold")
    times, values = line.get_xdata(), line.get_ydata()
    late = times[-1]
    assert values[-1] == pytest.approx(10.0)  # every repeat reached the optimum by the end
    early = min(r.history[2][0] for r in records)  # before most repeats improved twice
    from agv_rl.evaluation import median_missing_last, objective_at

    at = np.searchsorted(times, early, side="right") - 1
    assert values[at] == pytest.approx(median_missing_last([objective_at(r, early) for r in records]))
    assert late == pytest.approx(TIME_LIMIT)


def test_coinciding_methods_stay_distinguishable():
    fig = figure(synthetic_records(1))
    lines = [line for line in fig.axes[0].get_lines() if not line.get_label().startswith("_")]
    styles = {(line.get_linestyle(), line.get_marker()) for line in lines}
    assert len(styles) == len(lines)
    widths = [line.get_linewidth() for line in lines]
    assert widths == sorted(widths, reverse=True) and widths[0] > widths[-1]  # the first shows around


def test_time_ticks_thin_out_on_wide_ranges():
    assert time_ticks(0.004, 5) == pytest.approx([0.01, 0.03, 0.1, 0.3, 1, 3])
    assert time_ticks(0.2, 5) == pytest.approx([0.2, 0.5, 1, 2, 5])
    assert len(time_ticks(0.001, 600)) <= 6


def test_time_range_falls_back_to_the_longest_run():
    records = synthetic_records(1)
    for record in records:
        record.time_limit = None
    start, end = time_range(records)
    assert end == pytest.approx(TIME_LIMIT) and start == pytest.approx(min(r.history[0][0] for r in records))


@pytest.mark.parametrize("repeats", [1, 5])
def test_a_real_evaluation_renders_readably(repeats, tmp_path):
    from agv_rl.catalog import load_instance
    from agv_rl.evaluation import evaluate, write_outputs

    instances = [load_instance(name) for name in ("paper-2agv", "paper-4agv", "paper-7agv")]
    records = evaluate(instances, ["cold", "rule:fcfs+hint"], time_limit=0.5, repeats=repeats, workers=1)
    assert overlapping_labels(figure(records)) == []
    written = write_outputs(records, tmp_path)
    assert written[-1].name == "objective_over_time.png" and written[-1].stat().st_size > 10_000


def test_the_legend_names_a_method_missing_from_the_first_panel():
    records = synthetic_records(1)
    for record in records:
        if record.method == "ppo+hint" and record.instance == INSTANCES[0]:
            record.history, record.objective = [], None  # its rollout broke a window there
    legend = figure(records).legends[0]
    assert [text.get_text() for text in legend.get_texts()] == ["cold", "ppo+hint"]
