"""The quantum path on the command line: export, stats --qubo, and the solvers via solve."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

dimod = pytest.importorskip("dimod")

from agv_rl.cli import main  # noqa: E402


@pytest.mark.parametrize("fmt", ["cqm", "lp", "mps"])
def test_export_writes_each_format(tmp_path, capsys, fmt):
    out = tmp_path / f"model.{fmt}"
    assert main(["export", "paper-4agv", "--out", str(out)]) == 0
    printed = capsys.readouterr().out
    assert f"({fmt}): 20 integer and 16 binary variables, 10 equalities, 34 inequalities" in printed
    assert out.stat().st_size > 0 and not (tmp_path / f"model.{fmt}.tmp").exists()
    if fmt == "cqm":
        with out.open("rb") as handle:
            assert len(dimod.ConstrainedQuadraticModel.from_file(handle).constraints) == 44
    elif fmt == "lp":
        assert len(dimod.lp.load(str(out)).variables) == 36
    else:
        assert out.read_text().startswith("NAME paper_4agv\n")


def test_export_format_option_wins_over_the_suffix(tmp_path):
    out = tmp_path / "model.txt"
    assert main(["export", "paper-2agv", "--format", "lp", "--out", str(out)]) == 0
    assert "Subject To" in out.read_text()


def test_export_errors_are_one_line(tmp_path, capsys):
    assert main(["export", "paper-2agv", "--out", str(tmp_path / "model.txt")]) == 2
    assert capsys.readouterr().err.count("\n") == 1
    assert main(["export", "paper-2agv", "--out", str(tmp_path / "missing" / "m.lp")]) == 2
    assert "its folder does not exist" in capsys.readouterr().err


def test_stats_qubo_json_reports_the_qubo_next_to_table_1(capsys):
    assert main(["stats", "paper-2agv", "--formulation", "paper", "--qubo", "--json"]) == 0
    stats = json.loads(capsys.readouterr().out)
    assert stats["int"] == 12  # the Table 2 counts are still there
    qubo = stats["qubo"]
    assert (qubo["variables"], qubo["couplings"], qubo["linear_terms"]) == (122, 1066, 122)
    assert qubo["paper"] == {"variables": 122, "couplings": 1066, "linear_fields": 121}


def test_stats_qubo_text(capsys):
    assert main(["stats", "paper-7agv", "--qubo"]) == 0
    out = capsys.readouterr().out
    assert "QUBO (penalty 5): 1204 variables" in out and "19084 couplings" in out
    assert "paper's Table 1: 1204 variables, 19084 couplings, 1183 linear fields" in out


def test_solve_with_the_offline_solvers(capsys):
    assert main(["solve", "paper-tiny", "--solver", "dimod-exact"]) == 0
    assert "paper-tiny: optimal with solver dimod-exact" in capsys.readouterr().out
    assert main(["solve", "paper-2agv", "--solver", "qubo-sa", "--seed", "1"]) == 0
    assert "feasible with solver qubo-sa" in capsys.readouterr().out
    assert main(["solve", "paper-2agv", "--solver", "dimod-exact"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "more than max_assignments" in err


def test_importing_agv_rl_and_its_cli_does_not_load_dimod():
    code = (
        "import sys, agv_rl, agv_rl.solvers, agv_rl.cli\n"
        "agv_rl.cli.build_parser()\n"
        "assert not any(m.startswith(('dimod', 'dwave')) for m in sys.modules), 'dimod loaded'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)
