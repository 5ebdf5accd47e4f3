"""The command line: outputs, exit codes, and one-line errors for bad input."""

import argparse
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from agv_rl.catalog import (
    bundled_names,
    content_hash,
    load_instance,
    published,
    published_objective,
    reference,
)
from agv_rl.cli import build_parser, main
from agv_rl.cli.core import compare_with_cplex
from agv_rl.instance import Instance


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
    paper21 = load_instance("paper-21agv")
    assert compare_with_cplex(paper21, 17.55).startswith(
        "BETTER than the paper's published CPLEX objective 17.625"
    )
    assert compare_with_cplex(paper21, 17.625).startswith("equals")
    assert compare_with_cplex(paper21, 18).startswith("worse")


def edited_paper_21agv(tmp_path) -> Path:
    """paper-21agv, still called so, with one release moved: another problem."""
    data = load_instance("paper-21agv").to_dict()
    data["agvs"][3]["release"] += 1
    path = tmp_path / "paper-21agv.json"
    path.write_text(json.dumps(data))
    return path


def test_an_edited_paper_instance_is_not_judged_by_the_papers_figure(tmp_path, capsys):
    path = edited_paper_21agv(tmp_path)
    edited = load_instance(path)
    assert edited.name == "paper-21agv"
    assert published(edited) == {} and published_objective(edited) is None
    assert compare_with_cplex(edited, 17.625) == "no published CPLEX objective for this instance"
    assert main(["solve", str(path), "--solver", "rule:fcfs"]) in (0, 1)
    assert "17.625" not in capsys.readouterr().out
    # the same problem under another name keeps its yardstick
    renamed = Instance.from_dict({**load_instance("paper-21agv").to_dict(), "name": "my-line"})
    assert published_objective(renamed) == 17.625 and published(renamed)["name"] == "paper-21agv"


def test_every_bundled_instance_matches_its_stored_hash():
    for name in bundled_names():
        entry = reference(name)
        assert entry["sha256"] == content_hash(load_instance(name)), name
        assert published(load_instance(name))["name"] == name


@pytest.fixture(scope="module")
def parser():
    return build_parser()


def subcommands(parser) -> dict[str, argparse.ArgumentParser]:
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(action.choices)


SUBCOMMANDS = sorted(subcommands(build_parser()))


def bad_values(subparser: argparse.ArgumentParser) -> list[tuple[str, str]]:
    """(option, value) pairs that every typed or restricted option must refuse."""
    pairs = []
    for action in subparser._actions:
        if not action.option_strings or action.nargs == 0:
            continue
        if action.choices is not None or action.type not in (None, str, Path):
            pairs.append((action.option_strings[-1], "nope"))
    return pairs


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_a_bad_option_is_one_line_and_exit_2_for_every_subcommand(command, parser, capsys):
    # an unknown option, or (checked first) a missing required one
    cases = [(["--no-such-option"], ("unrecognized arguments: --no-such-option", "are required"))]
    cases += [
        ([option, value], (f"{option}: ",)) for option, value in bad_values(subcommands(parser)[command])
    ]
    for arguments, expected in cases:
        with pytest.raises(SystemExit) as stopped:
            main([command, *arguments])
        err = capsys.readouterr().err
        assert stopped.value.code == 2, arguments
        assert err.count("\n") == 1 and err.endswith("\n"), err
        assert err.startswith(f"agv-rl {command}: error: "), err
        assert any(text in err for text in expected), err
        assert "usage:" not in err


@pytest.mark.parametrize(
    ("arguments", "line"),
    [
        (
            ["solve", "paper-2agv", "--time-limit", "-1"],
            "agv-rl solve: error: --time-limit: must be a positive number of seconds (got -1)",
        ),
        (
            ["solve", "paper-2agv", "--workers", "0"],
            "agv-rl solve: error: --workers: must be a whole number >= 1 (got 0)",
        ),
        (
            ["solve", "paper-2agv", "--fix-fraction", "2"],
            "agv-rl solve: error: --fix-fraction: must be a number from 0 to 1 (got 2)",
        ),
        (
            ["solve", "paper-2agv", "--samples", "0"],
            "agv-rl solve: error: --samples: must be a whole number >= 1 (got 0)",
        ),
        (
            ["solve", "paper-2agv", "--option", "num_reads"],
            "agv-rl solve: error: --option: must be KEY=VALUE (got 'num_reads')",
        ),
        (
            ["stats", "paper-2agv", "--formulation", "big-m"],
            "agv-rl stats: error: --formulation: must be one of tight, paper (got 'big-m')",
        ),
        (
            ["evaluate"],
            "agv-rl evaluate: error: the following arguments are required: --out "
            "(see agv-rl evaluate --help)",
        ),
        (
            ["solve"],
            "agv-rl solve: error: the following arguments are required: INSTANCE (see agv-rl solve --help)",
        ),
    ],
)
def test_option_errors_read_as_one_line(arguments, line, capsys):
    with pytest.raises(SystemExit) as stopped:
        main(arguments)
    assert stopped.value.code == 2
    assert capsys.readouterr().err == line + "\n"


@pytest.mark.parametrize("command", SUBCOMMANDS)
def test_every_option_has_help_and_states_its_default_once(command, parser):
    for action in subcommands(parser)[command]._actions:
        name = "/".join(action.option_strings) or action.dest
        assert action.help and action.help.strip(), f"agv-rl {command} {name} has no help text"
        assert action.help.lower().count("default") <= 1, f"agv-rl {command} {name}: {action.help}"


def test_help_pages_render(capsys):
    for command in SUBCOMMANDS:
        with pytest.raises(SystemExit) as stopped:
            main([command, "--help"])
        assert stopped.value.code == 0
        assert capsys.readouterr().out.startswith(f"usage: agv-rl {command}")


def test_an_unknown_warm_start_rule_blames_the_warm_start(capsys):
    assert main(["solve", "paper-2agv", "--warm-start", "rule:nope"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("agv-rl: error: warm_start: unknown rule") and "(got 'rule:nope')" in err


@pytest.mark.parametrize("suffix", ["@learnedguard", "@nope"])
def test_a_rule_solver_with_a_suffix_rules_do_not_take_says_which_they_do(capsys, suffix):
    assert main(["solve", "paper-2agv", "--solver", f"rule:fcfs{suffix}"]) == 2
    err = capsys.readouterr().err
    assert err.startswith(
        "agv-rl: error: solver: a rule takes @guard, @rankguard, @lookguard, @raw, @selfguard, "
        "@bestguard, @autoguard or @fullguard"
    )
    assert suffix in err
    assert err.count("\n") == 1  # one line


def test_smiths_rule_under_the_auto_guard_is_a_solver_like_any_other(tmp_path, capsys):
    """``ppo``'s control from the command line: the same objective as the proposer's rollout, and a
    timetable that ``agv-rl validate`` accepts."""
    from agv_rl.proposers import rollout_result

    out, solver = tmp_path / "s.json", "rule:weighted_shortest@autoguard"
    assert main(["solve", "paper-15agv", "--solver", solver, "--out", str(out)]) == 0
    expected = rollout_result(load_instance("paper-15agv"), solver).objective
    assert f"objective {expected:.6g}" in capsys.readouterr().out
    assert main(["validate", "paper-15agv", str(out)]) == 0


def test_validate_exits_2_for_files_it_cannot_read(tmp_path, capsys):
    good = tmp_path / "good.json"
    main(["solve", "paper-2agv", "--time-limit", "5", "--workers", "1", "--out", str(good)])
    capsys.readouterr()
    malformed = tmp_path / "malformed.json"
    malformed.write_text('{"format": "agv-schedule/1", ')
    short = tmp_path / "short.json"
    data = json.loads(good.read_text())
    short.write_text(json.dumps({**data, "agvs": data["agvs"][:1]}))
    missing = tmp_path / "missing.json"
    for bad, expected in (
        (missing, "cannot be read: No such file or directory"),
        (malformed, "malformed JSON"),
        (short, "agvs: AGV 1 is missing"),
    ):
        assert main(["validate", "paper-2agv", str(good), str(bad)]) == 2
        captured = capsys.readouterr()
        assert captured.out.strip().endswith("feasible, objective 4")  # the good file is still judged
        assert captured.err.count("\n") == 1 and expected in captured.err
        assert captured.err.startswith(f"agv-rl validate: error: {bad}: ")


def test_stats_defaults_to_the_tight_formulation_and_keeps_columns_apart(capsys):
    assert main(["stats", "paper-21agv"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert lines[0] == "paper-21agv, tight formulation:"
    for line in lines[1:]:
        _, value = line.split()
        assert value.isdigit(), line  # "enforced_constraints1558" would not split
    assert any(re.fullmatch(r"  enforced_constraints +1558", line) for line in lines)
    assert main(["stats", "paper-4agv", "--formulation", "paper"]) == 0
    out = capsys.readouterr().out
    assert "  rows zone_exclusivity  16" in out and "(identical)" in out


def test_solve_says_where_it_drew_the_diagram(tmp_path, capsys):
    image = tmp_path / "d.png"
    assert main(["solve", "paper-4agv", "--time-limit", "5", "--workers", "1", "--plot", str(image)]) == 0
    assert f"diagram written to {image}" in capsys.readouterr().out and image.is_file()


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


def test_the_solver_help_names_every_rule(capsys):
    from agv_rl.policies.rules import LOOKAHEAD, rule_names

    with pytest.raises(SystemExit):
        main(["solve", "--help"])
    text = " ".join(capsys.readouterr().out.split())  # argparse wraps the help
    assert all(name in text for name in [*rule_names(), LOOKAHEAD, "random"])


@pytest.mark.parametrize(
    ("solver", "expected"),
    [("ppo@nope", "has an unknown suffix @nope"), ("ppo@raw@guard", "takes one suffix at most")],
)
def test_a_policy_solver_with_a_bad_suffix_says_what_is_wrong_with_it(capsys, solver, expected):
    assert main(["solve", "paper-2agv", "--solver", solver]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"agv-rl: error: solver: {expected}") and f"(got '{solver}')" in err
    assert err.count("\n") == 1  # one line


def test_unknown_instance_and_bad_options_exit_2(capsys):
    assert main(["solve", "no-such-instance"]) == 2
    assert "neither a bundled name" in capsys.readouterr().err
    assert main(["solve", "paper-2agv", "--solver", "gurobi"]) == 2
    assert "unknown solver" in capsys.readouterr().err
    with pytest.raises(SystemExit) as stopped:
        main(["solve", "paper-2agv", "--time-limit", "-3"])
    assert stopped.value.code == 2
    with pytest.raises(SystemExit) as stopped:
        main(["solve", "paper-2agv", "--workers", "zero"])
    assert stopped.value.code == 2
    assert capsys.readouterr().err.splitlines()[-1] == (
        "agv-rl solve: error: --workers: must be a whole number >= 1 (got 'zero')"
    )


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
