"""The paper's formulation, exactly as MODEL.md states it: big-M rows, both order directions
``y(j,j',s)`` and ``y(j',j,s)``, and separate single-track variables ``z``.

Its sizes reproduce the paper's Table 2 (``reference.json``'s ``ilp`` rows). Variable labels say
what they are: ``enter[3,s2]``, ``leave[3,s2]``, ``before[3,5,s2]`` (3 passes s2 before 5) and
``track_first[3,5,s5,s6]`` (3, going s5->s6, enters that single track before 5 comes the other way).
"""

from __future__ import annotations

from itertools import permutations

from agv_rl.formulations.linear import LinearModel
from agv_rl.instance import Agv, AgvId, Instance
from agv_rl.schedule import Schedule


def enter_var(agv: AgvId, zone: str) -> str:
    return f"enter[{agv},{zone}]"


def leave_var(agv: AgvId, zone: str) -> str:
    return f"leave[{agv},{zone}]"


def before_var(first: AgvId, second: AgvId, zone: str) -> str:
    return f"before[{first},{second},{zone}]"


def track_var(first: AgvId, second: AgvId, from_zone: str, to_zone: str) -> str:
    return f"track_first[{first},{second},{from_zone},{to_zone}]"


class PaperFormulation:
    """Builds the paper's model into a :class:`LinearModel`, one method per family."""

    def __init__(self, instance: Instance) -> None:
        self.instance = instance
        self.big_m = instance.big_m
        self.model = LinearModel()

    def build(self) -> LinearModel:
        self._time_variables()
        self._order_variables()
        self._track_variables()
        self._zone_time()
        self._passing_time()
        self._order_pairs()
        self._zone_exclusivity()
        self._headway()
        self._no_overtaking()
        self._single_track()
        self._objective()
        return self.model

    # ----- variables -------------------------------------------------------------------
    def _time_variables(self) -> None:
        for agv in self.instance.agvs:
            for zone in agv.route:
                self.model.add_variable(
                    enter_var(agv.id, zone), "int", *self.instance.enter_bounds(agv, zone)
                )
                self.model.add_variable(
                    leave_var(agv.id, zone), "int", *self.instance.leave_bounds(agv, zone)
                )

    def _order_variables(self) -> None:
        for zone, ids in self.instance.agvs_at.items():
            for first, second in permutations(ids, 2):
                self.model.add_variable(before_var(first, second, zone), "bin", 0, 1)

    def _track_variables(self) -> None:
        for forward, backward, from_zone, to_zone in self.instance.opposite_single_track_pairs():
            self.model.add_variable(track_var(forward.id, backward.id, from_zone, to_zone), "bin", 0, 1)
            self.model.add_variable(track_var(backward.id, forward.id, to_zone, from_zone), "bin", 0, 1)

    # ----- constraint families ---------------------------------------------------------
    def _zone_time(self) -> None:
        for agv in self.instance.agvs:
            for zone in agv.route:
                self.model.add_constraint(
                    f"zone_time[{agv.id},{zone}]",
                    "zone_time",
                    {leave_var(agv.id, zone): 1, enter_var(agv.id, zone): -1},
                    ">=",
                    self.instance.zone_time,
                )

    def _passing_time(self) -> None:
        for agv in self.instance.agvs:
            for from_zone, to_zone in agv.legs:
                self.model.add_constraint(
                    f"passing[{agv.id},{from_zone},{to_zone}]",
                    "passing",
                    {enter_var(agv.id, to_zone): 1, leave_var(agv.id, from_zone): -1},
                    ">=",
                    self.instance.lane(from_zone, to_zone).length,
                )

    def _order_pairs(self) -> None:
        for zone, ids in self.instance.agvs_at.items():
            for i, first in enumerate(ids):
                for second in ids[i + 1 :]:
                    self.model.add_constraint(
                        f"order_pair[{first},{second},{zone}]",
                        "order_pair",
                        {before_var(first, second, zone): 1, before_var(second, first, zone): 1},
                        "==",
                        1,
                    )

    def _zone_exclusivity(self) -> None:
        # t_in(j',s) + M*y(j',j,s) >= t_out(j,s): unless j' goes first, it waits for j to leave
        for zone, ids in self.instance.agvs_at.items():
            for first, second in permutations(ids, 2):
                self.model.add_constraint(
                    f"exclusive[{first},{second},{zone}]",
                    "zone_exclusivity",
                    {
                        enter_var(second, zone): 1,
                        before_var(second, first, zone): self.big_m,
                        leave_var(first, zone): -1,
                    },
                    ">=",
                    0,
                )

    def _same_direction_ordered(self) -> list[tuple[Agv, Agv, str, str]]:
        pairs = []
        for one, other, from_zone, to_zone in self.instance.same_direction_pairs():
            pairs.append((one, other, from_zone, to_zone))
            pairs.append((other, one, from_zone, to_zone))
        return pairs

    def _headway(self) -> None:
        for first, second, from_zone, to_zone in self._same_direction_ordered():
            self.model.add_constraint(
                f"headway[{first.id},{second.id},{from_zone},{to_zone}]",
                "headway",
                {
                    leave_var(second.id, from_zone): 1,
                    before_var(second.id, first.id, from_zone): self.big_m,
                    leave_var(first.id, from_zone): -1,
                },
                ">=",
                self.instance.lane(from_zone, to_zone).headway,
            )

    def _no_overtaking(self) -> None:
        for first, second, from_zone, to_zone in self._same_direction_ordered():
            self.model.add_constraint(
                f"no_overtaking[{first.id},{second.id},{from_zone},{to_zone}]",
                "no_overtaking",
                {
                    before_var(first.id, second.id, from_zone): 1,
                    before_var(first.id, second.id, to_zone): -1,
                },
                "==",
                0,
            )

    def _single_track(self) -> None:
        for forward, backward, from_zone, to_zone in self.instance.opposite_single_track_pairs():
            a, b = forward.id, backward.id
            a_first = track_var(a, b, from_zone, to_zone)
            b_first = track_var(b, a, to_zone, from_zone)
            self.model.add_constraint(
                f"track_pair[{a},{b},{from_zone},{to_zone}]",
                "single_track",
                {a_first: 1, b_first: 1},
                "==",
                1,
            )
            # z(j,j',s,s') = y(j,j',s) = y(j,j',s'): the track order is the order at both ends
            for flag, first, second in ((a_first, a, b), (b_first, b, a)):
                for zone in (from_zone, to_zone):
                    self.model.add_constraint(
                        f"track_order[{first},{second},{zone}]",
                        "single_track",
                        {flag: 1, before_var(first, second, zone): -1},
                        "==",
                        0,
                    )
            # t_in(j,s') <= t_out(j',s') + M*z(j',j,s',s): the later one waits for the track
            self.model.add_constraint(
                f"track_wait[{a},{b},{from_zone},{to_zone}]",
                "single_track",
                {leave_var(b, to_zone): 1, enter_var(a, to_zone): -1, b_first: self.big_m},
                ">=",
                0,
            )
            self.model.add_constraint(
                f"track_wait[{b},{a},{to_zone},{from_zone}]",
                "single_track",
                {leave_var(a, from_zone): 1, enter_var(b, from_zone): -1, a_first: self.big_m},
                ">=",
                0,
            )

    def _objective(self) -> None:
        for agv in self.instance.agvs:
            last = leave_var(agv.id, agv.route[-1])
            self.model.objective[last] = agv.weight / self.instance.window(agv)


def build_paper_model(instance: Instance) -> LinearModel:
    return PaperFormulation(instance).build()


def paper_values(instance: Instance, schedule: Schedule) -> dict[str, int]:
    """Every variable of the paper model, set from a timetable (its times and zone orders)."""
    values: dict[str, int] = {}
    for agv in instance.agvs:
        for zone in agv.route:
            values[enter_var(agv.id, zone)] = schedule.enter[(agv.id, zone)]
            values[leave_var(agv.id, zone)] = schedule.leave[(agv.id, zone)]
    rank = {zone: {a: i for i, a in enumerate(order)} for zone, order in schedule.zone_orders.items()}
    for zone, ids in instance.agvs_at.items():
        for first, second in permutations(ids, 2):
            values[before_var(first, second, zone)] = int(rank[zone][first] < rank[zone][second])
    for forward, backward, from_zone, to_zone in instance.opposite_single_track_pairs():
        forward_first = values[before_var(forward.id, backward.id, from_zone)]
        values[track_var(forward.id, backward.id, from_zone, to_zone)] = forward_first
        values[track_var(backward.id, forward.id, to_zone, from_zone)] = 1 - forward_first
    return values
