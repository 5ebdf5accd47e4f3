"""Errors raised for bad user input.

Every error that can reach a user names the offending field and value in one line, so the
CLI can print ``str(error)`` and exit 2, and the HTTP service can answer 422 with it.
"""

from __future__ import annotations

from typing import Any


class AgvRlError(Exception):
    """Base class of all errors agv-rl raises on purpose."""


class InputError(AgvRlError, ValueError):
    """Invalid user input: ``field`` is a JSON-path-like location, ``value`` what was found."""

    def __init__(self, field: str, value: Any, problem: str) -> None:
        self.field = field
        self.value = value
        self.problem = problem
        super().__init__(f"{field}: {problem} (got {_short(value)})")


class InstanceError(InputError):
    """An ``agv-instance/1`` document that does not describe a valid instance."""


class ScheduleError(InputError):
    """An ``agv-schedule/1`` document that cannot be read against its instance."""


class OrdersInfeasible(AgvRlError):
    """Zone orders that admit no timetable (a cycle, or a time window that cannot be met)."""


class MissingDependency(AgvRlError, ImportError):
    """An optional backend whose package is not installed; the message says what to install."""

    def __init__(self, package: str, extra: str) -> None:
        super().__init__(f"this feature needs the '{package}' package: pip install 'agv-rl[{extra}]'")


def _short(value: Any, limit: int = 60) -> str:
    text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."
