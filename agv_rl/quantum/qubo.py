"""The paper's QUBO: the CQM with penalties and log-encoded integers and slacks.

dimod's ``cqm_to_bqm`` does the conversion (the paper's section "QUBO model": one log-encoded
slack per inequality, penalty ``p`` on every squared residual). Three of its habits shape this
module:

- it encodes integers as ``sum(c_k * bit_k)`` from 0, so the times are shifted to lower bound 0
  first (and a window of length 1 becomes a plain bit: ``binary_encoding`` refuses bound 1);
- its slack bits get random labels (``slack_v<uuid>_k``), so they are only ever found by label
  or by the structure of the BQM, never by position;
- dwave-samplers' TabuSampler is known to scramble ``initial_states`` over non-integer labels
  (not reproduced with dwave-samplers 1.8, but relabelling costs nothing), so the BQM handed to
  any sampler is relabelled ``0..n-1`` and :attr:`Qubo.labels` maps back.
"""

from __future__ import annotations

import warnings
from collections.abc import Hashable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

from agv_rl.errors import InputError
from agv_rl.formulations.paper import build_paper_model
from agv_rl.instance import Instance
from agv_rl.quantum import require_dimod
from agv_rl.quantum.cqm import build_cqm
from agv_rl.quantum.decode import DecodedSample, decode_rows, time_labels
from agv_rl.quantum.transform import ModelView

if TYPE_CHECKING:
    import dimod

# the paper's penalty (its Table 1 sizes were made with p = 5)
DEFAULT_PENALTY = 5.0
# a slack block larger than this would not be completed by enumeration (never seen: <= 8 bits)
MAX_ENUMERATED_BLOCK = 20


@dataclass(frozen=True)
class Qubo:
    """The BQM (integer labels), what each integer stands for, and the way back to the CQM."""

    bqm: dimod.BinaryQuadraticModel
    labels: list[Hashable]  # integer -> dimod's label: a binary variable, (int, coef[, 'msb']), slack
    cqm: dimod.ConstrainedQuadraticModel  # the shifted CQM the BQM was made from
    view: ModelView  # how CQM values map back to the paper model's variables
    penalty: float
    instance: Instance

    @property
    def index(self) -> dict[Hashable, int]:
        return {label: i for i, label in enumerate(self.labels)}


def build_qubo(instance: Instance, view: ModelView, penalty: float = DEFAULT_PENALTY) -> Qubo:
    """The QUBO of a (possibly order-fixed) view of the paper model."""
    dimod = require_dimod()
    impossible = view.rows_that_never_hold()
    if impossible:
        # dimod would stop with "infeasible with any value": say which row, and the likely cause
        raise InputError(
            "instance",
            instance.name,
            f"row {impossible[0]} of the paper model can never hold within the time windows "
            f"(big_m={instance.big_m} too small?), so its QUBO has no feasible state",
        )
    view = view.shifted().small_integers_as_binary().without_redundant_rows()
    cqm = build_cqm(view.model, view.objective_offset)
    with warnings.catch_warnings():
        # redundant rows are gone already; any left would only be reported, not harmful
        warnings.filterwarnings("ignore", message="Did not add constraint")
        bqm, _ = dimod.cqm_to_bqm(cqm, lagrange_multiplier=penalty)
    labels = list(bqm.variables)
    relabelled = bqm.relabel_variables({label: i for i, label in enumerate(labels)}, inplace=False)
    return Qubo(relabelled, labels, cqm, view, penalty, instance)


def paper_qubo(
    instance: Instance, penalty: float = DEFAULT_PENALTY, fixed: Mapping[str, int] | None = None
) -> Qubo:
    view = ModelView.of(build_paper_model(instance))
    if fixed:
        view = view.fixed_at(fixed, switch_off_big_m=instance.big_m)
    return build_qubo(instance, view, penalty)


def qubo_stats(qubo: Qubo) -> dict[str, Any]:
    """Sizes in the paper's Table 1 terms: variables (logical qubits), quadratic couplings and
    nonzero linear terms, with the variables split into time, order and slack bits."""
    bqm = qubo.bqm
    times = {label for *_, label in time_labels(qubo.instance)}
    kinds = [_kind(label, times, qubo.cqm) for label in qubo.labels]
    return {
        "variables": bqm.num_variables,
        "couplings": bqm.num_interactions,
        "linear_terms": sum(1 for bias in bqm.linear.values() if bias != 0),
        "time_bits": kinds.count("time"),
        "order_bits": kinds.count("order"),
        "slack_bits": kinds.count("slack"),
        "penalty": qubo.penalty,
    }


def _kind(label: Hashable, times: set[str], cqm: dimod.ConstrainedQuadraticModel) -> str:
    if isinstance(label, tuple):
        return "time"  # dimod's encoding bits: (variable, coefficient[, 'msb'])
    if label in cqm.variables:
        return "time" if label in times else "order"  # a window of length 1 is one plain bit
    return "slack"


# ----- from CQM values to a BQM state (warm starts) ---------------------------------------------
def encode_integer(value: int, upper: int) -> dict[tuple[Any, ...], int]:
    """The bits of ``value`` in dimod's ``binary_encoding`` of [0, upper] (keys without the
    variable): coefficients 1, 2, ..., 2^(n-1) and a last one, msb = upper - (2^n - 1)."""
    if not 0 <= value <= upper:
        raise ValueError(f"{value} lies outside [0, {upper}]")
    powers = upper.bit_length() - 1  # n = floor(log2(upper))
    msb = upper - ((1 << powers) - 1)
    use_msb = value > (1 << powers) - 1
    rest = value - msb if use_msb else value
    bits: dict[tuple[Any, ...], int] = {(1 << k,): (rest >> k) & 1 for k in range(powers)}
    bits[(msb, "msb")] = int(use_msb)
    return bits


def encode_values(qubo: Qubo, values: Mapping[str, float]) -> dict[int, int]:
    """The BQM bits (by integer label) of a CQM sample in shifted coordinates; slacks excluded."""
    dimod = require_dimod()
    index = qubo.index
    bits: dict[int, int] = {}
    for name in qubo.cqm.variables:
        value = round(values[name])
        if qubo.cqm.vartype(name) is dimod.BINARY:
            bits[index[name]] = value
            continue
        for key, bit in encode_integer(value, int(qubo.cqm.upper_bound(name))).items():
            bits[index[(name, *key)]] = bit
    return bits


def complete_slacks(qubo: Qubo, bits: Mapping[int, int]) -> dict[int, int]:
    """``bits`` plus the best value of every remaining (slack) bit.

    With all other bits fixed, each inequality's slack bits form their own small block of the
    BQM (they meet only each other), so each block is solved exactly by enumeration. Blocks are
    found as connected components of the free bits, which needs neither the random slack labels
    nor their order. (``bqm.fix_variables`` would do the substitution but relabels the whole
    model once per fixed variable: minutes on ``paper-21agv``.)
    """
    bqm = qubo.bqm
    free = [i for i in range(bqm.num_variables) if i not in bits]
    field = {i: bqm.get_linear(i) for i in free}
    for i in free:
        for j, bias in bqm.adj[i].items():
            if j in bits:
                field[i] += bias * bits[j]
    state = dict(bits)
    for block in _free_blocks(bqm, free, bits):
        state.update(_best_block_state(bqm, block, field))
    return state


def _free_blocks(
    bqm: dimod.BinaryQuadraticModel, free: list[int], fixed: Mapping[int, int]
) -> list[list[int]]:
    """Connected components of the BQM's graph restricted to the free bits."""
    seen: set[int] = set()
    blocks = []
    for root in free:
        if root in seen:
            continue
        seen.add(root)
        block, frontier = [root], [root]
        while frontier:
            for j in bqm.adj[frontier.pop()]:
                if j not in fixed and j not in seen:
                    seen.add(j)
                    block.append(j)
                    frontier.append(j)
        blocks.append(block)
    return blocks


def _best_block_state(
    bqm: dimod.BinaryQuadraticModel, block: list[int], field: Mapping[int, float]
) -> dict[int, int]:
    if len(block) > MAX_ENUMERATED_BLOCK:
        raise ValueError(f"a slack block of {len(block)} bits is too large to enumerate")
    states = (np.arange(1 << len(block))[:, None] >> np.arange(len(block))) & 1
    energies = states @ np.array([field[i] for i in block])
    for a, i in enumerate(block):
        for b in range(a + 1, len(block)):
            bias = bqm.adj[i].get(block[b], 0.0)
            if bias:
                energies += bias * states[:, a] * states[:, b]
    best = states[int(np.argmin(energies))]
    return {i: int(bit) for i, bit in zip(block, best, strict=True)}


def warm_state(qubo: Qubo, values: Mapping[str, float]) -> np.ndarray:
    """A full BQM state (indexed by integer label) for a sample of the paper model's variables."""
    bits = complete_slacks(qubo, encode_values(qubo, qubo.view.rewritten(values)))
    return np.array([bits[i] for i in range(len(qubo.labels))], dtype=np.int8)


# ----- from BQM samples back to timetables -------------------------------------------------------
def cqm_values(qubo: Qubo, sample: Mapping[int, int]) -> dict[str, float]:
    """The shifted CQM sample that a BQM sample (integer labels) encodes."""
    dimod = require_dimod()
    values: dict[str, float] = {}
    for i, label in enumerate(qubo.labels):
        if isinstance(label, tuple):
            # int(): samples are int8 arrays, and a bit weight of 128 or more overflows them
            values[label[0]] = values.get(label[0], 0) + label[1] * int(sample[i])
        elif label in qubo.cqm.variables:
            values[label] = int(sample[i])
    for name in qubo.cqm.variables:
        if qubo.cqm.vartype(name) is dimod.INTEGER:
            values.setdefault(name, 0)
    return values


def decode_bqm_sampleset(qubo: Qubo, sampleset: Any) -> list[DecodedSample]:
    """Timetables from a SampleSet over the QUBO's integer labels, judged by our validator; the
    "sampler flag" of a QUBO sample is dimod's check of its CQM sample against the CQM."""
    aggregated = sampleset.aggregate()
    instance = qubo.instance
    labels = time_labels(instance)
    times = np.zeros((len(aggregated), len(labels)))
    flags = np.zeros(len(aggregated), dtype=bool)
    # in record order: SampleSet.samples() sorts by energy, the occurrence counts do not
    for row, sample in enumerate(aggregated.samples(sorted_by=None)):
        shifted = cqm_values(qubo, sample)
        flags[row] = qubo.cqm.check_feasible(shifted)
        original = qubo.view.original(shifted)
        times[row] = [original[label] for *_, label in labels]
    return decode_rows(instance, times, aggregated.record.num_occurrences, flags)
