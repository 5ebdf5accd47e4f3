"""What one request to the service solves: the loaded policy, the warm start, the solver's options.

:mod:`agv_rl.service` parses bodies and runs the app; this module decides, for a parsed
instance and a request's query options, which solver runs with which options and which warm
start (see the design notes there). Every refusal is an :class:`HttpError` naming the field.
"""

from __future__ import annotations

import hashlib
import inspect
import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.result import Result

if TYPE_CHECKING:
    from agv_rl.service import Settings


class HttpError(Exception):
    """An answer other than 200, with the field it concerns."""

    def __init__(self, status: int, message: str, field: str | None = None) -> None:
        super().__init__(message)
        self.status = status
        self.message = message
        self.field = field


# ----- the policy ----------------------------------------------------------------------------
@dataclass(frozen=True)
class ServedPolicy:
    """The PPO bundle the service loaded, and what ``/health`` says about it."""

    spec: str  # the proposer name that reaches it: ppo (the shipped one) or ppo:PATH
    name: str
    path: str
    format: str
    training_steps: int
    max_agvs: int
    sha256: str
    learned_guard: bool = False  # the bundle carries a learned guard: ppo@learnedguard works
    raw_actor: bool = False  # the bundle carries a raw actor: what ppo@raw runs (agv_rl/policies/ppo.py)

    def reads(self, spec: str) -> bool:
        """Whether the proposer ``spec`` reads this bundle: ``ppo``, ``ppo-alone`` or ``ppo-race``
        (with its path when it was loaded from one), any suffix."""
        from agv_rl.proposers import bundle_source, split_suffix

        named = bundle_source(split_suffix(spec)[0])
        loaded = bundle_source(self.spec)
        return named is not None and loaded is not None and named[0] == loaded[0]

    def describe(self) -> dict[str, Any]:
        from agv_rl.policies.rule_prior import RULE_PRIOR_STRENGTH

        return {
            "name": self.name,
            "file": Path(self.path).name,
            "format": self.format,
            "training_steps": self.training_steps,
            "max_agvs": self.max_agvs,
            "sha256": self.sha256,
            "learned_guard": self.learned_guard,
            "raw_actor": self.raw_actor,
            # guarded ppo proposals add Smith's rule to the network's choices (ppo-alone: none)
            "rule_prior": {"rule": "weighted_shortest", "strength": RULE_PRIOR_STRENGTH},
        }


def load_policy(choice: str | Path | None) -> ServedPolicy | None:
    """``"bundled"``, a bundle path, or ``None``/``"none"``; loaded now, once (see module text).

    Raises the loader's own errors (missing file, incompatible bundle, ``rl`` extra missing).
    """
    if choice is None or str(choice) == "none":
        return None
    from agv_rl.proposers import resolve

    spec = "ppo" if str(choice) == "bundled" else f"ppo:{choice}"
    policy, max_agvs = resolve(spec)  # agv_rl.proposers caches the loaded bundle by path
    metadata = policy.metadata
    config = metadata.get("config") or {}
    return ServedPolicy(
        spec=spec,
        name=str(config.get("name") or Path(policy.path).stem),
        path=policy.path,
        format=str(metadata.get("format")),
        training_steps=int(metadata.get("training_steps", 0)),
        max_agvs=max_agvs,
        sha256=hashlib.sha256(Path(policy.path).read_bytes()).hexdigest(),
        learned_guard=getattr(policy, "learned_guard", None) is not None,
        raw_actor=getattr(policy, "raw_actor", None) is not None,
    )


NO_WARM_START = "none"


@dataclass(frozen=True)
class WarmStart:
    """The warm start of one request: the proposer name it resolves to and how it is used."""

    spec: str | None  # None: solve cold
    mode: str
    requested: bool  # named by the request (refused where it does not apply) or a default


def warm_start_of(
    text: str | None, mode: str | None, policy: ServedPolicy | None, modes: tuple[str, ...]
) -> WarmStart:
    """``warm_start`` and ``mode`` of a /schedule request; defaults: the loaded policy, hint."""
    from agv_rl.warmstart import MODES

    modes = modes or MODES
    if mode is not None and mode not in modes:
        raise HttpError(422, f"mode: must be one of {', '.join(modes)} (got {mode!r})", "mode")
    chosen_mode = mode or modes[0]
    if text is None:
        return WarmStart(None if policy is None else policy.spec, chosen_mode, False)
    if text == NO_WARM_START:
        return WarmStart(None, chosen_mode, True)
    return WarmStart(_proposer(text, policy), chosen_mode, True)


def _proposer(text: str, policy: ServedPolicy | None, field: str = "warm_start") -> str:
    """A requested proposer: ``ppo`` (the loaded policy), ``ppo-alone`` (its network without the
    rule prior), ``ppo-race`` (its search raced against Smith's rule's) or ``rule:NAME``, with a
    guard suffix; ``field``: the query option that named it, which every refusal names."""
    from agv_rl.proposers import ALONE, RACE, ProposerSpec, resolve, split_suffix

    choices = (
        "ppo, ppo-alone, ppo-race, rule:NAME or none (all take @guard, @rankguard, @lookguard, @raw, "
        "@autoguard, @fullguard, @selfguard or @bestguard; ppo and ppo-alone also @learnedguard)"
    )
    try:
        ProposerSpec.parse(text)
    except InputError as error:  # an unknown rule says so; anything else lists the choices
        problem = error.problem if text.startswith("rule:") else f"must be {choices}"
        raise HttpError(422, f"{field}: {problem} (got {text!r})", field) from None
    base = split_suffix(text)[0]
    # a client must not make the server open files by name
    if base.startswith(("ppo:", f"{ALONE}:", f"{RACE}:")):
        raise HttpError(
            422,
            f"{field}: a bundle path is not taken over HTTP; ppo is the policy the service "
            "loaded (agv-rl serve --policy)",
            field,
        )
    if base in ("ppo", ALONE, RACE):
        if policy is None:
            raise HttpError(
                422,
                f"{field}: no policy is loaded (start the service with --policy bundled or a bundle path)",
                field,
            )
        # the loaded bundle, read as asked: with the rule prior (ppo), without it (ppo-alone), or
        # with it and raced against Smith's rule's search (ppo-race)
        spec = base + policy.spec.removeprefix("ppo")
        return spec + text.removeprefix(base)
    try:
        resolve(text)  # an unknown rule is refused now, by name
    except InputError as error:
        raise HttpError(422, f"{field}: {error.problem} (got {text!r})", field) from None
    return text


# ----- the policy (or random choices) as the solver -------------------------------------------
# the query options a policy rollout takes; the rest are CP-SAT's (or a warm start's)
ROLLOUT_OPTIONS = frozenset({"solver", "time_limit", "seed", "samples"})
SAMPLED = (
    "solver ppo, ppo-alone, ppo-race (with any guard suffix), rule:random and rule:weighted_shortest_sampled "
    "(with any guard)"
)


def rollout_solver(solver: str, policy: ServedPolicy | None, samples_given: bool) -> str | None:
    """The proposer whose own rollout answers for ``solver``, or None for a solver proper:
    ``ppo``/``ppo-alone`` with any suffix (the loaded policy, as ``agv-rl solve --solver ppo``
    rolls out the shipped one), and ``rule:random`` or ``rule:weighted_shortest_sampled`` (any
    guard) when ``samples`` asks for the best of several draws (without it a rule is the
    registered solver it always was)."""
    from agv_rl.policies.rules import is_sampled_rule

    if names_policy(solver):
        return _proposer(solver, policy, "solver")
    if samples_given and is_sampled_rule(solver):
        return _proposer(solver, policy, "solver")
    return None


def names_policy(solver: str) -> bool:
    """Whether ``solver`` names a policy (``ppo``, ``ppo-alone``, ``ppo:PATH``, any suffix)."""
    from agv_rl.proposers import bundle_source

    return bundle_source(solver.partition("@")[0]) is not None


def _rolled_out(instance: Instance, spec: str, options: SolveOptions, policy: ServedPolicy | None) -> Result:
    """The proposer's best of ``samples`` rollouts within the request's time limit, validated; the
    policy's name and hash in ``info`` when the loaded policy made it."""
    from agv_rl.proposers import rollout_result

    result = rollout_result(
        instance, spec, seed=options.seed or 0, samples=options.samples or 1, time_budget=options.time_limit
    ).checked()
    if policy is not None and policy.reads(spec):
        result = result.with_info(policy=policy.name, policy_sha256=policy.sha256)
    return result


@dataclass(frozen=True)
class SolveOptions:
    """The query options of /schedule and /reschedule, checked against the caps."""

    solver: str = "cpsat"
    time_limit: float | None = None
    workers: int | None = None
    formulation: str | None = None
    seed: int | None = None
    elastic_windows: bool = False  # re-plans: windows grow as far as the repaired old plan needs
    warm_start: str | None = None
    mode: str | None = None
    samples: int | None = None  # a policy (or rule:random) solver: the best of this many rollouts
    given: frozenset[str] = frozenset()  # the options the request named (the rest are defaults)

    def checked(self, settings: Settings) -> SolveOptions:
        limit = settings.default_time_limit if self.time_limit is None else self.time_limit
        if not (math.isfinite(limit) and limit > 0):
            raise HttpError(
                422, f"time_limit: must be a positive number of seconds (got {limit})", "time_limit"
            )
        if limit > settings.max_time_limit:
            raise HttpError(
                422, f"time_limit: {limit} s exceeds the limit of {settings.max_time_limit} s", "time_limit"
            )
        workers = settings.solver_workers if self.workers is None else self.workers
        if not 1 <= workers <= settings.max_solver_workers:
            raise HttpError(
                422,
                f"workers: must lie between 1 and {settings.max_solver_workers} (got {workers})",
                "workers",
            )
        if self.samples is not None and not 1 <= self.samples <= settings.max_samples:
            raise HttpError(
                422, f"samples: must lie between 1 and {settings.max_samples} (got {self.samples})", "samples"
            )
        return replace(self, time_limit=limit, workers=workers)

    def solver_options(self) -> dict[str, Any]:
        """The options a solver may get: named ones, and the service's defaults."""
        values = {
            "time_limit": self.time_limit,
            "workers": self.workers,
            "formulation": self.formulation,
            "seed": self.seed,
        }
        return {key: value for key, value in values.items() if value is not None}

    def taken_by(self, solver: str, options: dict[str, Any]) -> dict[str, Any]:
        """``options`` less those ``solver`` does not take; a named one of those is a 422."""
        parameters = _parameters(solver)
        for key in options:
            if key not in parameters and key in self.given:
                raise HttpError(422, f"{key}: is not an option of solver {solver}", key)
        return {key: value for key, value in options.items() if key in parameters}

    def scheduler(self, policy: ServedPolicy | None = None) -> Any:
        """The Scheduler of a re-plan: ``warm_start`` and ``mode`` as /schedule's (default: the
        loaded policy, hint). The policy orders the future behind the frozen past, and the better
        of its plan and the repaired previous one warm-starts CP-SAT; ``none`` solves cold."""
        from agv_rl.scheduler import WARM_STARTS, Scheduler

        if "samples" in self.given:
            raise HttpError(422, f"samples: applies to /schedule with {SAMPLED} only", "samples")
        if names_policy(self.solver):
            raise HttpError(
                422,
                f"solver: a re-plan is solved by a solver ({self.solver} is a policy); "
                "warm_start=ppo lets the policy propose its orders",
                "solver",
            )
        modes = tuple(mode for mode in WARM_STARTS if mode is not None)
        warm = warm_start_of(self.warm_start, self.mode, policy, modes)
        cold = warm.requested and warm.spec is None  # warm_start=none: not even the repaired plan
        extra = {k: v for k, v in (("formulation", self.formulation), ("seed", self.seed)) if v is not None}
        return Scheduler(
            policy=warm.spec,
            solver=self.solver,
            time_limit=self.time_limit,
            workers=self.workers,
            warm_start=None if cold else warm.mode,
            elastic_windows=self.elastic_windows,
            **extra,
        )


def replanned(result: Result, policy: ServedPolicy | None) -> Result:
    """A re-plan's answer, its warm start's info naming the loaded policy when that proposed."""
    warm = result.info.get("warm_start")
    if policy is None or not warm or not str(warm.get("source", "")).startswith(policy.spec):
        return result
    return result.with_info(warm_start={**warm, "policy": policy.name, "policy_sha256": policy.sha256})


def _parameters(solver: str) -> set[str]:
    """The keyword options the named solver's function takes (an unknown solver is a 422)."""
    from agv_rl.solvers import resolve_solver

    try:
        function, _ = resolve_solver(solver)
    except InputError as error:
        raise HttpError(422, str(error), error.field) from None
    except ImportError as error:
        raise HttpError(422, f"solver: its backend cannot be loaded ({error})", "solver") from None
    parameters = inspect.signature(function).parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in parameters.values()):
        return {"time_limit", "workers", "formulation", "seed", "warm_start"}
    return set(parameters)


# ----- one /schedule solve ---------------------------------------------------------------------
def plan(instance: Instance, options: SolveOptions, policy: ServedPolicy | None) -> Callable[[], Result]:
    """The work of one /schedule request, checked now (422s before the request queues)."""
    from agv_rl.warmstart import MODES

    spec = rollout_solver(options.solver, policy, "samples" in options.given)
    if spec is not None:
        others = sorted(options.given - ROLLOUT_OPTIONS)  # a rollout has no workers, mode, warm start
        if others:
            raise HttpError(422, f"{others[0]}: is not an option of solver {options.solver}", others[0])
        return lambda: _rolled_out(instance, spec, options, policy)
    if "samples" in options.given:
        raise HttpError(422, f"samples: applies to {SAMPLED} only (got solver {options.solver})", "samples")
    warm = warm_start_of(options.warm_start, options.mode, policy, MODES)
    values = options.solver_options()
    if options.solver == "cpsat":
        values = options.taken_by("cpsat", values)
        if warm.spec is None:
            return lambda: _solve(instance, "cpsat", values)
        return lambda: _solve_warm(instance, warm, values, policy)
    if "mode" in options.given:
        raise HttpError(422, f"mode: applies to solver cpsat only, not {options.solver}", "mode")
    if warm.requested and warm.spec is not None:  # a solver with its own warm start (annealers)
        values["warm_start"] = warm.spec
    return lambda: _solve(instance, options.solver, options.taken_by(options.solver, values))


def _solve(instance: Instance, solver: str, values: dict[str, Any]) -> Result:
    from agv_rl.solvers import solve

    return solve(instance, solver, **values)


def _solve_warm(
    instance: Instance, warm: WarmStart, values: dict[str, Any], policy: ServedPolicy | None
) -> Result:
    """CP-SAT warm-started by the proposer, all within the request's time limit (as the CLI).

    A default warm start that cannot propose for this instance (a policy made for fewer AGVs)
    gives way to a cold solve and says why; a requested one is the request's error.
    """
    from agv_rl.proposers import proposal_budget, propose
    from agv_rl.warmstart import solve_warm

    seed = int(values.get("seed", 0))
    budget = proposal_budget(float(values["time_limit"]))
    try:
        proposal = propose(
            str(warm.spec), instance, seed=seed, fallback=warm.mode == "lns", time_budget=budget
        )
    except InputError as error:
        if warm.requested:
            raise InputError("warm_start", warm.spec, error.problem) from None
        cold = _solve(instance, "cpsat", values)
        return cold.with_info(warm_start={"source": warm.spec, "skipped": str(error)})
    limit = float(values.pop("time_limit"))
    result = solve_warm(
        instance, proposal, mode=warm.mode, time_limit=max(0.05, limit - proposal.seconds), **values
    ).checked()
    if policy is not None and str(warm.spec).startswith(policy.spec):
        details = {**result.info["warm_start"], "policy": policy.name, "policy_sha256": policy.sha256}
        result = result.with_info(warm_start=details)
    return result
