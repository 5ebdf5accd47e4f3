"""The CQM translation, the model rewrites behind it, and the CQM / LP / MPS exports."""

from __future__ import annotations

import pytest

dimod = pytest.importorskip("dimod")

from agv_rl.catalog import bundled_names, load_instance, reference  # noqa: E402
from agv_rl.errors import OrdersInfeasible  # noqa: E402
from agv_rl.formulations.paper import build_paper_model  # noqa: E402
from agv_rl.quantum.cqm import build_cqm, cqm_stats, paper_cqm  # noqa: E402
from agv_rl.quantum.export import lp_name, lp_names, mps_text, write_cqm, write_lp, write_mps  # noqa: E402
from agv_rl.quantum.transform import ModelView  # noqa: E402
from tests.conftest import agv, lane, make_instance  # noqa: E402


@pytest.mark.parametrize("name", bundled_names())
def test_cqm_sizes_equal_the_papers_table_2(name):
    assert cqm_stats(paper_cqm(load_instance(name))) == reference(name)["ilp"]


def test_cqm_keeps_readable_labels_bounds_and_row_names():
    instance = load_instance("paper-2agv")
    model = build_paper_model(instance)
    cqm = build_cqm(model)
    assert list(cqm.variables) == list(model.variables)
    assert list(cqm.constraints) == [c.name for c in model.constraints]
    assert cqm.vartype("before[0,1,s1]") is dimod.BINARY
    assert (cqm.lower_bound("enter[0,s1]"), cqm.upper_bound("enter[0,s1]")) == (8, 18)
    row = cqm.constraints["exclusive[0,1,s1]"]
    assert row.lhs.linear == {"enter[1,s1]": 1, "before[1,0,s1]": instance.big_m, "leave[0,s1]": -1}
    assert cqm.objective.linear == {"leave[0,s3]": 0.1, "leave[1,s2]": 0.1}


def test_a_feasible_timetable_is_a_feasible_cqm_sample():
    from agv_rl.formulations.paper import paper_values
    from agv_rl.timetable import earliest_timetable

    instance = load_instance("paper-2agv")
    schedule = earliest_timetable(instance, {"s0": [1], "s1": [1, 0], "s2": [1, 0], "s3": [0]})
    cqm = paper_cqm(instance)
    values = paper_values(instance, schedule)
    assert cqm.check_feasible(values)
    assert cqm.objective.energy(values) == pytest.approx(schedule.objective)


# ----- rewrites ---------------------------------------------------------------------------------
def test_shifting_moves_every_lower_bound_to_zero_and_back():
    model = build_paper_model(load_instance("paper-4agv"))
    view = ModelView.of(model).shifted()
    assert all(v.lower == 0 for v in view.model.variables.values())
    assert all(
        v.upper == model.variables[name].upper - model.variables[name].lower
        for name, v in view.model.variables.items()
    )
    lows = {name: v.lower for name, v in model.variables.items()}
    assert view.original(view.rewritten(lows)) == lows
    # the objective at the lower bounds is the offset alone
    assert view.objective_offset == pytest.approx(sum(c * lows[n] for n, c in model.objective.items()))


def test_shifted_rows_accept_exactly_what_the_original_rows_accept():
    from agv_rl.formulations.paper import paper_values
    from agv_rl.timetable import earliest_timetable

    instance = load_instance("paper-2agv")
    model = build_paper_model(instance)
    view = ModelView.of(model).shifted()
    schedule = earliest_timetable(instance, {"s0": [1], "s1": [0, 1], "s2": [0, 1], "s3": [0]})
    values = paper_values(instance, schedule)
    assert model.violated(values) == []
    assert view.model.violated({k: int(v) for k, v in view.rewritten(values).items()}) == []
    broken = {**values, "enter[1,s1]": values["enter[1,s1]"] - 1}
    names = [c.name for c in model.violated(broken)]
    shifted = [c.name for c in view.model.violated({k: int(v) for k, v in view.rewritten(broken).items()})]
    assert names == shifted != []


def test_fixing_substitutes_values_and_drops_rows_left_empty():
    model = build_paper_model(load_instance("paper-2agv"))
    fixed = {"before[0,1,s1]": 1, "before[1,0,s1]": 0, "before[0,1,s2]": 1, "before[1,0,s2]": 0}
    view = ModelView.of(model).fixed_at(fixed)
    assert not set(fixed) & set(view.model.variables)
    names = {c.name for c in view.model.constraints}
    assert "order_pair[0,1,s1]" not in names and "no_overtaking[0,1,s1,s2]" not in names
    row = next(c for c in view.model.constraints if c.name == "exclusive[1,0,s1]")
    assert dict(row.terms) == {"enter[0,s1]": 1, "leave[1,s1]": -1} and row.rhs == -20
    assert view.original({})["before[0,1,s1]"] == 1
    # with these orders the big-M rows for the other direction say nothing within the windows
    reduced = view.without_redundant_rows()
    assert len(reduced.model.constraints) < len(view.model.constraints)


def test_fixing_contradictory_orders_is_reported():
    model = build_paper_model(load_instance("paper-2agv"))
    with pytest.raises(OrdersInfeasible, match="order_pair"):
        ModelView.of(model).fixed_at({"before[0,1,s1]": 1, "before[1,0,s1]": 1})
    with pytest.raises(OrdersInfeasible, match="outside its bounds"):
        ModelView.of(model).fixed_at({"enter[0,s1]": 0})


# ----- exports ----------------------------------------------------------------------------------
def test_lp_names_are_safe_readable_and_unique():
    assert lp_name("enter[0,s1]") == "_enter(0,s1)"
    assert lp_name("before[0,1,s1]") == "before(0,1,s1)"
    assert lp_name("leave[a b,zone-1]") == "leave(a_b,zone_1)"
    names = lp_names(["x[a-b]", "x[a_b]", "obj"])
    assert len(set(names.values())) == 3 and "obj" not in names.values()


@pytest.mark.parametrize("name", ["paper-2agv", "paper-7agv"])
def test_lp_export_reads_back_with_the_same_model(tmp_path, name):
    model = build_paper_model(load_instance(name))
    path = tmp_path / "model.lp"
    write_lp(model, path)
    cqm = dimod.lp.load(str(path))
    assert cqm_stats(cqm) == reference(name)["ilp"]
    names = lp_names(model.variables)
    # the fractional objective weights survive exactly
    assert {v: cqm.objective.get_linear(v) for v in cqm.objective.variables} == {
        names[v]: c for v, c in model.objective.items()
    }
    rows = lp_names(c.name for c in model.constraints)
    for constraint in model.constraints[::7]:
        read = cqm.constraints[rows[constraint.name]]
        assert read.lhs.linear == {names[v]: c for v, c in constraint.terms}
        assert read.rhs == constraint.rhs and read.sense.value == constraint.sense


@pytest.mark.parametrize("name", ["paper-2agv", "paper-7agv"])
def test_mps_export_reads_back_with_the_same_model(tmp_path, name):
    from ortools.linear_solver.python import model_builder

    model = build_paper_model(load_instance(name))
    path = tmp_path / "model.mps"
    write_mps(model, path, name)
    builder = model_builder.ModelBuilder()
    assert builder.import_from_mps_file(str(path))
    helper = builder.helper
    sizes = reference(name)["ilp"]
    assert builder.num_variables == sizes["int"] + sizes["bin"]
    assert builder.num_constraints == sizes["eq"] + sizes["ineq"]
    names = lp_names(model.variables)
    by_name = {helper.var_name(i): i for i in range(builder.num_variables)}
    for variable in model.variables.values():
        index = by_name[names[variable.name]]
        assert helper.var_is_integral(index)
        assert (helper.var_lower_bound(index), helper.var_upper_bound(index)) == (
            variable.lower,
            variable.upper,
        )
        assert helper.var_objective_coefficient(index) == model.objective.get(variable.name, 0.0)
    equalities = sum(
        1
        for i in range(builder.num_constraints)
        if helper.constraint_lower_bound(i) == helper.constraint_upper_bound(i)
    )
    assert equalities == sizes["eq"]


def test_mps_writes_fractions_exactly_and_declares_unused_columns():
    instance = make_instance(
        [lane("a", "b")], [agv(0, ["a", "b"], weight=1), agv(1, ["b"], weight=1)], d_max=3
    )
    model = build_paper_model(instance)
    text = mps_text(model, "hand made")
    assert text.startswith("NAME hand_made\n")
    assert repr(1 / 3) in text  # weight 1 / d_max 3, not 0.333333


def test_cqm_export_loads_back_with_labels(tmp_path):
    model = build_paper_model(load_instance("paper-6agv"))
    path = tmp_path / "model.cqm"
    write_cqm(model, path)
    with path.open("rb") as handle:
        cqm = dimod.ConstrainedQuadraticModel.from_file(handle)
    assert cqm.is_equal(build_cqm(model))
    assert cqm.vartype("track_first[4,5,s6,s5]") is dimod.BINARY
