"""The candidate scorer of a loaded bundle evaluated with numpy instead of torch.

Why. A guarded best-of-8 proposal at 100 AGVs asks the network for about 9,300 decisions, and
each torch forward of this small network (a dozen tiny layers) cost about 0.47 ms, nearly all of
it torch's per-operation dispatch rather than arithmetic: 4.4 s of the proposal's 21.8 s, the
main share of what ``ppo``'s rollout costs beyond Smith's rule's under the same guard
("The policy's search against Smith's rule's" in the README compares the two at the same time).
The same layers in numpy cost a fraction of that.

What it computes is :class:`agv_rl.policies.network.CandidateSetEncoder`'s candidate and wait
scores for the ``mean`` and ``mean_max`` poolings, from the same float32 weights, over the present
rows only (the padding rows pool to nothing there too). Sums run in another order than torch's,
so scores agree to float32 rounding, not bit for bit (tests/test_numpy_scorer.py compares them).
``attention`` networks, and everything that reads the context (the learned guard), stay on torch.
Its products run on one BLAS thread (:mod:`agv_rl.policies.blas` says why).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

SCORABLE_POOLINGS = ("mean", "mean_max")


@dataclass(frozen=True)
class Mlp:
    """Linear, tanh, linear, tanh, linear: the weights transposed for ``rows @ weight``."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]

    @classmethod
    def of(cls, sequential: Any) -> Mlp:
        linears = [module for module in sequential if hasattr(module, "weight")]
        return cls(
            tuple(
                (
                    np.ascontiguousarray(layer.weight.detach().numpy().T, dtype=np.float32),
                    layer.bias.detach().numpy().astype(np.float32),
                )
                for layer in linears
            )
        )

    def __call__(self, rows: np.ndarray, shared: np.ndarray | None = None) -> np.ndarray:
        """The output for every row; with ``shared``, of every row followed by the same
        ``shared`` columns (without building that wider table: the first layer splits)."""
        last = len(self.layers) - 1
        for k, (weight, bias) in enumerate(self.layers):
            if k == 0 and shared is not None:
                width = rows.shape[1]
                rows = rows @ weight[:width] + (shared @ weight[width:] + bias)
            else:
                rows = rows @ weight + bias
            if k < last:
                rows = np.tanh(rows)
        return rows

    def mean(self, rows: np.ndarray) -> np.ndarray:
        """The mean output over ``rows`` (0 for none), the last layer applied once, to the mean of
        its inputs: it is linear, so that is the same up to float32 rounding, and at 150 AGVs it
        saves a third of the products (a 150 x 64 by 64 x 64 one at every decision)."""
        *hidden, (weight, bias) = self.layers
        if len(rows) == 0:
            return np.zeros(len(bias), dtype=np.float32)
        for layer_weight, layer_bias in hidden:
            rows = np.tanh(rows @ layer_weight + layer_bias)
        return (rows.sum(axis=0) / np.float32(len(rows))) @ weight + bias


@dataclass(frozen=True)
class NumpyScorer:
    """The candidate scores and the wait score of one observation."""

    agv_net: Mlp
    candidate_net: Mlp
    wait_net: Mlp
    candidate_embedding: Mlp | None  # mean_max only

    @classmethod
    def of(cls, network: Any) -> NumpyScorer | None:
        """The scorer of a CandidateScoringPolicy, or None where its pooling is not one of
        :data:`SCORABLE_POOLINGS` (the caller then runs torch)."""
        extractor = network.pi_features_extractor
        if extractor.pooling not in SCORABLE_POOLINGS:
            return None
        embedding = extractor.candidate_embedding if extractor.pooling == "mean_max" else None
        return cls(
            Mlp.of(extractor.agv_net),
            Mlp.of(extractor.candidate_net),
            Mlp.of(extractor.wait_net),
            None if embedding is None else Mlp.of(embedding),
        )

    def scores(self, agvs: np.ndarray, candidates: np.ndarray, globals_: np.ndarray) -> np.ndarray:
        """The scores of ``candidates`` (the real candidates' rows) and then the wait score, as
        the network's actor output is for those rows (float32)."""
        present = agvs[: int(np.count_nonzero(agvs[:, 0]))]  # the AGVs' rows come first
        if self.candidate_embedding is None:
            parts = [self.agv_net.mean(present), globals_]
        else:
            embedded = self.agv_net(present)
            pooled = embedded.sum(axis=0) / np.float32(max(len(present), 1))
            parts = [pooled, globals_, _row_max(embedded), _row_max(self.candidate_embedding(candidates))]
        context = np.concatenate(parts).astype(np.float32, copy=False)
        # identical rows (AGVs alike at this decision) are scored once, so that they tie exactly
        # and the first in action order wins: a matrix product may round a row differently by
        # where it sits among the others, and such a near-tie would then pick by rounding
        unique, inverse = _unique_rows(candidates)
        scores = self.candidate_net(unique, context).reshape(-1)[inverse]
        wait = self.wait_net(context).reshape(-1)
        return np.concatenate([scores, wait])


def _unique_rows(rows: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The distinct rows and, per row, the index of its distinct row (exact equality)."""
    if len(rows) < 2:
        return rows, np.arange(len(rows))
    keys = np.ascontiguousarray(rows).view(np.dtype((np.void, rows.dtype.itemsize * rows.shape[1])))
    _, first, inverse = np.unique(keys.reshape(-1), return_index=True, return_inverse=True)
    return rows[first], inverse.reshape(-1)


def _row_max(rows: np.ndarray) -> np.ndarray:
    """The elementwise maximum over rows, 0 where there are none (as network._masked_max)."""
    if len(rows) == 0:
        return np.zeros(rows.shape[1], dtype=np.float32)
    return rows.max(axis=0)
