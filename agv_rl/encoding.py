"""Fixed-shape observations of the dispatch process, its action mask and action indices.

One encoding serves every instance from 1 to ``max_agvs`` AGVs, so one policy can be trained on
many sizes. Counts (AGVs, candidates, queue lengths) are divided by ``count_scale``, which is
``max_agvs`` unless told otherwise: a policy trained with 64 rows reads a 500-AGV instance
through an encoder of 500 rows and the count scale 64 it was trained with, so every feature
means what it meant in training (the network is the same for any number of rows). An
observation is a dict of arrays:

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

from agv_rl.dispatch import Candidate, Decision, DispatchProcess, IllegalAction
from agv_rl.errors import InputError
from agv_rl.instance import Instance

DEFAULT_MAX_AGVS = 64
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
    def for_instance(cls, instance: Instance, trained_agvs: int) -> Encoder:
        """Rows for every AGV of ``instance`` (at least ``trained_agvs``), counts scaled as in
        training: how a policy trained with ``trained_agvs`` rows reads any instance."""
        return cls(max(trained_agvs, len(instance.agvs)), scale_agvs=trained_agvs)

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
        plan = process.plan
        scale = plan.time_scale
        at_zone = process.remaining_at(decision.zone) if decision else frozenset()
        candidates = {c.index for c in decision.candidates} if decision else set()
        waitable = set(decision.waitable) if decision else set()
        values = []
        for agv in plan.agvs:
            i = agv.index
            position = process.position[i]
            length = len(agv.route)
            done = position == length
            bound = process.finish_bound(i)
            values.append(
                (
                    1.0,
                    float(done),
                    position / length,
                    (length - position) / ROUTE_SCALE,
                    0.0 if done else agv.remaining[position] / scale,
                    0.0 if done else (process.arrival[i] - now) / scale,
                    (bound - now) / scale,
                    (bound - agv.finish_low) / scale,
                    (agv.finish_low + agv.window - bound) / scale,
                    agv.weight / plan.max_weight,
                    agv.cost / plan.max_cost,
                    float(i in at_zone),
                    float(i in candidates),
                    float(i in waitable),
                    0.0 if done else (process.remaining_count(agv.route[position]) - 1) / self.count_scale,
                    float(process.holds_track(i)),
                    process.overrun(i),
                )
            )
        rows = np.zeros((self.max_agvs, len(AGV_FEATURES)), dtype=np.float64)
        rows[: len(values)] = values
        return _clipped(rows)

    def _candidate_rows(self, process: DispatchProcess, decision: Decision | None, now: int) -> np.ndarray:
        rows = np.zeros((self.max_agvs, len(CANDIDATE_FEATURES)), dtype=np.float64)
        if decision is None:
            return _clipped(rows)
        plan = process.plan
        scale = plan.time_scale
        for rank, candidate in enumerate(decision.candidates):
            agv = plan.agvs[candidate.index]
            position = candidate.position
            rows[rank] = (
                1.0,
                (candidate.arrival - now) / scale,
                (candidate.enter - now) / scale,
                (candidate.leave - now) / scale,
                (agv.release - now) / scale,
                agv.weight / plan.max_weight,
                agv.cost / plan.max_cost,
                (agv.enter_low[position] + agv.window - candidate.enter) / scale,
                agv.remaining[position] / scale,
                (len(agv.route) - position) / ROUTE_SCALE,
                _delay_to_others(process, decision, candidate) / (plan.max_cost * scale),
                float(bool(candidate.claims)),
                process.followers(candidate.index) / self.count_scale,
            )
        return _clipped(rows)

    def _globals(
        self, process: DispatchProcess, decision: Decision | None, now: int, initial: float
    ) -> np.ndarray:
        plan = process.plan
        first_release = min(agv.release for agv in plan.agvs)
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


def _delay_to_others(process: DispatchProcess, decision: Decision, chosen: Candidate) -> float:
    agvs = process.plan.agvs
    return sum(
        agvs[other.index].cost * max(0, chosen.leave - other.enter)
        for other in decision.candidates
        if other.index != chosen.index
    )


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
