"""Space-time diagrams: the zone line, the images, the highlights, and the command line."""

from __future__ import annotations

import json
import sys

import pytest
from conftest import agv, lane, make_instance

from agv_rl import plot
from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.errors import InputError, MissingDependency
from agv_rl.schedule import Schedule
from agv_rl.solvers import solve


@pytest.fixture(scope="module")
def plan7() -> Schedule:
    return solve("paper-7agv", time_limit=2, workers=1).schedule


def labels(figure) -> list[str]:
    return figure.axes[0].get_legend_handles_labels()[1]


def test_zone_line_walks_a_chain_from_one_end():
    assert plot.zone_line(load_instance("paper-21agv")) == ["s0", "s1", "s2", "s3", "s4", "s5", "s6"]
    branched = make_instance(
        [lane("hub", "a"), lane("hub", "b"), lane("b", "c"), lane("x", "y")],
        [agv(0, ["a", "hub", "b", "c"]), agv(1, ["x", "y"])],
    )
    line = plot.zone_line(branched)
    assert sorted(line) == sorted(branched.zones)
    assert abs(line.index("b") - line.index("c")) == 1  # neighbours stay together


def test_png_and_svg_bytes(plan7):
    assert plot.render(plan7, "png").startswith(b"\x89PNG")
    assert b"<svg" in plot.render(plan7, "svg")[:500]
    with pytest.raises(InputError, match="format"):
        plot.render(plan7, "gif")


def test_a_valid_timetable_has_one_line_per_agv_and_marks_the_single_track(plan7):
    figure = plot.figure(plan7)
    names = labels(figure)
    assert [f"AGV {a.id}" for a in plan7.instance.agvs] == [n for n in names if n.startswith("AGV")]
    assert "single track" in names
    assert "outside its window" not in names and "broken constraint" not in names
    assert "(optimal)" in figure.axes[0].get_title()


def test_violations_are_highlighted(plan7):
    enter, leave = dict(plan7.enter), dict(plan7.leave)
    enter[(3, "s0")], leave[(3, "s0")] = 90, 92  # past its window
    enter[(0, "s0")], leave[(0, "s0")] = 1, 3  # inside s0 together with AGV 1
    broken = Schedule(plan7.instance, enter, leave)
    figure = plot.figure(broken)
    names = labels(figure)
    assert {"outside its window", "its window", "broken constraint"} <= set(names)
    assert "INVALID" in figure.axes[0].get_title()


def test_now_shades_the_frozen_past(plan7):
    assert "frozen past" in labels(plot.figure(plan7, now=16))


def test_save_picks_the_format_from_the_suffix(plan7, tmp_path):
    target = plot.save(plan7, tmp_path / "d.svg")
    assert target.read_text(encoding="utf-8").lstrip().startswith("<?xml")
    with pytest.raises(InputError, match="--out"):
        plot.save(plan7, tmp_path / "d.jpeg")


def test_missing_matplotlib_is_a_clear_error(plan7, monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)
    with pytest.raises(MissingDependency, match="agv-rl\\[plot\\]"):
        plot.figure(plan7)


def test_plot_command(plan7, tmp_path, capsys):
    schedule_file = tmp_path / "s.json"
    schedule_file.write_text(json.dumps(plan7.to_dict()))
    image = tmp_path / "d.png"
    assert main(["plot", "paper-7agv", str(schedule_file), "--out", str(image), "--now", "12"]) == 0
    assert image.read_bytes().startswith(b"\x89PNG")
    assert "valid" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--out", "{tmp}/d.gif"], "--out"),
        (["--out", "{tmp}/missing/d.png"], "folder does not exist"),
    ],
)
def test_plot_command_bad_targets(plan7, tmp_path, capsys, args, message):
    schedule_file = tmp_path / "s.json"
    schedule_file.write_text(json.dumps(plan7.to_dict()))
    argv = ["plot", "paper-7agv", str(schedule_file)] + [a.format(tmp=tmp_path) for a in args]
    assert main(argv) == 2
    assert message in capsys.readouterr().err


def test_plot_command_bad_schedule(tmp_path, capsys):
    schedule_file = tmp_path / "s.json"
    schedule_file.write_text('{"format": "agv-schedule/1", "agvs": [{"id": 77, "zones": []}]}')
    assert main(["plot", "paper-7agv", str(schedule_file), "--out", str(tmp_path / "d.png")]) == 2
    assert "agvs[0].id" in capsys.readouterr().err


def test_solve_can_save_the_diagram(tmp_path, capsys):
    image = tmp_path / "solved.svg"
    assert main(["solve", "paper-4agv", "--time-limit", "5", "--workers", "1", "--plot", str(image)]) == 0
    assert "<svg" in image.read_text(encoding="utf-8")[:1000]
    assert main(["solve", "paper-4agv", "--plot", str(tmp_path / "x.bmp")]) == 2
