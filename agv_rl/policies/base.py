"""The policy protocol, shared by dispatching rules and learned policies, and rollouts.

A policy is anything with Stable-Baselines3's ``predict``: it reads an observation of
:class:`agv_rl.encoding.Encoder` (and the action mask) and returns an action index and a
recurrent state. A trained ``MaskablePPO`` model satisfies it as it is, and so do the rules
in :mod:`agv_rl.policies.rules`. :func:`rollout` runs any of them on an instance without a
Gymnasium environment, through the same dispatch process and encoding the environment uses.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import DEFAULT_MAX_AGVS, Encoder
from agv_rl.instance import AgvId, Instance, OrderPair
from agv_rl.policies.guard import FIRST_COME, FirstComeGuard
from agv_rl.result import Result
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
    # each order pair a decision settled, with the probability the policy gave that choice
    # (1 for policies without probabilities, such as the rules)
    chosen: Mapping[OrderPair, float] = field(default_factory=dict)
    guarded: bool = False  # rolled out under the first-come guard (agv_rl.policies.guard)
    overruled: int = 0  # the policy's choices the guard replaced by FCFS's
    # the decisions the policy made before its time ran out (``stop_at``), the rest finished
    # first come, first served; None when it made every decision
    cut_after: int | None = None

    @classmethod
    def finished(
        cls,
        process: DispatchProcess,
        actions: list[int],
        chosen: dict[OrderPair, float],
        started: float,
        overruled: int | None,
        cut_after: int | None = None,
    ) -> Rollout:
        """The rollout that drove ``process`` to its end, started at ``perf_counter()`` ``started``;
        ``overruled``: the choices its guard replaced, or None when it ran unguarded; ``cut_after``:
        see the field."""
        return cls(
            instance=process.instance,
            schedule=process.schedule(),
            actions=tuple(actions),
            window_excess=process.window_excess,
            seconds=time.perf_counter() - started,
            chosen=chosen,
            guarded=overruled is not None,
            overruled=overruled or 0,
            cut_after=cut_after,
        )

    @property
    def zone_orders(self) -> dict[str, list[AgvId]]:
        return self.schedule.zone_orders

    @property
    def objective(self) -> float:
        return self.schedule.objective

    @property
    def decisions(self) -> int:
        return len(self.actions)

    @property
    def score(self) -> tuple[float, float]:
        """For picking the best of several rollouts: inside the windows first, then objective."""
        return (self.window_excess, self.schedule.objective)


def rollout(
    policy: Policy,
    instance: Instance,
    *,
    max_agvs: int | None = None,
    rng: np.random.Generator | None = None,
    guard: bool = False,
    runner_ups: int = 0,
    stop_at: float | None = None,
    look_ahead: bool = False,
) -> Rollout:
    """Let ``policy`` make every decision of ``instance`` (or every one until ``stop_at``).

    Greedy by default; with ``rng``, a policy that offers ``probabilities(observation, mask)``
    (a PPO bundle) samples its actions instead. ``max_agvs`` is what a learned policy was
    trained with: the observation then has a row for every AGV (at least ``max_agvs``) and its
    counts are divided by the rows (:meth:`Encoder.for_instance`), so a bundle trained on up to
    64 AGVs serves 500. Without it the rows are ``max(64, number of AGVs)``,
    which suits the rules (they read candidates, not padding). With ``guard``, every choice
    passes the first-come guard (:mod:`agv_rl.policies.guard`), so the rollout is never worse
    than first come, first served. With ``runner_ups`` as well, a choice the guard overrules is
    followed by the policy's next ``runner_ups`` preferences (:func:`ranked_choices`), the first
    that stands carried out (the ranked guard, ``@rankguard``), FCFS's choice if none does. With
    ``look_ahead`` as well, the one-step look-ahead chooses instead of FCFS there, and wherever the
    policy would take FCFS's choice (``@lookguard``, :class:`agv_rl.policies.lookahead.LookaheadGuard`).

    ``stop_at`` (a ``time.perf_counter()`` value): once it has passed, the rest of the instance
    is finished first come, first served, so that a proposal fits the time a caller has for it.
    Under the guard that finish is the standing completion, so the guarantee holds: a cut
    guarded rollout is never worse than FCFS either. ``Rollout.cut_after`` says where it was cut.
    """
    encoder = rollout_encoder(policy, instance, max_agvs)
    start = time.perf_counter()
    # a policy with choose(process) (the rules) reads the candidates directly: no observation is
    # built and no finish bounds are kept, which is most of the cost on large fleets
    process = DispatchProcess(instance, bounds=getattr(policy, "choose", None) is None)
    vetting = guard_for(process, encoder, look_ahead) if guard else None
    actions: list[int] = []
    chosen: dict[OrderPair, float] = {}
    cut_after = None
    while not process.done:
        if out_of_time(stop_at):
            cut_after = len(actions)
            process.finish_first_come()
            break
        decision = process.decision
        action, probabilities = decide(policy, process, encoder, vetting, rng=rng, runner_ups=runner_ups)
        record_choice(chosen, decision, action, probabilities)
        encoder.apply(process, action)
        actions.append(action)
    overruled = None if vetting is None else vetting.overruled
    return Rollout.finished(process, actions, chosen, start, overruled, cut_after)


def decide(
    policy: Policy,
    process: DispatchProcess,
    encoder: Encoder,
    vetting: FirstComeGuard | None,
    *,
    rng: np.random.Generator | None = None,
    runner_ups: int = 0,
) -> tuple[int, np.ndarray | None]:
    """One decision of a rollout of ``process``: the policy's choice (sampled with ``rng``) as
    ``vetting``, a guard of this process, lets it stand (its next ``runner_ups`` preferences tried
    first, see :func:`rollout`), and the policy's probabilities when it has them. The caller
    carries the action out."""
    action, probabilities, mask = own_choice(policy, process, encoder, rng)
    if vetting is not None:
        action = vetted(policy, process, vetting, action, probabilities, mask, runner_ups)
    return action, probabilities


def own_choice(
    policy: Policy, process: DispatchProcess, encoder: Encoder, rng: np.random.Generator | None = None
) -> tuple[int, np.ndarray | None, np.ndarray | None]:
    """The policy's own choice at ``process``'s decision (sampled with ``rng``), before any guard:
    the action, its probabilities (None for a policy without them) and the legal-action mask
    (None for a policy that reads the process, not an observation)."""
    direct = getattr(policy, "choose", None)
    if direct is not None:
        return direct(process), None, None
    observation = encoder.encode(process)
    mask = observation["action_mask"].astype(bool)
    action, probabilities = _choose(policy, observation, mask, rng)
    return action, probabilities, mask


def vetted(
    policy: Policy,
    process: DispatchProcess,
    vetting: FirstComeGuard,
    action: int,
    probabilities: np.ndarray | None,
    mask: np.ndarray | None,
    runner_ups: int,
) -> int:
    """What ``vetting`` carries out of the policy's ``action``: it, or the first of its next
    ``runner_ups`` preferences that stands, or the guard's fallback."""
    wanted = action != FIRST_COME and runner_ups > 0  # FCFS's own choice always stands
    ranked = ranked_choices(policy, process, mask, action, probabilities) if wanted else (action,)
    return vetting.vet_ranked(process, ranked, runner_ups)


def finish(
    policy: Policy,
    process: DispatchProcess,
    encoder: Encoder,
    *,
    guard: bool = False,
    runner_ups: int = 0,
    look_ahead: bool = False,
) -> list[int]:
    """Drive ``process`` (in place) to its end with the policy's greedy choices, from whatever
    state it is in, under a guard fresh at that state (``guard``, ``runner_ups``, ``look_ahead``:
    as :func:`rollout` takes them); returns the actions. What a look-ahead that finishes a copy of
    a process with the policy itself calls."""
    vetting = guard_for(process, encoder, look_ahead) if guard else None
    actions = []
    while not process.done:
        action, _ = decide(policy, process, encoder, vetting, runner_ups=runner_ups)
        encoder.apply(process, action)
        actions.append(action)
    return actions


def guard_for(process: DispatchProcess, encoder: Encoder, look_ahead: bool) -> FirstComeGuard:
    """The guard of one rollout (or episode) of ``process``: the first-come guard, or with
    ``look_ahead`` the look-ahead guard (``@lookguard``)."""
    if not look_ahead:
        return FirstComeGuard(process, encoder)
    from agv_rl.policies.lookahead import LookaheadGuard  # it builds on the guard of this floor

    return LookaheadGuard(process, encoder)


def rollout_encoder(policy: Policy, instance: Instance, max_agvs: int | None) -> Encoder:
    """How ``policy`` reads ``instance`` (see :func:`rollout`): a learned policy as
    :meth:`Encoder.for_instance` says, counts read as the policy asks (``policy.counts``, the
    rows unless it says otherwise); without ``max_agvs``, ``max(64, number of AGVs)`` rows."""
    if max_agvs:
        return Encoder.for_instance(instance, max_agvs, counts=getattr(policy, "counts", "rows"))
    return Encoder(max(DEFAULT_MAX_AGVS, len(instance.agvs)))


# a rollout's progress callback: called with the share of its work done so far, from 0 to 1
Progress = Callable[[float], None]


def out_of_time(stop_at: float | None) -> bool:
    """Whether ``stop_at`` (a ``time.perf_counter()`` value, None for never) has passed."""
    return stop_at is not None and time.perf_counter() >= stop_at


def most_probable(policy: Any, observation: Mapping[str, np.ndarray], action_masks: Any = None) -> int:
    """SB3's deterministic ``predict`` for a policy that offers ``probabilities(observation,
    mask)``: its most probable action under the observation's mask (or ``action_masks``)."""
    mask = observation["action_mask"] if action_masks is None else action_masks
    return int(np.argmax(policy.probabilities(observation, np.asarray(mask).astype(bool))))


class PredictsMostProbable:
    """SB3's ``predict`` for a policy that offers ``probabilities(observation, mask)``: its most
    probable action (:func:`most_probable`), whatever ``deterministic`` says (a sampled rollout
    draws from ``probabilities`` itself)."""

    def predict(
        self,
        observation: Any,
        state: Any = None,
        episode_start: Any = None,
        deterministic: bool = True,
        action_masks: np.ndarray | None = None,
    ) -> tuple[Any, Any]:
        return most_probable(self, observation, action_masks), state


def ranked_choices(
    policy: Policy,
    process: DispatchProcess,
    mask: np.ndarray | None,
    action: int,
    probabilities: np.ndarray | None,
) -> list[int]:
    """``action`` first, then the policy's other legal actions in its order of preference: by
    probability (a learned policy), by its own ``rank(process, mask)`` (the rules, random), none
    for a policy with neither (an SB3 model: ``action`` alone)."""
    if probabilities is not None:
        return ranked_by_probability(action, probabilities)
    rest = [a for a in policy.rank(process, mask) if a != action] if hasattr(policy, "rank") else []
    return [action, *rest]


def ranked_by_probability(action: int, probabilities: np.ndarray) -> list[int]:
    """``action`` first, then every other legal action (probability > 0), most probable first."""
    order = np.argsort(-probabilities, kind="stable")
    return [action, *(int(a) for a in order if probabilities[a] > 0 and a != action)]


def record_choice(
    chosen: dict[OrderPair, float], decision: Any, action: int, probabilities: np.ndarray | None
) -> None:
    """The order pairs a decision settled, with the probability the policy gave the choice."""
    if decision is None or action >= len(decision.candidates):
        return
    probability = 1.0 if probabilities is None else float(probabilities[action])
    first = decision.candidates[action].agv
    for other in decision.candidates:
        if other.agv != first:
            chosen[(first, other.agv, decision.zone)] = probability


def _choose(
    policy: Policy, observation: Mapping[str, np.ndarray], mask: np.ndarray, rng: np.random.Generator | None
) -> tuple[int, np.ndarray | None]:
    """The policy's action, and its probabilities over all actions when it has them."""
    probabilities = getattr(policy, "probabilities", None)
    if probabilities is None:  # a rule, or an SB3 model: its own deterministic predict
        action, _ = policy.predict(observation, deterministic=True, action_masks=mask)
        return int(np.asarray(action).reshape(-1)[0]), None
    probs = probabilities(observation, mask)
    action = int(np.argmax(probs)) if rng is None else int(rng.choice(len(probs), p=probs))
    return action, probs


def rollout_result(outcome: Rollout, solver: str, runtime: float) -> Result:
    """A rollout's own timetable as a Result: ``feasible``, or ``infeasible`` with no timetable
    and ``info["reason"]`` when it breaks a window (its orders are always conflict-free)."""
    info: dict[str, Any] = {"decisions": outcome.decisions}
    if outcome.cut_after is not None:  # out of time: the decisions after it were FCFS's
        info["cut_after"] = outcome.cut_after
    if outcome.guarded:
        info["guard"] = {"overruled": outcome.overruled}
    problems = outcome.schedule.violations()
    if problems:
        listed = "; ".join(str(p) for p in problems[:3])
        info.update(
            reason=f"{len(problems)} violations: {listed}",
            objective_ignoring_windows=outcome.objective,
            window_excess=outcome.window_excess,
        )
        return Result("infeasible", solver, runtime, info=info)
    return Result(
        "feasible",
        solver,
        runtime,
        objective=outcome.objective,
        schedule=outcome.schedule.with_status("feasible"),
        history=((runtime, outcome.objective),),
        info=info,
    )
