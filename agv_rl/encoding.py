"""Fixed-shape observations of the dispatch process, its action mask and action indices.

One encoding serves every instance from 1 to ``max_agvs`` AGVs, so one policy can be trained on
many sizes. Counts (AGVs, candidates, queue lengths) are divided by ``count_scale``, which is
``max_agvs`` unless told otherwise: a policy trained with 64 rows reads a 500-AGV instance
through an encoder of 500 rows (the network is the same for any number of rows), and its counts
divided by 500, so that they stay within the range they had in training
(:meth:`Encoder.for_instance`). An observation is a dict of arrays:

* ``agvs`` (max_agvs, len(AGV_FEATURES)): one row per AGV in instance order, zero rows as
  padding: where it is on its route, its earliest times, slack to its window, weight,
  remaining path and the contention it meets.
* ``candidates`` (max_agvs, len(CANDIDATE_FEATURES)): one row per candidate of the current
  decision, in the order of the action indices (earliest arrival first): what letting it pass
  now would mean.
* ``globals`` (len(GLOBAL_FEATURES),): the decision and the episode as a whole.
* ``action_mask`` (max_agvs + 1,): 1 where an action is legal.

Action ``r < max_agvs`` lets the r-th candidate pass the contested zone next; action
``max_agvs`` (WAIT) keeps the zone free for an AGV still on its way.

Times are relative to the decision's moment and divided by the instance's time scale (its
window ``d_max`` or its longest undisturbed route, whichever is longer), so they read alike on
small and large instances. Every value is clipped to ``[-FEATURE_LIMIT, FEATURE_LIMIT]``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces

from agv_rl.dispatch import Decision, DispatchPlan, DispatchProcess, IllegalAction
from agv_rl.errors import InputError
from agv_rl.instance import Instance

DEFAULT_MAX_AGVS = 64
# the largest fleet served by default (the environment's rows, the service's cap): issue 11
MAX_FLEET_AGVS = 500
FEATURE_LIMIT = 1000.0
ROUTE_SCALE = 10.0  # zones; routes of the paper have 2 to 5

AGV_FEATURES = (
    "present",  # 1 for a real AGV, 0 for padding
    "done",  # has left its last zone
    "progress",  # share of its route passed
    "remaining_zones",  # zones still to pass / ROUTE_SCALE
    "remaining_time",  # undisturbed time from its next zone to the end
    "arrival",  # when it can be at its next zone
    "finish_bound",  # lower bound of its finish, behind everything dispatched
    "delay",  # finish bound minus its undisturbed finish
    "slack",  # end of its finish window minus its finish bound
    "weight",  # weight / largest weight of the instance
    "cost",  # objective coefficient weight / window, / the largest one
    "at_zone",  # has yet to pass the contested zone
    "candidate",  # is a candidate of this decision
    "waitable",  # the zone could be kept free for it
    "contention",  # other AGVs yet to pass its next zone / max_agvs
    "on_track",  # is on a single track
    "overrun",  # largest time past a window so far, in windows
)
CANDIDATE_FEATURES = (
    "present",  # 1 for a real candidate
    "arrival",  # when it can be at the zone (first come, first served)
    "enter",  # earliest enter if it goes now
    "leave",  # earliest leave if it goes now
    "release",  # its release time
    "weight",  # weight / largest weight
    "cost",  # weight / window, / the largest one
    "slack",  # end of its enter window at the zone minus its enter if it goes now
    "remaining_time",  # undisturbed time from entering the zone to the end of its route
    "remaining_zones",  # zones from this one to the end / ROUTE_SCALE
    "delay_to_others",  # cost-weighted wait it imposes on the other candidates
    "claims_track",  # going now claims a single-track corridor
    "followers",  # AGVs queued behind it on its lane / max_agvs
)
GLOBAL_FEATURES = (
    "agvs",  # AGVs in the instance / max_agvs
    "progress",  # share of all passages dispatched
    "candidates",  # candidates / max_agvs
    "can_wait",  # waiting is legal
    "waitable",  # AGVs worth waiting for / max_agvs
    "zone_load",  # AGVs yet to pass the contested zone / max_agvs
    "time",  # the decision's moment since the first release
    "bound_growth",  # lower bound / its value before any decision - 1
    "window_excess",  # window excess so far / AGVs
)


@dataclass(frozen=True)
class Encoder:
    """Builds observations of ``max_agvs`` rows and maps action indices to choices."""

    max_agvs: int = DEFAULT_MAX_AGVS
    scale_agvs: int | None = None  # what counts are divided by; None: max_agvs

    def __post_init__(self) -> None:
        for name in ("max_agvs", "scale_agvs"):
            value = getattr(self, name)
            if value is None and name == "scale_agvs":
                continue
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise InputError(name, value, "must be a whole number >= 1")

    @classmethod
    def for_instance(cls, instance: Instance, trained_agvs: int, *, counts: str = "rows") -> Encoder:
        """How a policy trained with ``trained_agvs`` rows reads any instance: a row for every
        AGV (at least ``trained_agvs``), counts divided by the rows (``counts="trained"``: by
        ``trained_agvs``, for a model fitted to inputs read that way).

        Why the rows, not the training's ``trained_agvs``: counts divided by 64 run far past
        anything training showed on 500 AGVs (a zone's queue alone can pass 64). Divided by the
        fleet, the shipped policy's guarded proposals came out 2.5% better at 500 AGVs and 0.4%
        at 200 (held-out seeds, README "Any fleet size"); up to ``trained_agvs`` AGVs nothing
        changes."""
        if counts not in ("rows", "trained"):
            raise InputError("counts", counts, "must be 'rows' or 'trained'")
        rows = max(trained_agvs, len(instance.agvs))
        return cls(rows, scale_agvs=trained_agvs if counts == "trained" else None)

    @property
    def count_scale(self) -> int:
        return self.max_agvs if self.scale_agvs is None else self.scale_agvs

    @property
    def wait_action(self) -> int:
        return self.max_agvs

    @property
    def actions(self) -> int:
        return self.max_agvs + 1

    def observation_space(self) -> spaces.Dict:
        """The Gymnasium space of :meth:`encode`'s observations (shared by env and policies)."""

        def box(*shape: int) -> spaces.Box:
            return spaces.Box(-FEATURE_LIMIT, FEATURE_LIMIT, shape=shape, dtype=np.float32)

        return spaces.Dict(
            {
                "agvs": box(self.max_agvs, len(AGV_FEATURES)),
                "candidates": box(self.max_agvs, len(CANDIDATE_FEATURES)),
                "globals": box(len(GLOBAL_FEATURES)),
                "action_mask": spaces.MultiBinary(self.actions),
            }
        )

    def check_fits(self, instance: Instance) -> None:
        if len(instance.agvs) > self.max_agvs:
            raise InputError(
                "instance",
                instance.name,
                f"has {len(instance.agvs)} AGVs, more than max_agvs={self.max_agvs}",
            )

    # ----- actions -------------------------------------------------------------------------
    def mask(self, process: DispatchProcess) -> np.ndarray:
        """1 for each legal action of the current decision (all 0 once the process is done)."""
        mask = np.zeros(self.actions, dtype=np.int8)
        decision = process.decision
        if decision is not None:
            mask[: len(decision.candidates)] = 1
            mask[self.wait_action] = int(decision.can_wait)
        return mask

    def apply(self, process: DispatchProcess, action: Any) -> None:
        """Carry out action index ``action``; raises :class:`IllegalAction` if masked out."""
        index = action_index(action)
        if index == self.wait_action:
            process.wait()
        elif 0 <= index < self.max_agvs:
            process.dispatch(index)
        else:
            raise IllegalAction(f"action {index} is outside 0..{self.wait_action}")

    # ----- observations --------------------------------------------------------------------
    def encode(self, process: DispatchProcess) -> dict[str, np.ndarray]:
        decision = process.decision
        now = decision.time if decision is not None else _last_leave(process)
        initial = process.plan.initial_bound
        return {
            "agvs": self._agv_rows(process, decision, now),
            "candidates": self._candidate_rows(process, decision, now),
            "globals": self._globals(process, decision, now, initial),
            "action_mask": self.mask(process),
        }

    def _agv_rows(self, process: DispatchProcess, decision: Decision | None, now: int) -> np.ndarray:
        """One row per AGV, computed column by column over all AGVs at once (the same float
        operations, in the same order, as a row-by-row loop: tests/test_encoding.py checks)."""
        plan = process.plan
        static = _static(plan)
        scale = plan.time_scale
        count = static.count
        position = np.fromiter(process.position, dtype=np.int64, count=count)
        done = position == static.length
        rows_of = np.arange(count)
        bound = np.fromiter(process.finish_bounds, dtype=np.float64, count=count)
        arrival = np.fromiter(process.arrival, dtype=np.int64, count=count)
        indicators = np.zeros((3, count), dtype=np.float64)
        if decision is not None:
            at_zone = process.remaining_at_view(decision.zone)
            if at_zone:
                indicators[0, np.fromiter(at_zone, dtype=np.int64, count=len(at_zone))] = 1.0
            indicators[1, [c.index for c in decision.candidates]] = 1.0
            if decision.waitable:
                indicators[2, list(decision.waitable)] = 1.0
        zone_load = np.array([process.remaining_count(zone) for zone in static.zones] + [0], dtype=np.int64)
        next_zone = static.zone_code[rows_of, position]  # -1 (the padding entry) once done
        columns = (
            np.ones(count),
            done.astype(np.float64),
            position / static.length,
            (static.length - position) / ROUTE_SCALE,
            static.remaining[rows_of, position] / scale,  # 0 once done
            np.where(done, 0.0, (arrival - now) / scale),
            (bound - now) / scale,
            (bound - static.finish_low) / scale,
            (static.finish_end - bound) / scale,
            static.weight,
            static.cost,
            indicators[0],
            indicators[1],
            indicators[2],
            np.where(done, 0.0, (zone_load[next_zone] - 1) / self.count_scale),
            static.on_track[rows_of, position],
            np.fromiter(process.overruns, dtype=np.float64, count=count),
        )
        rows = np.zeros((self.max_agvs, len(AGV_FEATURES)), dtype=np.float64)
        rows[:count] = np.stack(columns, axis=1)
        return _clipped(rows)

    def _candidate_rows(self, process: DispatchProcess, decision: Decision | None, now: int) -> np.ndarray:
        rows = np.zeros((self.max_agvs, len(CANDIDATE_FEATURES)), dtype=np.float64)
        if decision is None:
            return _clipped(rows)
        plan = process.plan
        static = _static(plan)
        scale = plan.time_scale
        candidates = decision.candidates
        found = len(candidates)
        index = np.array([c.index for c in candidates], dtype=np.int64)
        position = np.array([c.position for c in candidates], dtype=np.int64)
        arrival = np.array([c.arrival for c in candidates], dtype=np.int64)
        enter = np.array([c.enter for c in candidates], dtype=np.int64)
        leave = np.array([c.leave for c in candidates], dtype=np.int64)
        rows[:found] = np.stack(
            (
                np.ones(found),
                (arrival - now) / scale,
                (enter - now) / scale,
                (leave - now) / scale,
                (static.release[index] - now) / scale,
                static.weight[index],
                static.cost[index],
                (static.enter_end[index, position] - enter) / scale,
                static.remaining[index, position] / scale,
                (static.length[index] - position) / ROUTE_SCALE,
                _delays_to_others(static.raw_cost[index], enter, leave) / (plan.max_cost * scale),
                np.array([float(bool(c.claims)) for c in candidates]),
                np.array([process.followers(c.index) for c in candidates]) / self.count_scale,
            ),
            axis=1,
        )
        return _clipped(rows)

    def _globals(
        self, process: DispatchProcess, decision: Decision | None, now: int, initial: float
    ) -> np.ndarray:
        plan = process.plan
        first_release = _static(plan).first_release
        values = np.array(
            (
                len(plan.agvs) / self.count_scale,
                process.passed / plan.total_passages,
                len(decision.candidates) / self.count_scale if decision else 0.0,
                float(decision.can_wait) if decision else 0.0,
                len(decision.waitable) / self.count_scale if decision else 0.0,
                process.remaining_count(decision.zone) / self.count_scale if decision else 0.0,
                (now - first_release) / plan.time_scale,
                process.lower_bound() / initial - 1.0 if initial > 0 else 0.0,
                process.window_excess / len(plan.agvs),
            ),
            dtype=np.float64,
        )
        return _clipped(values)


def _delays_to_others(cost: np.ndarray, enter: np.ndarray, leave: np.ndarray) -> np.ndarray:
    """For each candidate, the cost-weighted wait going first imposes on the other candidates:
    sum over the others o of cost[o] * max(0, leave - enter[o]), added in candidate order
    (a cumulative sum, so the rounding is a plain loop's; the own term is an exact 0)."""
    terms = cost[None, :] * np.maximum(0, leave[:, None] - enter[None, :])
    np.fill_diagonal(terms, 0.0)
    return np.cumsum(terms, axis=1)[:, -1]


@dataclass(frozen=True)
class _Static:
    """What the encoding reads of a plan that never changes, as arrays (index: AGV, position)."""

    count: int
    zones: tuple[str, ...]
    length: np.ndarray
    remaining: np.ndarray  # undisturbed time from each position to the end; 0 past the end
    zone_code: np.ndarray  # zone of each position as an index into zones; -1 past the end
    on_track: np.ndarray  # 1.0 where an AGV at that next position is on a single track
    enter_end: np.ndarray  # end of the enter window at each position
    finish_low: np.ndarray
    finish_end: np.ndarray  # finish_low + window
    release: np.ndarray
    first_release: int
    weight: np.ndarray  # weight / largest weight
    cost: np.ndarray  # cost / largest cost
    raw_cost: np.ndarray


_STATICS: dict[int, tuple[DispatchPlan, _Static]] = {}  # id(plan) -> (plan, arrays); a few kept


def _static(plan: DispatchPlan) -> _Static:
    kept = _STATICS.get(id(plan))
    if kept is not None and kept[0] is plan:
        return kept[1]
    agvs = plan.agvs
    width = max(len(agv.route) for agv in agvs) + 1
    zones = tuple(plan.instance.zones)
    code = {zone: k for k, zone in enumerate(zones)}
    remaining = np.zeros((len(agvs), width), dtype=np.int64)
    zone_code = np.full((len(agvs), width), -1, dtype=np.int64)
    on_track = np.zeros((len(agvs), width), dtype=np.float64)
    enter_end = np.zeros((len(agvs), width), dtype=np.int64)
    for agv in agvs:
        length = len(agv.route)
        remaining[agv.index, :length] = agv.remaining
        zone_code[agv.index, :length] = [code[zone] for zone in agv.route]
        enter_end[agv.index, :length] = [low + agv.window for low in agv.enter_low]
        for position in range(1, length):
            on_track[agv.index, position] = float(agv.releases[position] is not None)
    static = _Static(
        count=len(agvs),
        zones=zones,
        length=np.array([len(agv.route) for agv in agvs], dtype=np.int64),
        remaining=remaining,
        zone_code=zone_code,
        on_track=on_track,
        enter_end=enter_end,
        finish_low=np.array([agv.finish_low for agv in agvs], dtype=np.int64),
        finish_end=np.array([agv.finish_low + agv.window for agv in agvs], dtype=np.int64),
        release=np.array([agv.release for agv in agvs], dtype=np.int64),
        first_release=min(agv.release for agv in agvs),
        weight=np.array([agv.weight / plan.max_weight for agv in agvs], dtype=np.float64),
        cost=np.array([agv.cost / plan.max_cost for agv in agvs], dtype=np.float64),
        raw_cost=np.array([agv.cost for agv in agvs], dtype=np.float64),
    )
    if len(_STATICS) >= 8:
        _STATICS.clear()
    _STATICS[id(plan)] = (plan, static)
    return static


def _last_leave(process: DispatchProcess) -> int:
    return max(leaves[-1] for leaves in process.leave if leaves)


def _clipped(values: np.ndarray) -> np.ndarray:
    return np.clip(values, -FEATURE_LIMIT, FEATURE_LIMIT).astype(np.float32)


def action_index(action: Any) -> int:
    """An int from an int, a numpy integer or a one-element array (as policies return)."""
    array = np.asarray(action)
    if array.size != 1 or not np.issubdtype(array.dtype, np.integer):
        raise IllegalAction(f"an action must be one integer, got {action!r}")
    return int(array.reshape(-1)[0])
