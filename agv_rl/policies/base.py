"""The policy protocol, shared by dispatching rules and learned policies, and rollouts.

A policy is anything with Stable-Baselines3's ``predict``: it reads an observation of
:class:`agv_rl.encoding.Encoder` (and the action mask) and returns an action index and a
recurrent state. A trained ``MaskablePPO`` model satisfies it as it is, and so do the rules
in :mod:`agv_rl.policies.rules`. :func:`rollout` runs any of them on an instance without a
Gymnasium environment, through the same dispatch process and encoding the environment uses.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import DEFAULT_MAX_AGVS, Encoder, action_index
from agv_rl.instance import AgvId, Instance
from agv_rl.schedule import Schedule


class Policy(Protocol):
    def predict(
        self,
        observation: Mapping[str, np.ndarray],
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[Any, Any]:
        """The action index (or a batch of them) for ``observation``, and the next state."""
        ...


@dataclass(frozen=True)
class Rollout:
    """What a policy decided on an instance, and the timetable that follows."""

    instance: Instance
    schedule: Schedule  # earliest timetable of the orders; windows reported, not enforced
    actions: tuple[int, ...]  # the action index of every decision, in order
    window_excess: float  # see DispatchProcess.window_excess
    seconds: float

    @property
    def zone_orders(self) -> dict[str, list[AgvId]]:
        return self.schedule.zone_orders

    @property
    def objective(self) -> float:
        return self.schedule.objective

    @property
    def decisions(self) -> int:
        return len(self.actions)


def rollout(policy: Policy, instance: Instance, *, max_agvs: int | None = None) -> Rollout:
    """Let ``policy`` make every decision of ``instance``, deterministically.

    ``max_agvs`` must match what a learned policy was trained with; it defaults to
    ``max(64, number of AGVs)``, which suits the rules (they read candidates, not padding).
    """
    encoder = Encoder(max_agvs or max(DEFAULT_MAX_AGVS, len(instance.agvs)))
    encoder.check_fits(instance)
    start = time.perf_counter()
    process = DispatchProcess(instance)
    actions: list[int] = []
    state = None
    while not process.done:
        observation = encoder.encode(process)
        mask = observation["action_mask"].astype(bool)
        action, state = policy.predict(observation, state=state, deterministic=True, action_masks=mask)
        index = action_index(action)
        encoder.apply(process, index)
        actions.append(index)
    schedule = process.schedule()
    return Rollout(
        instance=instance,
        schedule=schedule,
        actions=tuple(actions),
        window_excess=process.window_excess,
        seconds=time.perf_counter() - start,
    )
