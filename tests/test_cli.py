"""The command line: outputs, exit codes, and one-line errors for bad input."""

import json
import subprocess
import sys

import pytest

from agv_rl.catalog import load_instance, reference
from agv_rl.cli import main
from agv_rl.cli.core import compare_with_cplex


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "agv_rl", *args], capture_output=True, text=True, timeout=120
    )


def test_instances_lists_every_bundled_instance(capsys):
    assert main(["instances"]) == 0
    out = capsys.readouterr().out
    for name in ("paper-tiny", "paper-2agv", "paper-21agv"):
        assert name in out
    assert "17.625" in out


def test_solve_writes_a_schedule_that_validates(tmp_path, capsys):
    out_file = tmp_path / "s.json"
    assert main(["solve", "paper-7agv", "--time-limit", "10", "--workers", "1", "--out", str(out_file)]) == 0
    printed = capsys.readouterr().out
    assert "paper-7agv: optimal" in printed
    assert "equals the paper's published CPLEX objective 4.25" in printed
    assert "AGV   6:" in printed
    data = json.loads(out_file.read_text())
    assert data["format"] == "agv-schedule/1" and data["objective"] == pytest.approx(4.25)
    assert data["violations"] == [] and data["status"] == "optimal"
    assert main(["validate", "paper-7agv", str(out_file)]) == 0
    assert "feasible, objective 4.25" in capsys.readouterr().out


def test_validate_reports_violations_and_exits_nonzero(tmp_path, capsys):
    good = tmp_path / "good.json"
    main(["solve", "paper-4agv", "--time-limit", "5", "--workers", "1", "--out", str(good)])
    data = json.loads(good.read_text())
    data["agvs"][0]["zones"][0]["leave"] = data["agvs"][0]["zones"][0]["enter"]  # no zone time
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    capsys.readouterr()
    assert main(["validate", "paper-4agv", str(good), str(bad)]) == 1
    lines = capsys.readouterr().out.strip().splitlines()
    assert len(lines) == 2
    assert lines[0].endswith("feasible, objective 8.2")
    assert "infeasible" in lines[1] and "zone_time" in lines[1]


def test_compare_with_cplex_says_so_plainly():
    assert compare_with_cplex("paper-21agv", 17.55).startswith(
        "BETTER than the paper's published CPLEX objective 17.625"
    )
    assert compare_with_cplex("paper-21agv", 17.625).startswith("equals")
    assert compare_with_cplex("paper-21agv", 18).startswith("worse")


@pytest.mark.parametrize(
    ("content", "expected"),
    [
        ('{"format": "agv-instance/1", "name": "x", ', "malformed JSON"),
        ('{"format": "agv-instance/2"}', "format: must be 'agv-instance/1'"),
        (
            '{"format": "agv-instance/1", "name": "x", "d_max": 5, "zone_time": 2,'
            ' "lanes": [], "agvs": [{"id": 0, "route": ["q"], "release": 0, "weight": 1}]}',
            "agvs[0].route[0]: unknown zone (got 'q')",
        ),
    ],
)
def test_bad_instance_files_give_one_line_and_exit_2(tmp_path, content, expected):
    path = tmp_path / "bad.json"
    path.write_text(content)
    completed = run_cli("solve", str(path))
    assert completed.returncode == 2
    assert completed.stderr.count("\n") == 1 and "Traceback" not in completed.stderr
    assert expected in completed.stderr


def test_unknown_instance_and_bad_options_exit_2(capsys):
    assert main(["solve", "no-such-instance"]) == 2
    assert "neither a bundled name" in capsys.readouterr().err
    assert main(["solve", "paper-2agv", "--solver", "gurobi"]) == 2
    assert "unknown solver" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stopped:
        main(["solve", "paper-2agv", "--time-limit", "-3"])
    assert stopped.value.code == 2
    with pytest.raises(SystemExit):
        main(["solve", "paper-2agv", "--workers", "zero"])


def test_out_into_missing_folder_is_refused_before_solving(tmp_path, capsys):
    assert main(["solve", "paper-2agv", "--out", str(tmp_path / "nope" / "s.json")]) == 2
    assert "--out" in capsys.readouterr().err


def test_stats_for_the_tight_formulation(capsys):
    assert main(["stats", "paper-21agv", "--formulation", "tight", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    instance = load_instance("paper-21agv")
    stays = sum(len(ids) for ids in instance.agvs_at.values() if len(ids) > 1)
    # the paper ILP's time variables (reference.json) plus one stay per visit of a shared zone
    assert stats["int"] == reference("paper-21agv")["ilp"]["int"] + stays == 252
    assert stats["bool"] == 347 and stats["pair_keys_merged"] == 216  # of the ILP's 1134 binaries
    assert stats["dominance_fixed_pairs"] == 36
