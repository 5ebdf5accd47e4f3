"""Sub-models: they start from a feasible point (the hint, identical freed AGVs relabelled), and
the builder's short cuts leave the model as it was."""

from __future__ import annotations

import itertools
import random

from ortools.sat.python import cp_model

from agv_rl.errors import OrdersInfeasible
from agv_rl.generators import generate
from agv_rl.policies.rules import solve_with_rule
from agv_rl.solvers.submodel import InstanceIndex, _Builder, build_submodel, hint_incumbent, solve_submodel
from agv_rl.timetable import earliest_timetable


def _identical_pairs_swapped(instance, schedule):  # type: ignore[no-untyped-def]
    """``schedule``'s zone orders with identical AGVs swapped wherever the windows allow it:
    an incumbent that passes them out of release order (LNS incumbents do)."""
    orders = {zone: list(order) for zone, order in schedule.zone_orders.items()}
    groups: dict[tuple, list] = {}
    for agv in instance.agvs:
        groups.setdefault((agv.route, agv.weight, instance.window(agv)), []).append(agv)
    swapped = []
    for members in groups.values():
        members.sort(key=lambda agv: agv.release)
        for first, second in itertools.pairwise(members):
            trial = {
                z: [second.id if a == first.id else first.id if a == second.id else a for a in o]
                for z, o in orders.items()
            }
            try:
                candidate = earliest_timetable(instance, trial)
            except OrdersInfeasible:
                continue
            if not candidate.violations():
                orders = trial
                swapped.append((first.id, second.id))
    assert swapped
    return earliest_timetable(instance, orders), swapped


def _start_is_feasible(sub) -> bool:  # type: ignore[no-untyped-def]
    """Whether the sub-model admits its start (times and literal hints) as a solution."""
    for key, variable in sub.enter.items():
        sub.model.add(variable == sub.start[key][0])
    for key, variable in sub.leave.items():
        sub.model.add(variable == sub.start[key][1])
    for literal, value in sub.literal_hints:
        sub.model.add(literal == int(value))
    solver = cp_model.CpSolver()
    solver.parameters.num_workers = 1
    solver.parameters.max_time_in_seconds = 10
    return solver.solve(sub.model) in (cp_model.OPTIMAL, cp_model.FEASIBLE)


def test_the_start_of_every_sub_model_is_feasible_where_the_plain_incumbent_is_not():
    """An FCFS incumbent passes identical AGVs out of release order here; the release-order
    fixing among freed AGVs cut it off (relabel=False), the relabelled start never is, and
    the sub-model's solution is then never worse than the incumbent."""
    instance = generate("factory", 60, 1, window_slack=1)
    incumbent, swapped = _identical_pairs_swapped(instance, solve_with_rule(instance, "fcfs").schedule)
    index = InstanceIndex.of(instance)
    rng = random.Random(5)
    ids = [agv.id for agv in instance.agvs]
    cut_off = 0
    for _ in range(5):
        freed = list(dict.fromkeys([*rng.choice(swapped), *rng.sample(ids, 18)]))
        for band in (None, 30):
            assert _start_is_feasible(build_submodel(index, incumbent, freed, band=band))
            cut_off += not _start_is_feasible(
                build_submodel(index, incumbent, freed, band=band, relabel=False)
            )
            solution = solve_submodel(
                build_submodel(index, incumbent, freed, band=band), incumbent, time_limit=5
            )
            assert solution.schedule is not None and solution.schedule.violations() == []
            assert solution.schedule.objective <= incumbent.objective + 1e-9
    assert cut_off > 0  # the case this guards against does occur on this instance


class _PlainBuilder(_Builder):
    """The builder without its short cuts: every key's literal through the union-find, and
    both sides of every order derived by ``ge`` (what the model was built from before)."""

    def first(self, a, b, zone):  # type: ignore[no-untyped-def]
        literal = self._literal[self._find((min(a, b), max(a, b), zone))]
        if a < b:
            return literal
        return (not literal) if isinstance(literal, bool) else ~literal

    def _zone_exclusivity(self, keys):  # type: ignore[no-untyped-def]
        for a, b, zone in keys:
            self._either(
                self.first(a, b, zone),
                self.ge((b, zone, False), (a, zone, True)),
                self.ge((a, zone, False), (b, zone, True)),
            )


def test_the_short_cuts_of_building_give_the_very_same_model():
    """Skipping implied forced orders and looking literals up directly change nothing in the
    CP-SAT model (same variables, constraints and hints, in the same order)."""
    instance = generate("line", 60, 2, window_slack=1)
    incumbent = solve_with_rule(instance, "fcfs").schedule
    index = InstanceIndex.of(instance)
    rng = random.Random(7)
    ids = [agv.id for agv in instance.agvs]
    for band in (None, 30):
        for _ in range(3):
            freed = rng.sample(ids, 15)
            fast = _Builder(index, incumbent, freed, band, None).build()
            plain = _PlainBuilder(index, incumbent, freed, band, None).build()
            hint_incumbent(fast, incumbent)
            hint_incumbent(plain, incumbent)
            assert fast.stats.forced_keys > 0 and fast.stats.literals > 0
            assert str(fast.model.proto) == str(plain.model.proto)
