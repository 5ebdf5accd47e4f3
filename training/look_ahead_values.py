"""Look-ahead value labels (``imitation.expert = "look_ahead_values"``): every legal action valued.

Expert iteration (:func:`training.imitation.collect_from_rollouts`) labels each decision of a
guarded rollout with the one action the guard carried out, which is mostly the network's own
choice: a label says little where the network already agrees, and nothing about how much worse
the other actions were. Here the states are the same (the ``init_bundle`` policy's greedy
rollout under ``imitation.expert_guard``, Smith's rule as its prior at ``expert_prior``), but at
every contested decision (more than one legal action) each legal action is carried out on a copy
and valued by the best completion after it: FCFS's, or that of one of the first
``imitation.value_finishers`` finishing rules (:data:`FINISHING_RULES`, each choice first-come
guarded, no budget), window excess first, objective second, as every guard compares them. The
network is then cloned (:func:`training.imitation.clone`) to put its probability on the
best-valued actions: the loss is minus the log of the probability of the set of best actions
(:attr:`training.imitation.Demonstrations.best_sets`), so exact ties, common where two choices do
not interact, do not spread the mass, and a decision whose actions all tie adds nothing. With a
prior, the loss adds it to the network's logits, as the guarded policy reads it.

A decision's best set is what a one-step look-ahead from every action (the full guard's, without
its standing completion) would choose, so cloning towards it asks the network to make greedily
what that look-ahead finds. The measured outcome is kept with its config
(``training/configs/look-ahead-values.toml``).
"""

from __future__ import annotations

from concurrent.futures import ProcessPoolExecutor
from typing import Any

import numpy as np

from agv_rl.dispatch import DispatchProcess
from agv_rl.encoding import Encoder
from agv_rl.errors import InputError
from agv_rl.instance import Instance
from agv_rl.policies.guard import Outcome
from agv_rl.policies.policy_guard import (
    FINISHING_RULES,
    _better,
    finish_first_come_from,
    finish_with_each,
)
from training.config import TrainingConfig
from training.imitation import Demonstrations, demonstration_instances, pooled_by_rows, rollout_actions


def action_values(
    process: DispatchProcess, encoder: Encoder, finishers: int = len(FINISHING_RULES)
) -> dict[int, Outcome]:
    """Each legal action of ``process``'s decision (``encoder``'s numbering) with the best outcome
    that FCFS or one of the first ``finishers`` finishing rules reaches after it (``process``
    itself is untouched)."""
    values = {}
    for action in np.flatnonzero(encoder.mask(process)):
        twin = process.clone(bounds=True)
        encoder.apply(twin, int(action))
        best = finish_first_come_from(twin)
        for completion in finish_with_each(FINISHING_RULES[:finishers], encoder, twin):
            best = _better(best, completion)
        assert best is not None  # no completion gives up without a limit
        values[int(action)] = best.outcome
    return values


def best_valued(values: dict[int, Outcome]) -> set[int]:
    """The actions whose value no other beats (``Outcome.at_least_as_good_as`` every other)."""
    return {
        action
        for action, value in values.items()
        if all(value.at_least_as_good_as(other) for other in values.values())
    }


def best_set(values: dict[int, Outcome], actions: int, wait_from: int, wait_to: int) -> np.ndarray:
    """A boolean row of ``actions`` entries: True for each of :func:`best_valued`, the wait moved
    from ``wait_from`` to ``wait_to`` (the labelling encoder's numbering)."""
    row = np.zeros(actions, dtype=bool)
    for action in best_valued(values):
        row[wait_to if action == wait_from else action] = True
    return row


def label_instance(job: tuple[str, Instance, int, str, float, int]) -> Demonstrations | None:
    """One instance's contested decisions on the states of the starting policy's greedy rollout
    under ``guard``, with their best sets and Smith's prior times ``prior`` (None without a
    contested decision)."""
    import torch

    from agv_rl.policies.base import rollout_encoder
    from agv_rl.policies.rule_prior import rule_prior
    from training.dagger import labelling_encoder
    from training.imitation import expert_policy

    torch.set_num_threads(1)
    bundle, instance, max_agvs, guard, prior, finishers = job
    policy = expert_policy(bundle, prior)
    actions = rollout_actions(policy, instance, max_agvs, 1, 0, guard)
    moving = rollout_encoder(policy, instance, max_agvs)
    labelling = labelling_encoder(instance, max_agvs)
    process = DispatchProcess(instance, bounds=True)
    rows: list[dict[str, np.ndarray]] = []
    sets, priors = [], []
    for action in actions:
        if np.count_nonzero(moving.mask(process)) > 1:
            values = action_values(process, moving, finishers)
            observation = labelling.encode(process)
            legal = observation["action_mask"].astype(bool)
            rows.append(observation)
            sets.append(best_set(values, len(legal), moving.wait_action, labelling.wait_action))
            priors.append(prior * rule_prior(observation["candidates"], legal))
        moving.apply(process, action)
    if not rows:
        return None
    observations = {key: np.stack([row[key] for row in rows]) for key in rows[0]}
    best_sets = np.stack(sets)
    chosen = np.argmax(best_sets, axis=1)  # the first best action, for whatever reads ``actions``
    return Demonstrations(
        observations,
        chosen.astype(np.int64),
        1,
        priors=np.stack(priors).astype(np.float32) if prior > 0 else None,
        best_sets=best_sets,
    )


def collect(config: TrainingConfig, log: Any = print) -> Demonstrations | list[Demonstrations]:
    """Label the demonstration instances (one process per env slot, or one Ray task each when
    ``imitation.ray`` names a cluster: the same labels, every step being deterministic): one
    Demonstrations per row count (several only when instances exceed ``max_agvs``)."""
    settings = config.imitation
    instances = demonstration_instances(config)
    jobs = [
        (
            config.init_bundle,
            instance,
            config.max_agvs,
            settings.expert_guard,
            settings.expert_prior,
            settings.value_finishers,
        )
        for instance in instances
    ]
    if settings.ray:
        from agv_rl.cluster import map_in_order

        labelled = map_in_order(label_instance, jobs, settings.ray)
    else:
        with ProcessPoolExecutor(max_workers=config.n_envs) as pool:
            labelled = list(pool.map(label_instance, jobs))
    parts = [part for part in labelled if part is not None]
    if not parts:
        raise InputError(
            "imitation.instances", settings.instances, "no instance drawn has a contested decision"
        )
    groups = pooled_by_rows(parts)
    if callable(log):
        decisions = sum(len(group) for group in groups)
        tied = sum(
            int((group.best_sets.sum(axis=1) == group.observations["action_mask"].sum(axis=1)).sum())
            for group in groups
        )
        log(
            f"imitation (look-ahead values): {len(parts)} instances, {decisions} contested decisions, "
            f"{tied} of them with every action tied"
        )
    return groups[0] if len(groups) == 1 else groups
