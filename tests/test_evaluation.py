"""The evaluation's table and yardsticks: exact decimals, whole rows, figures matched by content."""

import json

import pytest

from agv_rl.catalog import load_instance
from agv_rl.errors import InputError
from agv_rl.evaluation import Method, Record, best_known, evaluate, exact, markdown_table
from agv_rl.instance import Instance


def record(instance: str, method: str, history, *, repeat: int = 0, published=None) -> Record:
    return Record(
        instance=instance,
        method=method,
        repeat=repeat,
        status="feasible",
        objective=history[-1][1],
        bound=None,
        wall_s=5.0,
        history=history,
        published=published,
        time_limit=5.0,
    )


def cells(line: str) -> list[str]:
    assert line.startswith("| ") and line.endswith(" |"), line
    return [cell.strip() for cell in line[2:-2].split(" | ")]


def test_table_cells_keep_every_decimal_of_the_objective():
    records = [
        record("paper-15agv", "cold", [(0.2, 11.225), (0.9, 10.975)], published=10.975),
        record("paper-21agv", "cold", [(0.3, 17.725), (2.0, 17.625)], published=17.625),
        record("paper-21agv", "ppo+hint", [(0.3, 17.725)], published=17.625),
    ]
    table = markdown_table(records)
    rows = {
        tuple(cells(line)[:2]): cells(line) for line in table.splitlines()[2:] if line.startswith("| paper")
    }
    assert rows[("paper-15agv", "cold")][2:7] == ["-", "11.225", "10.975", "10.975", "10.975"]
    assert rows[("paper-21agv", "ppo+hint")][6] == "17.725"
    assert rows[("paper-21agv", "best known (CPLEX, published)")][6] == "17.625"
    assert rows[("paper-15agv", "best known (CPLEX, published)")][6] == "10.975"


def test_every_table_row_has_as_many_cells_as_the_header():
    records = [
        record("paper-4agv", method, [(0.01, 8.2)], repeat=r, published=8.2)
        for method in ("cold", "ppo+hint")
        for r in range(2)
    ]
    lines = markdown_table(records).splitlines()
    width = len(cells(lines[0]))
    assert lines[1] == "|" + "---|" * width
    body = [line for line in lines[2:] if line.startswith("|")]
    assert body and all(len(cells(line)) == width for line in body)


def test_exact_drops_float_noise_only():
    assert exact(17.625) == "17.625" and exact(10.975) == "10.975" and exact(4.0) == "4"
    assert exact((17.55 + 17.625) / 2) == "17.5875"
    assert exact(0.1 + 0.2) == "0.3" and exact(123456.789) == "123456.789" and exact(None) == "-"


def edited_paper_21agv() -> Instance:
    data = load_instance("paper-21agv").to_dict()
    data["agvs"][3]["release"] += 1  # same name, another problem
    return Instance.from_dict(data)


def test_evaluation_judges_an_edited_paper_instance_by_its_own_runs():
    edited = edited_paper_21agv()
    records = evaluate([edited], ["rule:fcfs"], time_limit=1, workers=1)
    assert records[0].instance == "paper-21agv" and records[0].published is None
    assert best_known(records, "paper-21agv") == records[0].objective != 17.625
    assert "best known (this run)" in markdown_table(records)
    original = evaluate([load_instance("paper-21agv")], ["rule:fcfs"], time_limit=1, workers=1)
    assert original[0].published == 17.625 and best_known(original, "paper-21agv") == 17.625
    assert json.loads(json.dumps(original[0].__dict__, default=str))["published"] == 17.625


def test_two_different_instances_under_one_name_are_refused():
    with pytest.raises(InputError, match="two different instances have this name"):
        evaluate([load_instance("paper-21agv"), edited_paper_21agv()], ["rule:fcfs"], time_limit=1)


def test_an_unknown_rule_in_a_method_is_refused_before_any_run():
    with pytest.raises(InputError, match=r"^methods: unknown rule; choose from .*\(got 'rule:nope\+hint'\)$"):
        Method.parse("rule:nope+hint")
    with pytest.raises(InputError, match=r"^methods: unknown rule"):
        Method.parse("qubo-sa+rule:nope")


def test_an_instance_named_twice_runs_once():
    from agv_rl.cli.evaluate import instance_list

    names = [instance.name for instance in instance_list("paper-4agv,paper,paper-21agv")]
    assert names == [
        "paper-4agv",
        "paper-2agv",
        "paper-6agv",
        "paper-7agv",
        "paper-12agv",
        "paper-15agv",
        "paper-21agv",
    ]
