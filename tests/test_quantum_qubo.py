"""The paper's QUBO (sizes against its Table 1), warm states, and qubo-sa / qubo-tabu."""

from __future__ import annotations

import pytest

dimod = pytest.importorskip("dimod")
pytest.importorskip("dwave.samplers")

import numpy as np  # noqa: E402

from agv_rl.catalog import bundled_names, load_instance, reference  # noqa: E402
from agv_rl.errors import InputError, OrdersInfeasible  # noqa: E402
from agv_rl.quantum.annealing import warm_beta_range  # noqa: E402
from agv_rl.quantum.qubo import (  # noqa: E402
    cqm_values,
    decode_bqm_sampleset,
    encode_integer,
    paper_qubo,
    qubo_stats,
    warm_state,
)
from agv_rl.quantum.warm import prepare_warm_start  # noqa: E402
from agv_rl.solvers import solve  # noqa: E402

# the optimal orders of paper-2agv (objective 4.0, the paper's CPLEX value)
ORDERS_2AGV = {"s0": [1], "s1": [0, 1], "s2": [0, 1], "s3": [0]}
TABLE_1 = [name for name in bundled_names() if "qubo" in reference(name)]


@pytest.mark.parametrize(
    "name", [n for n in TABLE_1 if n not in ("paper-12agv", "paper-15agv", "paper-21agv")]
)
def test_qubo_sizes_equal_the_papers_table_1(name):
    stats = qubo_stats(paper_qubo(load_instance(name)))
    published = reference(name)["qubo"]
    assert (stats["variables"], stats["couplings"]) == (published["variables"], published["couplings"])
    # every bit keeps a nonzero linear term in our BQM; the paper counts a few fewer "fields"
    assert stats["linear_terms"] == stats["variables"] >= published["linear_fields"]


@pytest.mark.slow
@pytest.mark.parametrize("name", ["paper-12agv", "paper-15agv", "paper-21agv"])
def test_large_qubo_sizes_equal_the_papers_table_1(name):
    stats = qubo_stats(paper_qubo(load_instance(name)))
    published = reference(name)["qubo"]
    assert (stats["variables"], stats["couplings"]) == (published["variables"], published["couplings"])


def test_qubo_splits_its_bits_into_times_orders_and_slacks():
    stats = qubo_stats(paper_qubo(load_instance("paper-2agv")))
    # 12 times in [0, 10]: 4 bits each; 4 order bits; the rest are the inequalities' slacks
    assert (stats["time_bits"], stats["order_bits"], stats["slack_bits"]) == (48, 4, 70)
    tiny = qubo_stats(paper_qubo(load_instance("paper-tiny")))
    assert tiny["time_bits"] == 8  # a window of length 1: one plain bit per time


@pytest.mark.parametrize("upper", [2, 3, 5, 7, 8, 10, 40, 90])
def test_integer_encoding_matches_dimods_binary_encoding(upper):
    encoding = dimod.generators.binary_encoding("t", upper)
    for value in range(upper + 1):
        bits = {("t", *key): bit for key, bit in encode_integer(value, upper).items()}
        assert set(bits) == set(encoding.variables)
        assert encoding.energy(bits) == value


@pytest.mark.parametrize("name", ["paper-tiny", "paper-2agv", "paper-4agv"])
def test_warm_state_has_the_timetables_energy_and_decodes_back(name):
    instance = load_instance(name)
    schedule = solve(instance, "dimod-exact").schedule if name == "paper-tiny" else None
    source = schedule if schedule is not None else solve(instance, "cpsat", time_limit=5, workers=1)
    warm = prepare_warm_start(instance, source, fix_share=0.0)
    qubo = paper_qubo(instance)
    state = warm_state(qubo, warm.values)
    # a feasible sample pays no penalty: its energy is the objective itself
    assert qubo.bqm.energy((state, range(len(state)))) == pytest.approx(warm.schedule.objective)
    sampleset = dimod.SampleSet.from_samples_bqm((state[None, :], range(len(state))), qubo.bqm)
    (decoded,) = decode_bqm_sampleset(qubo, sampleset)
    assert decoded.valid and decoded.sampler_feasible
    assert decoded.schedule.enter == warm.schedule.enter and decoded.schedule.leave == warm.schedule.leave


def test_decoding_goes_by_label_not_by_column_order():
    instance = load_instance("paper-2agv")
    qubo = paper_qubo(instance)
    warm = prepare_warm_start(instance, ORDERS_2AGV, fix_share=0.0)
    state = warm_state(qubo, warm.values)
    order = np.random.default_rng(0).permutation(len(state))
    shuffled = dimod.SampleSet.from_samples((state[order][None, :], order.tolist()), "BINARY", [0.0])
    (decoded,) = decode_bqm_sampleset(qubo, shuffled)
    assert decoded.valid and decoded.schedule.objective == pytest.approx(4.0)
    assert cqm_values(qubo, dict(enumerate(state)))["before[0,1,s1]"] == 1


def test_fixing_all_orders_leaves_the_timing_part():
    instance = load_instance("paper-2agv")
    warm = prepare_warm_start(instance, ORDERS_2AGV)
    qubo = paper_qubo(instance, fixed=warm.fixed)
    stats = qubo_stats(qubo)
    assert stats["order_bits"] == 0 and stats["variables"] < reference("paper-2agv")["qubo"]["variables"]


def test_unusable_warm_starts_are_one_line_errors():
    instance = load_instance("paper-2agv")
    with pytest.raises(OrdersInfeasible, match="overtaking"):
        prepare_warm_start(instance, {"s0": [1], "s1": [0, 1], "s2": [1, 0], "s3": [0]})
    with pytest.raises(InputError, match="fix_share"):
        prepare_warm_start(instance, ORDERS_2AGV, fix_share=1.5)
    with pytest.raises(InputError, match="warm_start"):
        prepare_warm_start(instance, 42)


# ----- samplers -----------------------------------------------------------------------------------
def test_cold_simulated_annealing_finds_a_valid_timetable_on_paper_2agv():
    result = solve("paper-2agv", "qubo-sa", num_reads=32, seed=1)
    assert result.status == "feasible" and result.schedule.violations() == []
    assert result.objective >= 4.0 - 1e-9
    info = result.info
    assert info["samples"] == 32 and 0 < info["feasible_share"] < 1
    assert info["qubo"]["variables"] == 122 and info["warm_start"] is None


def test_warm_simulated_annealing_reaches_the_published_objective():
    cold = solve("paper-2agv", "qubo-sa", num_reads=32, seed=1)
    # orders of the cold run's best timetable, all fixed: the anneal works on the times alone
    warm = solve("paper-2agv", "qubo-sa", num_reads=16, seed=2, warm_start=cold)
    assert warm.objective == pytest.approx(reference("paper-2agv")["dwave_cqm"]["min_best_objective"])
    assert warm.info["feasible_share"] == 1.0
    assert warm.info["warm_start"]["source"] == "result of qubo-sa"
    spread = warm.info["objective_spread"]
    assert spread["median"] == pytest.approx(4.0) and sum(spread["histogram"]["counts"]) == 16


def test_a_single_objective_keeps_its_value_as_histogram_edges():
    from agv_rl.quantum.decode import objective_spread

    assert objective_spread([4.0], [16])["histogram"] == {"edges": [4.0, 4.0], "counts": [16]}
    spread = objective_spread([4.0, 4.1], [15, 1])  # weights follow their objectives
    assert spread["histogram"]["counts"] == [15, 1] and spread["median"] == 4.0


def test_a_low_temperature_anneal_keeps_a_warm_start_that_nothing_fixes():
    warm = solve("paper-2agv", "qubo-sa", num_reads=16, seed=3, warm_start=ORDERS_2AGV, fix_share=0.0)
    assert warm.objective == pytest.approx(4.0) and warm.info["feasible_share"] == 1.0
    assert warm.info["qubo"]["order_bits"] == 4  # the orders stayed free
    # dwave-samplers' own (hot) beta range melts the same start
    melted = solve(
        "paper-2agv",
        "qubo-sa",
        num_reads=16,
        seed=3,
        warm_start=ORDERS_2AGV,
        fix_share=0.0,
        beta_range=(0.01, 1.6),
    )
    assert melted.info["feasible_share"] < 1.0


def test_the_warm_beta_range_keeps_a_warm_state_that_a_hotter_start_melts():
    from dwave.samplers import SimulatedAnnealingSampler

    instance = load_instance("paper-2agv")
    qubo = paper_qubo(instance)
    state = warm_state(qubo, prepare_warm_start(instance, ORDERS_2AGV, fix_share=0.0).values)
    warm_energy = qubo.bqm.energy(dict(enumerate(state.tolist())))
    hot, cold = warm_beta_range(qubo, num_sweeps=200)
    assert hot < cold

    def kept(beta_range: tuple[float, float]) -> float:
        starts = (np.tile(state, (32, 1)), list(range(len(state))))
        sampleset = SimulatedAnnealingSampler().sample(
            qubo.bqm, initial_states=starts, num_reads=32, num_sweeps=200, beta_range=beta_range, seed=0
        )
        return float(np.mean(sampleset.record.energy <= warm_energy + 1e-9))

    assert kept((hot, cold)) == 1.0  # every read ends at the warm timetable or better
    assert kept((hot / 20, cold)) < 0.5  # starting 20x hotter crosses the penalty walls


def test_every_feasible_state_is_a_strict_local_minimum():
    # why a warm start is either kept or lost: no single flip leads to another feasible state
    instance = load_instance("paper-2agv")
    qubo = paper_qubo(instance)
    state = warm_state(qubo, prepare_warm_start(instance, ORDERS_2AGV, fix_share=0.0).values)
    sample = dict(enumerate(state.tolist()))
    energy = qubo.bqm.energy(sample)
    gaps = [qubo.bqm.energy({**sample, i: 1 - bit}) - energy for i, bit in sample.items()]
    assert min(gaps) >= qubo.penalty - 1.0  # penalty minus at most the objective's change


def test_simulated_annealing_time_limit_runs_more_batches():
    result = solve("paper-tiny", "qubo-sa", num_reads=4, num_sweeps=100, seed=0, time_limit=0.3)
    assert result.info["parameters"]["num_reads"] > 4 and result.info["samples"] > 4


def test_tabu_search_runs_cold_and_keeps_a_warm_start():
    cold = solve("paper-4agv", "qubo-tabu", num_reads=4, time_limit=0.2, seed=1)
    assert cold.info["samples"] == 4 and cold.info["parameters"]["timeout_ms_per_read"] == 50
    # 0.2 s of cold tabu finds no valid timetable on paper-4agv; started from CP-SAT's orders
    # (which reach tabu intact: the BQM has integer labels) it returns their optimum
    optimum = solve("paper-4agv", "cpsat", time_limit=5, workers=1)
    warm = solve(
        "paper-4agv", "qubo-tabu", num_reads=4, time_limit=0.2, seed=1, warm_start=optimum, fix_share=0.0
    )
    assert warm.objective == pytest.approx(optimum.objective) and warm.info["feasible_share"] == 1.0
    assert "reason" not in warm.info


def test_tabu_says_why_it_found_nothing_and_uses_its_time(capsys):
    from agv_rl.cli import main
    from agv_rl.quantum.annealing import DEFAULT_TABU_TIME_LIMIT

    assert DEFAULT_TABU_TIME_LIMIT == 10.0  # the time `agv-rl solve` promises by default
    code = main(["solve", "paper-4agv", "--solver", "qubo-tabu", "--time-limit", "0.2", "--seed", "1"])
    out = capsys.readouterr().out
    if code == 0:
        pytest.skip("this tabu run found a valid timetable; nothing to explain")
    assert code == 1
    line = next(line for line in out.splitlines() if "no timetable found" in line)
    assert line.startswith("  no timetable found: 8 tabu reads of 0.025 s each (")
    assert "no sample that keeps every constraint" in line and "--warm-start" in line


def test_polish_ends_every_read_in_a_local_minimum():
    from dwave.samplers import SimulatedAnnealingSampler

    from agv_rl.quantum.annealing import steepest_descent

    qubo = paper_qubo(load_instance("paper-2agv"))
    rough = SimulatedAnnealingSampler().sample(qubo.bqm, num_reads=4, num_sweeps=5, seed=4)
    polished = steepest_descent(qubo, rough)
    assert polished.record.energy.max() <= rough.record.energy.max()
    for sample, energy in polished.data(["sample", "energy"]):
        for flip in list(sample)[::9]:
            assert qubo.bqm.energy({**sample, flip: 1 - sample[flip]}) >= energy - 1e-9
    result = solve("paper-2agv", "qubo-sa", num_reads=8, num_sweeps=50, seed=4, polish=True)
    assert result.info["parameters"]["polish"] is True


def test_unknown_options_are_refused():
    with pytest.raises(InputError, match="not an option of solver qubo-sa"):
        solve("paper-2agv", "qubo-sa", workers=2)


def test_fixed_orders_switch_their_big_m_rows_off():
    # M = 4 is too small: AGV 1 passing b first (leaving at 2, AGV 0 arriving at 5) breaks
    # exclusive[0,1,b] = enter[1,b] + 4*before[1,0,b] - leave[0,b] >= 0, a valid timetable cut
    from tests.conftest import agv, lane, make_instance

    instance = make_instance(
        [lane("a", "b", length=3)], [agv(0, ["a", "b"]), agv(1, ["b"])], d_max=3, big_m=4
    )
    orders = {"a": [0], "b": [1, 0]}
    warm = prepare_warm_start(instance, orders)
    assert warm.describe()["rows_cut_by_big_m"] == 1 and warm.schedule.violations() == []
    fixed = solve(instance, "qubo-sa", num_reads=8, seed=0, warm_start=orders)
    assert fixed.info["feasible_share"] == 1.0 and fixed.objective == pytest.approx(warm.schedule.objective)
    exact = solve(instance, "dimod-exact", warm_start=orders)
    assert exact.objective == pytest.approx(warm.schedule.objective)
    # with the orders left free the big-M row stays in the QUBO, and the start pays for it
    free = prepare_warm_start(instance, orders, fix_share=0.0)
    qubo = paper_qubo(instance)
    state = warm_state(qubo, free.values)
    assert qubo.bqm.energy((state, range(len(state)))) > warm.schedule.objective + 1

    # with M = 2 that row can hold for no times at all: a one-line error, not dimod's ValueError
    hopeless = make_instance(
        [lane("a", "b", length=3)], [agv(0, ["a", "b"]), agv(1, ["b"])], d_max=3, big_m=2
    )
    with pytest.raises(InputError, match=r"row exclusive\[0,1,b\] of the paper model can never hold"):
        paper_qubo(hopeless)


def test_repeated_samples_keep_their_own_counts():
    # aggregation must not pair counts with energy-sorted samples (SampleSet.samples() sorts)
    instance = load_instance("paper-2agv")
    qubo = paper_qubo(instance)
    good = warm_state(qubo, prepare_warm_start(instance, ORDERS_2AGV, fix_share=0.0).values)
    bad = np.zeros_like(good)
    rows = np.stack([bad, good, good, good])
    sampleset = dimod.SampleSet.from_samples_bqm((rows, range(len(good))), qubo.bqm)
    decoded = decode_bqm_sampleset(qubo, sampleset)
    assert sorted((d.valid, d.occurrences) for d in decoded) == [(False, 1), (True, 3)]
