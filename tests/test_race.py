"""The policy's search raced against Smith's rule's (agv_rl.race, ``ppo-race``)."""

import json
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.errors import InputError
from agv_rl.generators import generate
from agv_rl.proposers import ProposerSpec, propose, resolve, rollout_result
from agv_rl.race import Race, next_runner, raced_best
from agv_rl.schedule import Schedule

try:
    import torch  # noqa: F401

    RL = True
except ImportError:
    RL = False
needs_rl = pytest.mark.skipif(not RL, reason="needs the rl extra (torch, safetensors, stable-baselines3)")


@dataclass(frozen=True)
class Fake:
    """A stand-in rollout: the stream that made it, its index there, and its objective."""

    stream: int
    index: int
    objective: float

    @property
    def score(self) -> tuple[float, float]:
        return (0.0, self.objective)


def stream(number: int, objectives: list[float]):
    for index, objective in enumerate(objectives):
        yield Fake(number, index, objective)
    raise AssertionError(f"stream {number} was asked for more than its {len(objectives)} rollouts")


def test_a_race_runs_both_greedy_rollouts_then_only_the_search_whose_greedy_one_is_better():
    seen: list[Fake] = []
    best = raced_best([stream(0, [10, 8]), stream(1, [9, 12, 11, 13])], 5, each=seen.append)
    assert [(r.stream, r.index) for r in seen] == [(0, 0), (1, 0), (1, 1), (1, 2), (1, 3)]
    assert best.objective == 9  # the policy's 8 was never drawn: its greedy rollout lost
    seen.clear()
    best = raced_best([stream(0, [9, 8, 7, 6]), stream(1, [10])], 5, each=seen.append)
    assert [(r.stream, r.index) for r in seen] == [(0, 0), (1, 0), (0, 1), (0, 2), (0, 3)]
    assert best.objective == 6


def test_next_runner_takes_the_first_search_on_a_tie():
    assert next_runner([]) == 0
    assert next_runner([Fake(0, 0, 2.0)]) == 1
    assert next_runner([Fake(0, 0, 1.0), Fake(1, 0, 2.0)]) == 0
    assert next_runner([Fake(0, 0, 2.0), Fake(1, 0, 1.0)]) == 1
    assert next_runner([Fake(0, 0, 1.0), Fake(1, 0, 1.0), Fake(1, 1, 0.5)]) == 0


def test_a_race_stops_starting_rollouts_once_out_of_time_and_reports_its_progress():
    shares: list[float] = []
    calls = iter([False, True])
    best = raced_best(
        [stream(0, [3.0, 1.0]), stream(1, [2.0])],
        5,
        out_of_time=lambda: next(calls),
        progress=shares.append,
    )
    assert best.objective == 2.0  # the greedy pair ran, then time was up
    assert shares == [0.0, 0.2, 1.0]
    with pytest.raises(ValueError, match="two searches"):
        raced_best([stream(0, [1.0])], 1)


def recorded(spec: str, instance, samples: int) -> list:
    policy, max_agvs = resolve(spec)
    seen: list = []
    ProposerSpec.parse(spec).best_rollout_of(
        policy, instance, max_agvs=max_agvs or 0, samples=samples, seed=0, each=seen.append
    )
    return seen


def smith_wins_greedy():
    return generate("factory", 20, 2)  # Smith's greedy rollout 32.675, the policy's 33.2


@needs_rl
@pytest.mark.parametrize(
    ("make", "winner"), [(lambda: load_instance("paper-21agv"), 0), (smith_wins_greedy, 1)]
)
def test_a_race_makes_the_rollouts_the_two_searches_make_alone(make, winner):
    instance = make()
    alone = [recorded(spec, instance, 4) for spec in ("ppo", "rule:weighted_shortest_sampled@autoguard")]
    assert next_runner([alone[0][0], alone[1][0]]) == winner  # both ways a race can go are read
    raced = recorded("ppo-race", instance, 4)
    expected = [alone[0][0], alone[1][0], *alone[winner][1:3]]
    assert [r.actions for r in raced] == [r.actions for r in expected]
    assert [r.objective for r in raced] == [r.objective for r in expected]
    best = rollout_result(instance, "ppo-race", samples=4).checked()
    assert best.objective == min(r.objective for r in expected)
    # benchmarks/portfolio.py reads the race from the two searches' records alone: the same
    assert _portfolio_race(alone, seconds=sum(r.seconds for r in expected)) == (best.objective, winner)
    # one rollout is the policy's greedy one, as ppo's is
    assert rollout_result(instance, "ppo-race").objective == alone[0][0].objective


def _portfolio_race(alone: list[list], seconds: float) -> tuple[float, int]:
    """The race as ``benchmarks/portfolio.py`` reads it from ``alone``'s records: its best within
    ``seconds``, and the search that made most of its rollouts."""
    sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
    try:
        from portfolio import CHOOSERS, best_within
        from search_curves import Curve
    finally:
        sys.path.pop(0)
    records = [Curve(tuple(r.objective for r in runs), tuple(r.seconds for r in runs)) for runs in alone]
    found, taken = best_within(records, CHOOSERS["race"], seconds)
    return found, int(taken[1] > taken[0])


@needs_rl
def test_a_race_resolves_to_the_policy_as_ppo_reads_it_beside_smiths_rule():
    from agv_rl.policies.rule_prior import SampledSmith, WithRulePrior

    race, max_agvs = resolve("ppo-race")
    assert isinstance(race, Race) and max_agvs == resolve("ppo")[1]
    assert isinstance(race.runners[0], WithRulePrior) and isinstance(race.runners[1], SampledSmith)
    assert race.max_agvs == race.runners[0].max_agvs  # the policy's attributes are the race's
    assert ProposerSpec.parse("ppo-race") == ProposerSpec.parse("ppo-race@autoguard")
    with pytest.raises(InputError, match="Smith's rule has no learned guard"):
        ProposerSpec.parse("ppo-race@learnedguard")
    instance = load_instance("paper-12agv")
    proposal = propose("ppo-race", instance, samples=3)  # a warm start: under the ranked guard
    best = rollout_result(instance, "ppo-race@rankguard", samples=3)
    assert proposal.source == "ppo-race" and proposal.zone_orders == best.schedule.zone_orders


@needs_rl
def test_the_cli_solves_with_a_race_and_its_timetable_validates(tmp_path, capsys):
    out = tmp_path / "s.json"
    assert main(["solve", "paper-12agv", "--solver", "ppo-race", "--samples", "3", "--out", str(out)]) == 0
    schedule = Schedule.from_dict(json.loads(out.read_text()), load_instance("paper-12agv"))
    assert not schedule.violations()
    assert main(["validate", "paper-12agv", str(out)]) == 0
    capsys.readouterr()
    assert main(["solve", "paper-12agv", "--solver", "ppo-race@learnedguard"]) == 2
    error = capsys.readouterr().err.strip()
    assert (
        len(error.splitlines()) == 1
        and error.startswith("agv-rl: error: solver:")
        and "learned guard" in error
    )
