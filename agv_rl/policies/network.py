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

Why ``pooling = "mean_max"``. What dooms a window raw is a choice that delays the one AGV with
the least slack (benchmarks/raw_dooms.py), and a mean over the AGVs' embeddings blurs the one
AGV into the many. ``mean_max`` appends to the context the elementwise maximum of the same AGV
embeddings and of a candidate embedding, so that every candidate's score can read the tightest
AGV and the other candidates. The extra columns come last, so a ``mean`` network's weights are
a prefix of a ``mean_max`` one's: :func:`widened` starts the wider network as the same policy.

Why ``pooling = "attention"``. Every candidate is scored on its own row and a summary shared by
all, so what one candidate's passing does to another (the one it would hold past its window, the
one that blocks it at the next zone) reaches its score only through hand-made columns such as
``delay_to_others``. With ``attention`` each candidate also attends to the other candidates and
to the AGVs (:class:`CandidateAttention`), and what it reads there adds a correction to its score.
The correction's last layer starts at zero, so a ``mean`` network's weights start an
``attention`` one as the same policy (the context is the same; the new tensors keep their
initialisation).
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


POOLINGS = ("mean", "mean_max", "attention")


def context_size(hidden: int, global_features: int, pooling: str = "mean") -> int:
    """Columns of the context: the mean AGV embedding, the globals, and with ``mean_max`` the
    maximum AGV embedding and the maximum candidate embedding."""
    return hidden + global_features + (2 * hidden if pooling == "mean_max" else 0)


class CandidateSetEncoder(BaseFeaturesExtractor):
    """Observation dict -> [action logits (rows + 1) | context], the context being
    [mean AGV embedding (hidden) | globals] and with ``mean_max`` then
    [max AGV embedding (hidden) | max candidate embedding (hidden)]."""

    def __init__(self, observation_space: spaces.Dict, hidden: int = 64, pooling: str = "mean") -> None:
        if pooling not in POOLINGS:
            raise ValueError(f"pooling {pooling!r}: must be one of {', '.join(POOLINGS)}")
        agv_rows, agv_features = observation_space["agvs"].shape
        _, candidate_features = observation_space["candidates"].shape
        global_features = observation_space["globals"].shape[0]
        self.actions = agv_rows + 1
        self.pooling = pooling
        self.context_dim = context_size(hidden, global_features, pooling)
        super().__init__(observation_space, features_dim=self.actions + self.context_dim)
        self.agv_net = _mlp(agv_features, hidden, hidden)
        if pooling == "mean_max":
            self.candidate_embedding = _mlp(candidate_features, hidden, hidden)
        if pooling == "attention":
            self.attention = CandidateAttention(candidate_features + self.context_dim, hidden)
        self.candidate_net = _mlp(candidate_features + self.context_dim, hidden, 1)
        self.wait_net = _mlp(self.context_dim, hidden, 1)

    def forward(self, observations: dict[str, th.Tensor]) -> th.Tensor:
        agvs = observations["agvs"]
        present = agvs[..., :1]  # feature 0 is "present": padding rows pool to nothing
        raw_embedded = self.agv_net(agvs)
        embedded = raw_embedded * present
        pooled = embedded.sum(dim=1) / present.sum(dim=1).clamp(min=1.0)
        candidates = observations["candidates"]
        parts = [pooled, observations["globals"]]
        if self.pooling == "mean_max":
            parts += [
                _masked_max(raw_embedded, present),
                _masked_max(self.candidate_embedding(candidates), candidates[..., :1]),
            ]
        context = th.cat(parts, dim=-1)
        expanded = context.unsqueeze(1).expand(-1, candidates.shape[1], -1)
        scored = th.cat([candidates, expanded], dim=-1)
        scores = self.candidate_net(scored).squeeze(-1)
        if self.pooling == "attention":
            corrections = self.attention(scored, candidates[..., 0] > 0, raw_embedded, present[..., 0] > 0)
            scores = scores + corrections
        wait = self.wait_net(context)
        return th.cat([scores, wait, context], dim=-1)


class CandidateAttention(nn.Module):
    """A correction to every candidate's score from what it reads in the other candidates and in
    the AGVs: one layer of self-attention among the candidates and one of attention from each
    candidate to the AGV embeddings, both over the present rows only. Zero at initialisation
    (its last layer's weights and bias are zero), whatever the inputs."""

    def __init__(self, inputs: int, hidden: int, heads: int = 4) -> None:
        super().__init__()
        self.embedding = _mlp(inputs, hidden, hidden)
        self.among_candidates = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.to_agvs = nn.MultiheadAttention(hidden, heads, batch_first=True)
        self.correction = _mlp(3 * hidden, hidden, 1)
        self.start_at_zero()

    def start_at_zero(self) -> None:
        """Zero the last layer, so that the correction is zero (SB3's orthogonal initialisation of
        the features extractor undoes it: the policy calls this again after its own)."""
        last = self.correction[-1]
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)

    def forward(
        self, scored: th.Tensor, candidate_present: th.Tensor, agvs: th.Tensor, agv_present: th.Tensor
    ) -> th.Tensor:
        """``scored``: each candidate's row and the context (batch, rows, inputs); ``agvs``: the
        AGV embeddings (batch, agv rows, hidden); the masks say which rows are real. Returns
        (batch, rows)."""
        embedded = self.embedding(scored)
        among, _ = self.among_candidates(
            embedded, embedded, embedded, key_padding_mask=_padding(candidate_present), need_weights=False
        )
        to_agvs, _ = self.to_agvs(
            embedded, agvs, agvs, key_padding_mask=_padding(agv_present), need_weights=False
        )
        return self.correction(th.cat([embedded, among, to_agvs], dim=-1)).squeeze(-1)


def _padding(present: th.Tensor) -> th.Tensor:
    """The key padding mask of rows not present; a batch entry with none present keeps its first
    row, so that its softmax has something to weigh (its scores are masked out anyway)."""
    padding = ~present
    none = padding.all(dim=1)
    if bool(none.any()):
        padding = padding.clone()
        padding[none, 0] = False
    return padding


def _masked_max(embedded: th.Tensor, present: th.Tensor) -> th.Tensor:
    """The elementwise maximum over the present rows (0 where there are none)."""
    masked = embedded.masked_fill(present <= 0, float("-inf")).amax(dim=1)
    return th.where(th.isfinite(masked), masked, th.zeros_like(masked))


class _SplitHeads(nn.Module):
    """Actor latent = the logits; critic latent = a small MLP over the pooled context (and the
    globals with ``critic_globals``). Both slice from the end, so any row count works."""

    def __init__(
        self,
        actions: int,
        hidden: int,
        value_hidden: int,
        global_features: int,
        critic_globals: bool,
        pooling: str = "mean",
    ) -> None:
        super().__init__()
        self.context = context_size(hidden, global_features, pooling)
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


class InferenceOnly:
    """The optimizer of a network that is only evaluated (a loaded bundle). Why: building torch's
    Adam imports ``torch._dynamo``, about 1 s of every process that loads a policy to run it."""

    def __init__(self, params: Any, lr: float = 0.0, **kwargs: Any) -> None:
        del params, lr, kwargs

    def zero_grad(self, set_to_none: bool = True) -> None:
        raise RuntimeError("a loaded bundle's network is for inference: train it through training/")

    def step(self, closure: Any = None) -> None:
        self.zero_grad()


class CandidateScoringPolicy(MaskableMultiInputActorCriticPolicy):
    """MaskablePPO's multi-input policy with the equivariant scorer above."""

    def __init__(
        self,
        *args: Any,
        hidden: int = 64,
        value_hidden: int = 64,
        critic_globals: bool = False,
        pooling: str = "mean",
        rule_prior: float = 0.0,
        **kwargs: Any,
    ) -> None:
        self.rule_prior = rule_prior
        self.hidden = hidden
        self.value_hidden = value_hidden
        self.critic_globals = critic_globals
        self.pooling = pooling
        kwargs["features_extractor_class"] = CandidateSetEncoder
        kwargs["features_extractor_kwargs"] = {"hidden": hidden, "pooling": pooling}
        super().__init__(*args, **kwargs)

    def _build_mlp_extractor(self) -> None:
        global_features = self.observation_space["globals"].shape[0]
        actions = self.features_dim - context_size(self.hidden, global_features, self.pooling)
        self.mlp_extractor = _SplitHeads(
            actions, self.hidden, self.value_hidden, global_features, self.critic_globals, self.pooling
        )

    def _build(self, lr_schedule: Any) -> None:
        super()._build(lr_schedule)
        self.action_net = nn.Identity()  # the scores are the logits
        if self.pooling == "attention":  # after SB3's orthogonal initialisation
            self.features_extractor.attention.start_at_zero()
        self.optimizer = self.optimizer_class(self.parameters(), lr=lr_schedule(1), **self.optimizer_kwargs)

    def extract_features(self, obs: Any, features_extractor: Any = None) -> Any:
        """The features; with ``rule_prior`` (a strength), Smith's rule's prior added to the
        actor's logits. Only PPO's rollouts (``forward``) and updates (``evaluate_actions``) come
        here: SB3's ``predict`` and the numpy scorer read the network alone, and ``ppo`` reads a
        bundle with the prior of that strength added (``WithRulePrior``), so what PPO samples
        from is what inference samples from."""
        features = super().extract_features(obs, features_extractor)
        if not self.rule_prior:
            return features
        if self.share_features_extractor:
            return self._with_rule_prior(features, obs)
        actor, critic = features
        return self._with_rule_prior(actor, obs), critic

    def _with_rule_prior(self, features: th.Tensor, obs: Any) -> th.Tensor:
        from agv_rl.policies.rule_prior import rule_prior_batch

        found = rule_prior_batch(obs["candidates"].cpu().numpy(), obs["action_mask"].cpu().numpy())
        prior = th.as_tensor(found, dtype=features.dtype, device=features.device)
        actions = prior.shape[-1]  # the logits come first, the context after (CandidateSetEncoder)
        return th.cat([features[..., :actions] + self.rule_prior * prior, features[..., actions:]], dim=-1)

    def _get_constructor_parameters(self) -> dict[str, Any]:
        data = super()._get_constructor_parameters()
        data.update(
            hidden=self.hidden,
            value_hidden=self.value_hidden,
            critic_globals=self.critic_globals,
            pooling=self.pooling,
            rule_prior=self.rule_prior,  # a checkpoint resumes sampling as it did
        )
        data.pop("features_extractor_class", None)
        data.pop("features_extractor_kwargs", None)
        return data


def widened(tensors: dict[str, th.Tensor], target: dict[str, th.Tensor]) -> dict[str, th.Tensor]:
    """``tensors`` (a ``mean`` network's) fitted to ``target``'s shapes (a ``mean_max`` one's):
    a first-layer weight that reads the context gets zero columns for the context's new end, so
    the wider network scores every action as the narrower one did; new tensors are left out
    (they keep their initialisation, and feed only those zero columns)."""
    fitted = {}
    for name, value in tensors.items():
        shape = target[name].shape if name in target else None
        if shape is not None and value.shape != shape and value.dim() == 2 and value.shape[0] == shape[0]:
            grown = th.zeros(shape, dtype=value.dtype)
            grown[:, : value.shape[1]] = value
            value = grown
        fitted[name] = value
    return fitted
