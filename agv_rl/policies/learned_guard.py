"""The learned guard: the network's own estimate of which choices the first-come guard would let
stand, so that the policy can keep windows with no look-ahead at all (``ppo@learnedguard``).

Why. Raw, the policy breaks windows on most large instances: what dooms an AGV is a choice many
decisions earlier, which the first-come guard sees by finishing first come, first served (FCFS)
after every choice that differs from FCFS's (:mod:`agv_rl.policies.guard`), and the network
does not. Teaching the policy head itself to avoid the choices the guard refuses (DAgger,
``training/configs/dagger-*.toml``) made the raw network keep more windows and the guarded one
worse, every time. So the guard is learned apart: a second small head reads the context the
candidate scorer reads (the pooled AGV embedding and the global features) with each candidate's
row, and scores whether the guard would let that choice stand; one more scores waiting. The
policy head is untouched, so every guarded use of a bundle is as before.

``ppo@learnedguard`` rolls the policy out with every action the head refuses masked out (FCFS's
choice never is: it always stands): the network alone decides, no completion is run. It keeps
no guarantee (the first-come guard's rollout argument needs the look-ahead), so its timetable is
validated like any other. The head's threshold is a logit: above 0 it lets an action stand when
it thinks that more likely than not; higher is more careful, and closer to FCFS.

Training: ``training/learned_guard.py`` (labels from the guard's verdicts on every legal action
of the states the raw network, then the network under the learned guard, visits).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, ClassVar

import numpy as np
import torch as th
from torch import nn

from agv_rl.policies.base import PredictsMostProbable
from agv_rl.policies.network import _mlp


class LearnedGuardHead(nn.Module):
    """Observation rows plus the policy's context -> a "stands" logit per candidate and one for
    waiting, laid out as the actions are (the candidates' rows, then WAIT)."""

    def __init__(self, candidate_features: int, context: int, hidden: int = 64) -> None:
        super().__init__()
        self.candidate_net = _mlp(candidate_features + context, hidden, 1)
        self.wait_net = _mlp(context, hidden, 1)

    @classmethod
    def for_network(cls, network: Any, hidden: int = 64) -> LearnedGuardHead:
        """A head for the observations and the context of ``network`` (a CandidateScoringPolicy)."""
        from agv_rl.encoding import CANDIDATE_FEATURES

        return cls(len(CANDIDATE_FEATURES), network.mlp_extractor.context, hidden)

    def forward(self, candidates: th.Tensor, context: th.Tensor) -> th.Tensor:
        expanded = context.unsqueeze(1).expand(-1, candidates.shape[1], -1)
        scores = self.candidate_net(th.cat([candidates, expanded], dim=-1)).squeeze(-1)
        return th.cat([scores, self.wait_net(context)], dim=-1)


def stands(logits: np.ndarray, found: int, legal: np.ndarray, threshold: float) -> np.ndarray:
    """The legal actions the head lets stand, from its logits over ``found`` candidate rows and
    WAIT (the last entry of both); FCFS's choice, action 0, always stands."""
    allowed = np.zeros(len(legal), dtype=bool)
    allowed[:found] = logits[:found] > threshold
    allowed[-1] = logits[found] > threshold
    allowed &= legal
    allowed[0] = legal[0]
    return allowed


@dataclass(frozen=True)
class LearnedGuarded(PredictsMostProbable):
    """A PPO policy under its learned guard: the same protocol as the policy (``probabilities``
    and ``predict``), with the actions the head refuses masked out."""

    policy: Any  # agv_rl.policies.ppo.PpoPolicy with a learned guard
    # the head was fitted on inputs with counts divided by 64 at every fleet size (10 to 200
    # AGVs), as inference read them then; read by the rows it kept fewer windows beyond 64 AGVs
    counts: ClassVar[str] = "trained"

    def __post_init__(self) -> None:
        self.policy.require_learned_guard()  # refused before any rollout, not at its first decision

    @property
    def max_agvs(self) -> int:
        return int(self.policy.max_agvs)

    def probabilities(self, observation: Any, mask: np.ndarray) -> np.ndarray:
        return self.policy.probabilities(observation, mask, learned_guard=True)
