"""A permutation-equivariant actor-critic for the zone-order observation.

A flat MLP over 64 padded rows would have to learn the same thing for every row position and
would see a 21-AGV instance as mostly zeros. Instead, one small network scores every candidate
row alike (its own features, plus a pooled summary of all AGVs and the global features), a
second one scores waiting, and the critic reads the pooled summary (and, with
``critic_globals``, the global features too). So the policy means the same on 2 AGVs as on 64,
its size does not grow with ``max_agvs``, and one network runs on observations of any number of
rows (the heads slice the features from their end, where the context sits).

Why the critic may read the globals. A mean-pooled AGV embedding says nothing about how many
AGVs there are or how far the episode has got, yet the return (the objective, or the gain over
first come, first served) grows with both; a critic blind to them cannot explain the return's
variance, and PPO's advantages are then mostly noise.

The candidate scores *are* the action logits: the policy's ``action_net`` is the identity.
"""

from __future__ import annotations

from typing import Any

import torch as th
from gymnasium import spaces
from sb3_contrib.common.maskable.policies import MaskableMultiInputActorCriticPolicy
from stable_baselines3.common.torch_layers import BaseFeaturesExtractor
from torch import nn


def _mlp(inputs: int, hidden: int, outputs: int) -> nn.Sequential:
    return nn.Sequential(
        nn.Linear(inputs, hidden), nn.Tanh(), nn.Linear(hidden, hidden), nn.Tanh(), nn.Linear(hidden, outputs)
    )


class CandidateSetEncoder(BaseFeaturesExtractor):
    """Observation dict -> [action logits (rows + 1) | pooled context (hidden) | globals]."""

    def __init__(self, observation_space: spaces.Dict, hidden: int = 64) -> None:
        agv_rows, agv_features = observation_space["agvs"].shape
        _, candidate_features = observation_space["candidates"].shape
        global_features = observation_space["globals"].shape[0]
        self.actions = agv_rows + 1
        self.context_dim = hidden + global_features
        super().__init__(observation_space, features_dim=self.actions + self.context_dim)
        self.agv_net = _mlp(agv_features, hidden, hidden)
        context = hidden + global_features
        self.candidate_net = _mlp(candidate_features + context, hidden, 1)
        self.wait_net = _mlp(context, hidden, 1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        agvs = observations["agvs"]
        present = agvs[..., :1]  # feature 0 is "present": padding rows pool to nothing
        embedded = self.agv_net(agvs) * present
        pooled = embedded.sum(dim=1) / present.sum(dim=1).clamp(min=1.0)
        context = th.cat([pooled, observations["globals"]], dim=-1)
        candidates = observations["candidates"]
        expanded = context.unsqueeze(1).expand(-1, candidates.shape[1], -1)
        scores = self.candidate_net(th.cat([candidates, expanded], dim=-1)).squeeze(-1)
        wait = self.wait_net(context)
        return th.cat([scores, wait, context], dim=-1)


class _SplitHeads(nn.Module):
    """Actor latent = the logits; critic latent = a small MLP over the pooled context (and the
    globals with ``critic_globals``). Both slice from the end, so any row count works."""

    def __init__(
        self, actions: int, hidden: int, value_hidden: int, global_features: int, critic_globals: bool
    ) -> None:
        super().__init__()
        self.context = hidden + global_features
        self.hidden = hidden
        self.critic_globals = critic_globals
        self.latent_dim_pi = actions
        self.latent_dim_vf = value_hidden
        critic_inputs = self.context if critic_globals else hidden
        self.value_net = nn.Sequential(nn.Linear(critic_inputs, value_hidden), nn.Tanh())

    def forward(self, features: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        return self.forward_actor(features), self.forward_critic(features)

    def forward_actor(self, features: th.Tensor) -> th.Tensor:
        return features[..., : -self.context]

    def forward_critic(self, features: th.Tensor) -> th.Tensor:
        context = features[..., -self.context :]
        return self.value_net(context if self.critic_globals else context[..., : self.hidden])


class CandidateScoringPolicy(MaskableMultiInputActorCriticPolicy):
    """MaskablePPO's multi-input policy with the equivariant scorer above."""

    def __init__(
        self,
        *args: Any,
        hidden: int = 64,
        value_hidden: int = 64,
        critic_globals: bool = False,
        **kwargs: Any,
    ) -> None:
        self.hidden = hidden
        self.value_hidden = value_hidden
        self.critic_globals = critic_globals
        kwargs["features_extractor_class"] = CandidateSetEncoder
        kwargs["features_extractor_kwargs"] = {"hidden": hidden}
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        global_features = self.observation_space["globals"].shape[0]
        actions = self.features_dim - self.hidden - global_features
        self.mlp_extractor = _SplitHeads(
            actions, self.hidden, self.value_hidden, global_features, self.critic_globals
        )

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()  # the scores are the logits
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(hidden=self.hidden, value_hidden=self.value_hidden, critic_globals=self.critic_globals)
        data.pop("features_extractor_class", None)
        data.pop("features_extractor_kwargs", None)
        return data
