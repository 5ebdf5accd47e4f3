"""Behaviour cloning from CP-SAT: the expert warm-up before PPO.

PPO from random weights spends most of a small budget rediscovering first-come-first-served.
Instead, generated training instances are solved by CP-SAT (a few seconds each), the solver's
zone orders are replayed through the dispatch process (``choice_for_orders``), and every
decision becomes an (observation, expert action) pair. The policy is first trained to imitate
those choices by masked cross-entropy; PPO then improves on the imitation against the real
objective. Instances are drawn with their own seeds, apart from the paper instances that
evaluation holds out.

With ``imitation.expert = "rollout"`` (expert iteration) the expert is instead the starting
policy itself under the first-come guard, best of ``expert_samples`` rollouts (one greedy, the
rest sampled): every decision of the best rollout, on the states that rollout visits, is a
label. The policy thus learns to make greedily the choices its guarded search finds. With
``expert_guard = "lookguard"`` the rollouts run under the look-ahead guard (``ppo@lookguard``),
with ``expert_prior`` Smith's rule is the policy's prior in them and in the cloning loss, and
``dagger_stages`` may draw the instances beyond the env's ``max_agvs`` (each is then encoded
with a row for every AGV, as inference reads it, and the labels pool by row count).

With ``imitation.expert = "guard_dagger"`` (DAgger, training/dagger.py) the states are the raw
network's own and the labels the first-come guard's verdicts there, pooled over rounds; its
rounds call :func:`clone` below on the pool.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.errors import OrdersInfeasible
from agv_rl.instance import AgvId, Instance
from agv_rl.policies.replay import choice_for_orders
from agv_rl.solvers import solve
from training.config import TrainingConfig, stage_generator

IMITATION_SEED = 5_000_000  # instance seeds of the expert data, apart from PPO's own draws


@dataclass(frozen=True)
class Demonstrations:
    """Stacked observations, masks and the expert's action at every decision."""

    observations: dict[str, np.ndarray]
    actions: np.ndarray
    instances: int
    # a target distribution over the actions of every decision (DAgger's standing targets):
    # cloned by cross-entropy to it instead of to ``actions``
    targets: np.ndarray | None = None
    # a fixed prior added to the network's logits of every decision before the softmax (Smith's
    # rule, times its strength: what the policy reads with the network at inference)
    priors: np.ndarray | None = None
    # per decision, the actions valued best (training/look_ahead_values.py): cloned by minus the
    # log of the probability of that set, instead of by cross-entropy to ``actions``
    best_sets: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.actions)


def _expert_orders(job: tuple[Instance, float, float | None]) -> dict[str, list[AgvId]] | None:
    instance, time_limit, deterministic_time = job
    result = solve(instance, time_limit=time_limit, workers=1, deterministic_time=deterministic_time)
    return None if result.schedule is None else result.schedule.zone_orders


def demonstration_instances(config: TrainingConfig) -> list[Instance]:
    """The imitation data's instances: the curriculum's stages in turn (expert "rollout": those
    of ``imitation.dagger_stages`` when it has any; "look_ahead_values" too), seeds of their own."""
    settings = config.imitation
    stages = config.curriculum
    if settings.expert in ("rollout", "look_ahead_values") and settings.dagger_stages:
        stages = settings.dagger_stages
    instances = []
    for index in range(settings.instances):
        generator = stage_generator(stages[index % len(stages)])
        instances.append(generator(IMITATION_SEED + config.seed * 100_000 + index))
    return instances


def expert_policy(bundle: str, prior: float) -> Any:
    """The init_bundle's policy as expert "rollout" runs it: with Smith's rule as a prior of
    strength ``prior`` (none at 0)."""
    from agv_rl.proposers import _ppo

    policy = _ppo(bundle)
    if prior == 0:
        return policy
    from agv_rl.policies.rule_prior import WithRulePrior

    return WithRulePrior(policy, prior)


def rollout_actions(
    policy: Any, instance: Instance, max_agvs: int, samples: int, seed: int, guard: str
) -> list[int]:
    """The actions of ``policy``'s best rollout of ``samples`` (one greedy, the rest sampled)
    under ``guard``, as the proposer suffix ``@guard`` names it, in the rollout encoder's
    numbering (:func:`agv_rl.policies.base.rollout_encoder`)."""
    from agv_rl.proposers import ProposerSpec

    parsed = ProposerSpec.parse(f"ppo@{guard}")  # the guard as the proposer suffix names it
    best = parsed.best_rollout_of(policy, instance, max_agvs=max_agvs, samples=samples, seed=seed)
    return list(best.actions)


def _rollout_actions(job: tuple[str, Instance, int, int, int, str, float]) -> list[int]:
    """The actions of the bundle's best guarded rollout of ``samples`` (expert iteration), the
    wait action as :func:`training.dagger.labelling_encoder` numbers it."""
    from agv_rl.policies.base import rollout_encoder
    from training.dagger import labelling_encoder

    torch.set_num_threads(1)
    bundle, instance, max_agvs, samples, seed, guard, prior = job
    policy = expert_policy(bundle, prior)
    actions = rollout_actions(policy, instance, max_agvs, samples, seed, guard)
    waits = rollout_encoder(policy, instance, max_agvs).wait_action
    labelled = labelling_encoder(instance, max_agvs).wait_action
    return [labelled if action == waits else action for action in actions]


def collect_from_rollouts(
    config: TrainingConfig, log: object = print
) -> Demonstrations | list[Demonstrations]:
    """Expert iteration: label every decision of the starting policy's best guarded rollout (one
    Demonstrations per row count: several only when instances exceed ``max_agvs``)."""
    from training.dagger import labelling_encoder

    instances = demonstration_instances(config)
    settings = config.imitation
    jobs = [
        (
            config.init_bundle,
            instance,
            config.max_agvs,
            settings.expert_samples,
            config.seed + index,
            settings.expert_guard,
            settings.expert_prior,
        )
        for index, instance in enumerate(instances)
    ]
    with ProcessPoolExecutor(max_workers=config.n_envs) as pool:
        labels = list(pool.map(_rollout_actions, jobs))
    parts = []
    for instance, actions in zip(instances, labels, strict=True):
        encoder = labelling_encoder(instance, config.max_agvs)
        process = DispatchProcess(instance)
        rows = []
        for action in actions:
            rows.append((encoder.encode(process), action))
            encoder.apply(process, action)
        parts.append(_stacked(rows, settings.expert_prior))
    groups = pooled_by_rows(parts)
    if callable(log):
        decisions = sum(len(group) for group in groups)
        log(f"imitation (expert iteration): {len(instances)} guarded best-of rollouts, {decisions} decisions")
    return groups[0] if len(groups) == 1 else groups


def _stacked(rows: list[tuple[dict[str, np.ndarray], int]], prior: float) -> Demonstrations:
    """One instance's (observation, action) rows as Demonstrations, with Smith's prior times
    ``prior`` for each (none at 0)."""
    from agv_rl.policies.rule_prior import rule_prior

    observations = {key: np.stack([obs[key] for obs, _ in rows]) for key in rows[0][0]}
    priors = None
    if prior > 0:
        legal = observations["action_mask"].astype(bool)
        priors = np.stack(
            [prior * rule_prior(obs["candidates"], ok) for (obs, _), ok in zip(rows, legal, strict=True)]
        )
        priors = priors.astype(np.float32)
    actions = np.array([a for _, a in rows], dtype=np.int64)
    return Demonstrations(observations, actions, 1, priors=priors)


def pooled_by_rows(parts: Sequence[Demonstrations]) -> list[Demonstrations]:
    """``parts`` concatenated into one Demonstrations per row count of their observations (sorted
    by it, each part's rows in order), so that labels of several fleet sizes stack in few arrays;
    targets, priors and best sets are kept where every part of a row count has them."""
    by_rows: dict[int, list[Demonstrations]] = {}
    for part in parts:
        by_rows.setdefault(part.observations["agvs"].shape[1], []).append(part)
    groups = []
    for _, group in sorted(by_rows.items()):
        keys = group[0].observations.keys()
        observations = {key: np.concatenate([p.observations[key] for p in group]) for key in keys}
        actions = np.concatenate([p.actions for p in group])
        extras = {}
        for name in ("targets", "priors", "best_sets"):
            values = [getattr(p, name) for p in group]
            extras[name] = None if any(v is None for v in values) else np.concatenate(values)
        groups.append(Demonstrations(observations, actions, sum(p.instances for p in group), **extras))
    return groups


def collect(config: TrainingConfig, log: object = print) -> Demonstrations | list[Demonstrations]:
    """Solve the demonstration instances (one process per env slot, or one Ray task each when
    ``imitation.ray`` names a cluster) and replay their orders (expert "rollout": see
    :func:`collect_from_rollouts`)."""
    if config.imitation.expert == "rollout":
        return collect_from_rollouts(config, log)
    if config.imitation.expert == "look_ahead_values":
        from training import look_ahead_values  # it builds on this module

        return look_ahead_values.collect(config, log)
    instances = demonstration_instances(config)
    settings = config.imitation
    budget = settings.deterministic_time or None  # 0: the wall-clock limit alone
    jobs = [(instance, settings.time_limit, budget) for instance in instances]
    if settings.ray:
        from agv_rl.cluster import map_in_order

        expert = map_in_order(_expert_orders, jobs, settings.ray)
    else:
        with ProcessPoolExecutor(max_workers=config.n_envs) as pool:
            expert = list(pool.map(_expert_orders, jobs))
    encoder = Encoder(config.max_agvs)
    rows: list[tuple[dict[str, np.ndarray], int]] = []
    used = 0
    for instance, orders in zip(instances, expert, strict=True):
        if orders is None:
            continue
        try:
            rows += list(_replay(encoder, instance, orders))
            used += 1
        except OrdersInfeasible:  # orders the process cannot reproduce (long single-track runs)
            continue
    if callable(log):
        log(f"imitation: {used}/{len(instances)} expert solutions, {len(rows)} decisions")
    keys = rows[0][0].keys() if rows else ()
    observations = {key: np.stack([obs[key] for obs, _ in rows]) for key in keys}
    return Demonstrations(observations, np.array([a for _, a in rows], dtype=np.int64), used)


def _replay(encoder: Encoder, instance: Instance, orders: dict[str, list[AgvId]]) -> Iterator[tuple]:
    process = DispatchProcess(instance)
    while not process.done:
        observation = encoder.encode(process)
        rank = choice_for_orders(process, orders)
        action = encoder.wait_action if rank is None else rank
        yield observation, action
        encoder.apply(process, action)


def clone(
    policy: torch.nn.Module,
    data: Demonstrations | Sequence[Demonstrations],
    *,
    epochs: int,
    batch_size: int,
    seed: int,
    log: object = print,
) -> list[float]:
    """Masked cross-entropy on the expert's actions (or to its targets, or minus the log of the
    probability of its best sets, where ``data`` has them); returns the mean loss of each epoch.

    ``data`` may be several Demonstrations of different row counts (DAgger on fleets larger
    than the env's rows): every batch is drawn from one of them, in a shuffled order."""
    groups = [data] if isinstance(data, Demonstrations) else list(data)
    rng = np.random.default_rng(seed)
    policy.set_training_mode(True)
    losses = []
    for epoch in range(epochs):
        epoch_losses = []
        for group, batch in _batches(groups, batch_size, rng):
            observations = {k: torch.as_tensor(v[batch]) for k, v in group.observations.items()}
            masks = group.observations["action_mask"][batch].astype(bool)
            priors = None if group.priors is None else torch.as_tensor(group.priors[batch])
            if group.best_sets is not None:
                best = torch.as_tensor(group.best_sets[batch])
                logs = log_distribution(policy, observations, masks, priors).masked_fill(~best, -1e8)
                loss = -torch.logsumexp(logs, dim=1).mean()
            elif group.targets is None:
                actions = torch.as_tensor(group.actions[batch])
                loss = -log_probabilities(policy, observations, actions, masks, priors).mean()
            else:
                targets = torch.as_tensor(group.targets[batch])
                loss = -(targets * log_distribution(policy, observations, masks, priors)).sum(dim=1).mean()
            policy.optimizer.zero_grad()
            loss.backward()
            torch.nn.utils.clip_grad_norm_(policy.parameters(), 0.5)
            policy.optimizer.step()
            epoch_losses.append(loss.item())
        losses.append(float(np.mean(epoch_losses)))
        if callable(log):
            log(f"imitation epoch {epoch + 1}/{epochs}: loss {losses[-1]:.4f}")
    policy.set_training_mode(False)
    return losses


def _batches(
    groups: Sequence[Demonstrations], batch_size: int, rng: np.random.Generator
) -> list[tuple[Demonstrations, np.ndarray]]:
    batches = []
    for group in groups:
        order = rng.permutation(len(group))
        batches += [(group, order[start : start + batch_size]) for start in range(0, len(order), batch_size)]
    if len(groups) > 1:  # one group keeps the batch order of every earlier run
        batches = [batches[i] for i in rng.permutation(len(batches))]
    return batches


def log_distribution(
    policy: torch.nn.Module,
    observations: dict[str, torch.Tensor],
    masks: np.ndarray,
    priors: torch.Tensor | None = None,
) -> torch.Tensor:
    """The policy's masked log-probabilities of every action (illegal ones about -1e8, so a
    target that gives them no weight adds nothing), straight through the network whose scores
    are the logits (agv_rl/policies/network.py), for observations of any row count; ``priors``
    are added to the logits first (Demonstrations.priors)."""
    features = policy.pi_features_extractor(observations)
    logits = policy.mlp_extractor.forward_actor(features)
    if priors is not None:
        logits = logits + priors
    logits = logits.masked_fill(~torch.as_tensor(masks), -1e8)  # as SB3's MaskableCategorical
    return torch.log_softmax(logits, dim=-1)


def log_probabilities(
    policy: torch.nn.Module,
    observations: dict[str, torch.Tensor],
    actions: torch.Tensor,
    masks: np.ndarray,
    priors: torch.Tensor | None = None,
) -> torch.Tensor:
    """The policy's masked log-probability of each action. SB3's ``evaluate_actions`` takes only
    observations of the env's row count and no prior; any other count, or a prior, goes straight
    through the network, whose scores are the logits (agv_rl/policies/network.py), as inference
    does (ppo.py)."""
    if priors is None and masks.shape[1] == policy.action_space.n:
        _, log_prob, _ = policy.evaluate_actions(observations, actions, action_masks=masks)
        return log_prob
    return log_distribution(policy, observations, masks, priors).gather(1, actions.unsqueeze(1)).squeeze(1)
