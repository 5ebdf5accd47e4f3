"""Disturbances a re-plan reacts to: a delay, an AGV added or removed, a route changed.

Each change is a small frozen dataclass; :func:`change_from_dict` reads the JSON form the HTTP
service accepts (``{"kind": "delay", "agv": 3, "zone": "s2", "earliest_enter": 30}``) and
raises :class:`InputError` naming the offending field.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

from agv_rl.errors import InputError
from agv_rl.instance import Agv, AgvId


@dataclass(frozen=True)
class Delay:
    """``agv`` cannot enter ``zone`` before ``earliest_enter``.

    The AGV is late, not the zone blocked: on the part of its route still ahead of it, it runs
    no sooner than an undisturbed run that reaches ``zone`` at ``earliest_enter``.
    """

    agv: AgvId
    zone: str
    earliest_enter: int

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "delay", "agv": self.agv, "zone": self.zone, "earliest_enter": self.earliest_enter}


@dataclass(frozen=True)
class AddAgv:
    """A new transport order: an AGV (an :class:`Agv` or its ``agv-instance/1`` dict)."""

    agv: Agv | Mapping[str, Any]

    def to_dict(self) -> dict[str, Any]:
        data = self.agv.to_dict() if isinstance(self.agv, Agv) else dict(self.agv)
        return {"kind": "add_agv", "agv": data}


@dataclass(frozen=True)
class RemoveAgv:
    """An AGV taken out of the plan (order cancelled, vehicle out of service)."""

    agv: AgvId

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "remove_agv", "agv": self.agv}


@dataclass(frozen=True)
class ChangeRoute:
    """``agv`` now follows ``route``; the zones it has already reached must stay its prefix."""

    agv: AgvId
    route: tuple[str, ...]

    def __post_init__(self) -> None:
        # accept any sequence of zone names, store a tuple so the change stays immutable
        object.__setattr__(self, "route", tuple(self.route))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "change_route", "agv": self.agv, "route": list(self.route)}


Change = Delay | AddAgv | RemoveAgv | ChangeRoute
KINDS = ("delay", "add_agv", "remove_agv", "change_route")


def change_from_dict(data: Any, where: str = "change") -> Change:
    """Read one change from its JSON form; raises :class:`InputError` naming the field."""
    if not isinstance(data, Mapping):
        raise InputError(where, data, "must be a JSON object")
    kind = data.get("kind")
    if kind == "delay":
        return Delay(
            agv=_agv_id(data.get("agv"), f"{where}.agv"),
            zone=_zone(data.get("zone"), f"{where}.zone"),
            earliest_enter=_time(data.get("earliest_enter"), f"{where}.earliest_enter"),
        )
    if kind == "add_agv":
        agv = data.get("agv")
        if not isinstance(agv, Mapping):
            raise InputError(f"{where}.agv", agv, "must be an AGV object (id, route, release, weight)")
        return AddAgv(agv=dict(agv))
    if kind == "remove_agv":
        return RemoveAgv(agv=_agv_id(data.get("agv"), f"{where}.agv"))
    if kind == "change_route":
        route = data.get("route")
        if not isinstance(route, list) or not route or not all(isinstance(z, str) for z in route):
            raise InputError(f"{where}.route", route, "must be a non-empty list of zone names")
        return ChangeRoute(agv=_agv_id(data.get("agv"), f"{where}.agv"), route=tuple(route))
    raise InputError(f"{where}.kind", kind, f"must be one of {', '.join(KINDS)}")


def _agv_id(value: Any, where: str) -> AgvId:
    if isinstance(value, bool) or not isinstance(value, int | str):
        raise InputError(where, value, "must be an AGV id (integer or string)")
    return value


def _zone(value: Any, where: str) -> str:
    if not isinstance(value, str) or not value:
        raise InputError(where, value, "must be a zone name")
    return value


def _time(value: Any, where: str) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float):
        raise InputError(where, value, "must be an integer time >= 0")
    if isinstance(value, float) and not (math.isfinite(value) and value.is_integer()):
        raise InputError(where, value, "must be an integer time >= 0")
    if value < 0:
        raise InputError(where, value, "must be an integer time >= 0")
    return int(value)
