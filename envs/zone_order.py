"""``agv_rl/ZoneOrder-v0``: decide zone orders, one contested passage at a time.

A thin adapter over :class:`agv_rl.dispatch.DispatchProcess` (dynamics, candidates, masks) and
:class:`agv_rl.encoding.Encoder` (observations, action indices). This module only adds the
Gymnasium plumbing and the reward.

Reward. After each step the process's lower bound on the objective (the weighted finish times
of all AGVs behind everything dispatched so far) has grown; the step's reward is minus that
growth, and the first step also pays the bound as it stood at reset. The rewards of an episode
therefore sum to minus the objective of the final timetable, ``info["objective"]``.

Windows. A poor order can push an AGV past its window ``d_max``; the timetable is still
conflict-free but infeasible. Each step also pays ``-window_penalty`` times the growth of the
window excess (per AGV, its largest time past a window, in units of that window; the same unit
as the objective). The two parts are reported apart, ``info["objective_reward"]`` and
``info["window_reward"]``; the return is ``-(objective + window_penalty * window_excess)``,
which is minus the objective for every timetable inside its windows.

Reward ``fcfs_gain`` (``reward="fcfs_gain"``). The return above is minus the objective, whose
spread between instances (it grows with the fleet) dwarfs the effect of any one decision. With
``fcfs_gain`` each step instead pays how much it improved the *standing completion*: the score
(objective plus ``window_penalty`` times window excess) of finishing the episode first come,
first served from here, before the step minus after it, in percent of that score at reset. The
rewards of an episode sum to the final score's improvement over plain FCFS, in percent: a
per-instance baseline (potential-based shaping with the standing completion as potential, and
gamma 1), so for every instance the best policy is the same as under the plain return. Under
the guard the standing completion is the guard's own (no extra cost); without it, each step
other than the first-come choice costs one FCFS completion.

Instances. ``instance`` is a bundled name, a path to ``agv-instance/1`` JSON, an
:class:`~agv_rl.instance.Instance`, or a generator: a callable taking an integer seed and
returning an instance, called at every reset with a seed drawn from ``self.np_random`` (see
:mod:`agv_rl.generators`). ``reset(options={"instance": ...})`` overrides it for one episode.

Size. By default the observation has a row for each of up to 500 AGVs
(:data:`agv_rl.encoding.MAX_FLEET_AGVS`) and counts are divided by 64, as the shipped policy reads
any instance (:meth:`agv_rl.encoding.Encoder.for_instance`); ``max_agvs=N`` gives N rows with
counts divided by N, as training uses it.

An episode with nothing to decide (say, a single AGV) still takes one step: action 0, which
finishes it, is then the only legal action.

Guard. With ``guard=True`` every action passes the first-come guard
(:mod:`agv_rl.policies.guard`) before it is carried out, as in a guarded rollout: a choice whose
first-come completion is worse than the standing one is replaced by the first-come choice, and
``info["overruled"]`` says so. The agent then learns in the setting it is deployed in, where its
choices only count when they improve on first come, first served.

Look-ahead guard. With ``look_ahead=True`` as well the guard is the look-ahead guard
(:class:`agv_rl.policies.lookahead.LookaheadGuard`, a proposer's ``@lookguard``): where the
agent takes FCFS's choice (action 0), or its choice is overruled, the one-step look-ahead chooses
instead (the candidate whose FCFS completion is best). Action 0 then means "leave it to the
look-ahead", and with ``fcfs_gain`` the return is the improvement over FCFS of the look-ahead
where the agent defers and of the agent where it does not: the agent is taught where to depart
from the strongest cheap rule measured (README "Where learning helps"), not from FCFS.
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from agv_rl.catalog import load_instance
from agv_rl.dispatch import DispatchPlan, DispatchProcess, IllegalAction
from agv_rl.encoding import (
    DEFAULT_MAX_AGVS,
    MAX_FLEET_AGVS,
    Encoder,
    action_index,
)
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.policies.base import guard_for
from agv_rl.policies.guard import FIRST_COME, FirstComeGuard, Outcome, finish_first_come

InstanceSource = str | Path | Instance | Callable[[int], Instance]
_SEED_RANGE = 2**31 - 1
REWARDS = ("objective", "fcfs_gain")


class CandidateActions(spaces.Discrete):
    """``Discrete(max_agvs + 1)`` whose maskless ``sample()`` is always legal.

    Which actions are legal changes with every decision, and a space cannot know the current
    one. Without a mask, ``sample()`` therefore returns 0 (the candidate that arrived first),
    the one action legal at every decision; ``sample(mask=env.action_masks().astype(np.int8))``
    draws uniformly among the legal ones, as for any Gymnasium ``Discrete``.
    """

    def sample(self, mask: Any = None, probability: Any = None) -> np.int64:
        if mask is None and probability is None:
            return self.start
        return super().sample(mask=mask, probability=probability)


class ZoneOrderEnv(gym.Env):
    """Choose which AGV passes each contested zone next; see the module docstring."""

    metadata = {"render_modes": []}  # noqa: RUF012  (Gymnasium's convention)

    def __init__(
        self,
        instance: InstanceSource = "paper-21agv",
        max_agvs: int | None = None,
        window_penalty: float = 1.0,
        guard: bool = False,
        reward: str = "objective",
        look_ahead: bool = False,
        render_mode: str | None = None,
    ) -> None:
        # Nothing to render; the argument is accepted (and ignored) because vector-env helpers
        # such as SB3's make_vec_env pass one.
        del render_mode
        if not (isinstance(window_penalty, int | float) and window_penalty >= 0):
            raise InputError("window_penalty", window_penalty, "must be a number >= 0")
        if reward not in REWARDS:
            raise InputError("reward", reward, f"must be one of {', '.join(REWARDS)}")
        if look_ahead and not guard:
            raise InputError("look_ahead", look_ahead, "needs guard=True: it is the guard's fallback")
        self.reward = reward
        self._standing: Outcome | None = None  # fcfs_gain: the standing FCFS completion
        self._gain_unit = 1.0
        # by default rows for any fleet up to MAX_FLEET_AGVS, with counts scaled as the shipped
        # policy was trained (DEFAULT_MAX_AGVS rows), which is how Encoder.for_instance reads a
        # large instance; an explicit max_agvs (training does so) scales by itself, as before
        self.encoder = (
            Encoder(MAX_FLEET_AGVS, scale_agvs=DEFAULT_MAX_AGVS) if max_agvs is None else Encoder(max_agvs)
        )
        self.window_penalty = float(window_penalty)
        self.guard = bool(guard)
        self.look_ahead = bool(look_ahead)
        self._vetting: FirstComeGuard | None = None
        self._source = instance
        self._fixed_plan = None if callable(instance) else self._plan_of(instance)
        self.action_space = CandidateActions(self.encoder.actions)
        self.observation_space = self.encoder.observation_space()
        self._process: DispatchProcess | None = None
        self._finish_pending = False  # nothing to decide: one step that only finishes

    # ----- Gymnasium API -------------------------------------------------------------------
    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        super().reset(seed=seed)
        plan, instance_seed = self._episode_plan(options or {})
        self._process = DispatchProcess(plan)
        self._vetting = guard_for(self._process, self.encoder, self.look_ahead) if self.guard else None
        if self.reward == "fcfs_gain":
            self._standing = self._vetting.standing if self._vetting else finish_first_come(self._process)
            self._gain_unit = max(self._score(self._standing), 1e-9) / 100.0
        self._finish_pending = self._process.done
        self._paid_bound = 0.0
        self._paid_excess = 0.0
        info: dict[str, Any] = {"instance": plan.instance.name, **self._progress_info()}
        if instance_seed is not None:
            info["instance_seed"] = instance_seed
        return self._observation(), info

    def step(self, action: Any) -> tuple[dict[str, np.ndarray], float, bool, bool, dict[str, Any]]:
        process = self._require_process()
        overruled = False
        gain = 0.0
        if self._finish_pending:
            if action_index(action) != 0:
                raise IllegalAction("nothing is left to decide: only action 0 (finish) is legal")
            self._finish_pending = False
        else:
            chosen = action_index(action)
            if self._vetting is not None:  # an illegal action fails in vet() as it would below
                carried_out = self._vetting.vet(process, chosen)
                # under the look-ahead guard action 0 defers to the look-ahead: not overruled
                overruled = chosen != FIRST_COME and carried_out != chosen
                chosen = carried_out
            self.encoder.apply(process, chosen)
            gain = self._gain(chosen)
        objective_reward, window_reward = self._rewards()
        terminated = process.done
        info = {"objective_reward": objective_reward, "window_reward": window_reward}
        if self.reward == "fcfs_gain":
            info["gain_reward"] = reward = gain
        else:
            reward = objective_reward + window_reward
        if self.guard:
            info["overruled"] = overruled
        info.update(self._progress_info())
        if terminated:
            info.update(self._final_info())
        return self._observation(), reward, terminated, False, info

    def action_masks(self) -> np.ndarray:
        """Legal actions of the current decision, for sb3-contrib's MaskablePPO."""
        return self._mask().astype(bool)

    # ----- read-only views -----------------------------------------------------------------
    @property
    def process(self) -> DispatchProcess:
        """The dispatch process of the current episode (do not drive it directly)."""
        return self._require_process()

    @property
    def instance(self) -> Instance:
        return self._require_process().instance

    # ----- helpers -------------------------------------------------------------------------
    def _plan_of(self, source: str | Path | Instance) -> DispatchPlan:
        instance = load_instance(source)
        self.encoder.check_fits(instance)
        return DispatchPlan.of(instance)

    def _episode_plan(self, options: dict[str, Any]) -> tuple[DispatchPlan, int | None]:
        source = options.get("instance", self._source)
        if source is self._source and self._fixed_plan is not None:
            return self._fixed_plan, None
        if callable(source) and not isinstance(source, Instance):
            instance_seed = int(self.np_random.integers(_SEED_RANGE))
            instance = source(instance_seed)
            if not isinstance(instance, Instance):
                raise InputError("instance", instance, "the generator must return an Instance")
            return self._plan_of(instance), instance_seed
        return self._plan_of(source), None

    def _require_process(self) -> DispatchProcess:
        if self._process is None:
            raise IllegalAction("call reset() before step()")
        return self._process

    def _mask(self) -> np.ndarray:
        mask = self.encoder.mask(self._require_process())
        if self._finish_pending:
            mask[0] = 1
        return mask

    def _observation(self) -> dict[str, np.ndarray]:
        observation = self.encoder.encode(self._require_process())
        observation["action_mask"] = self._mask()
        return observation

    def _score(self, outcome: Outcome) -> float:
        return outcome.objective + self.window_penalty * outcome.window_excess

    def _gain(self, chosen: int) -> float:
        """fcfs_gain: the step's improvement of the standing completion, in percent (else 0)."""
        if self._standing is None:
            return 0.0
        if self._vetting is not None:
            standing = self._vetting.standing  # vet() has just updated it
        elif chosen == FIRST_COME:
            standing = self._standing  # its FCFS completion is the standing one
        else:
            standing = finish_first_come(self._require_process())
        gain = (self._score(self._standing) - self._score(standing)) / self._gain_unit
        self._standing = standing
        return gain

    def _rewards(self) -> tuple[float, float]:
        """Minus the growth of the lower bound and of the penalised window excess."""
        process = self._require_process()
        bound, excess = process.lower_bound(), process.window_excess
        objective_reward = -(bound - self._paid_bound)
        window_reward = -self.window_penalty * (excess - self._paid_excess)
        self._paid_bound, self._paid_excess = bound, excess
        return objective_reward, window_reward

    def _progress_info(self) -> dict[str, Any]:
        process = self._require_process()
        decision = process.decision
        return {
            "lower_bound": process.lower_bound(),
            "window_excess": process.window_excess,
            "zone": None if decision is None else decision.zone,
            "decisions": process.decisions,
        }

    def _final_info(self) -> dict[str, Any]:
        schedule = self._require_process().schedule()
        violations = schedule.violations()  # only windows can be broken (dispatch.py)
        window_violations = sum(1 for v in violations if v.family == "window")
        status = "feasible" if not violations else "infeasible"
        document = schedule.with_status(status).to_dict(include_violations=False)
        document["violations"] = [str(v) for v in violations]
        return {
            "schedule": document,
            "objective": schedule.objective,
            "window_violations": window_violations,
            "feasible": window_violations == 0,
        }
