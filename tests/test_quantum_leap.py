"""dwave-cqm against local fakes of LeapHybridCQMSampler: no network, no token needed."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

dimod = pytest.importorskip("dimod")
pytest.importorskip("dwave.system")

from agv_rl.catalog import load_instance  # noqa: E402
from agv_rl.cli import main  # noqa: E402
from agv_rl.quantum.decode import decode_cqm_sampleset  # noqa: E402
from agv_rl.quantum.leap import LeapUnavailable, leap_error, timing_info  # noqa: E402
from agv_rl.solvers import solve  # noqa: E402

SAMPLESET_FILE = Path(__file__).parent / "data" / "paper-2agv.cqm-sampleset.json"
FAKE_TOKEN = "DEV-0123456789abcdef-secret"


def saved_sampleset() -> Any:
    return dimod.SampleSet.from_serializable(json.loads(SAMPLESET_FILE.read_text(encoding="utf-8")))


class FakeLeapSampler:
    """LeapHybridCQMSampler's interface: min_time_limit and sample_cqm (answers from a file,
    or from dimod's exact solver for tiny models)."""

    def __init__(self, answer: Any = None, minimum: float = 5.0) -> None:
        self.answer = answer
        self.minimum = minimum
        self.calls: list[dict[str, Any]] = []

    def min_time_limit(self, cqm: Any) -> float:
        return self.minimum

    def sample_cqm(self, cqm: Any, time_limit: float | None = None, **kwargs: Any) -> Any:
        self.calls.append({"variables": len(cqm.variables), "time_limit": time_limit, **kwargs})
        if self.answer is not None:
            assert set(self.answer.variables) == set(cqm.variables)
            return self.answer
        sampleset = dimod.ExactCQMSolver().sample_cqm(cqm)
        sampleset.info.update(run_time=5_000_000, charge_time=5_000_000, qpu_access_time=0)
        return sampleset


@pytest.fixture
def no_dwave_config(tmp_path, monkeypatch):
    """An environment where D-Wave's configuration holds no token, and connecting would fail."""
    for name in ("DWAVE_API_TOKEN", "DWAVE_CONFIG_FILE", "DWAVE_PROFILE"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.setenv("XDG_CONFIG_HOME", str(tmp_path / "config"))

    def never(**config: Any) -> None:
        raise AssertionError("the sampler was constructed although no token is configured")

    monkeypatch.setattr("dwave.system.LeapHybridCQMSampler", never)


# ----- the saved sampleset --------------------------------------------------------------------
def test_the_saved_sampleset_decodes_to_validated_timetables():
    instance = load_instance("paper-2agv")
    sampleset = saved_sampleset()
    decoded = decode_cqm_sampleset(instance, sampleset)
    assert sum(d.occurrences for d in decoded) == len(sampleset) == 32
    valid = [d for d in decoded if d.valid]
    assert valid and all(d.schedule.violations() == [] for d in valid)
    assert min(d.schedule.objective for d in valid) == pytest.approx(4.0)
    # whatever dimod's CQM check accepts, our validator accepts too (the converse can fail)
    assert all(d.valid for d in decoded if d.sampler_feasible)
    assert any(not d.valid for d in decoded)


def test_dwave_cqm_reports_the_best_valid_timetable_and_the_samples_statistics():
    fake = FakeLeapSampler(saved_sampleset())
    result = solve("paper-2agv", "dwave-cqm", sampler=fake, time_limit=1.0)
    assert result.status == "feasible" and result.objective == pytest.approx(4.0)
    assert result.schedule.violations() == []
    info = result.info
    assert info["samples"] == 32 and info["sampler_feasible_share"] == pytest.approx(8 / 32)
    assert info["feasible_share"] >= info["sampler_feasible_share"]
    assert info["objective_spread"]["min"] == pytest.approx(4.0)
    # the minimum time limit is respected, and Leap's microseconds become seconds
    assert fake.calls[0]["time_limit"] == 5.0 and info["time_limit_raised"] is True
    assert info["timing"] == {
        "run_time_s": 5.09,
        "charge_time_s": 5.0,
        "qpu_access_time_s": 0.016059,
        "problem_id": "offline-qubo-sa-paper-2agv",
    }
    assert fake.calls[0]["label"] == "agv-rl paper-2agv" and info["cqm"]["bin"] == 4


def test_dwave_cqm_without_a_valid_sample_has_no_timetable():
    from agv_rl.quantum.cqm import paper_cqm
    from agv_rl.quantum.decode import schedule_from_values

    instance = load_instance("paper-2agv")
    sampleset = saved_sampleset()
    rows = [dict(zip(sampleset.variables, row, strict=True)) for row in sampleset.record.sample]
    invalid = [row for row in rows if schedule_from_values(instance, row).violations()]
    answer = dimod.SampleSet.from_samples_cqm(invalid, paper_cqm(instance))
    result = solve(instance, "dwave-cqm", sampler=FakeLeapSampler(answer))
    # no valid sample proves nothing about the instance: unknown, not infeasible
    assert result.status == "unknown" and result.schedule is None and result.objective is None
    assert result.info["feasible_share"] == 0.0 and result.info["objective_spread"] is None


def test_dwave_cqm_warm_start_shrinks_the_cqm_and_maps_samples_back():
    instance = load_instance("paper-tiny")
    cold_fake, warm_fake = FakeLeapSampler(), FakeLeapSampler()
    cold = solve(instance, "dwave-cqm", sampler=cold_fake)
    warm = solve(instance, "dwave-cqm", sampler=warm_fake, warm_start=cold)
    assert warm_fake.calls[0]["variables"] == cold_fake.calls[0]["variables"] - 2
    assert warm.objective == pytest.approx(cold.objective) == pytest.approx(28.0)
    assert warm.info["warm_start"]["fixed_order_variables"] == 2


# ----- no token, no network ---------------------------------------------------------------------
def test_no_token_is_one_line_before_any_connection(no_dwave_config):
    with pytest.raises(LeapUnavailable, match="set DWAVE_API_TOKEN or run `dwave config create`"):
        solve("paper-2agv", "dwave-cqm")


def test_no_token_makes_the_cli_exit_2_with_one_line(no_dwave_config, capsys):
    assert main(["solve", "paper-2agv", "--solver", "dwave-cqm", "--time-limit", "5"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "DWAVE_API_TOKEN" in err


def test_a_timeout_while_connecting_is_one_line_without_the_token(monkeypatch, capsys):
    from dwave.cloud.exceptions import RequestTimeout

    monkeypatch.setenv("DWAVE_API_TOKEN", FAKE_TOKEN)

    def unreachable(**config: Any) -> None:
        raise RequestTimeout(f"timed out with token {FAKE_TOKEN}")

    monkeypatch.setattr("dwave.system.LeapHybridCQMSampler", unreachable)
    assert main(["solve", "paper-2agv", "--solver", "dwave-cqm"]) == 2
    captured = capsys.readouterr()
    assert "cannot reach D-Wave Leap (RequestTimeout)" in captured.err
    assert FAKE_TOKEN not in captured.err + captured.out


def test_failures_while_sampling_become_one_line():
    from dwave.cloud.exceptions import SolverAuthenticationError

    class Rejecting(FakeLeapSampler):
        def sample_cqm(self, cqm: Any, time_limit: float | None = None, **kwargs: Any) -> Any:
            raise SolverAuthenticationError("401")

    with pytest.raises(LeapUnavailable, match="rejected the API token"):
        solve("paper-tiny", "dwave-cqm", sampler=Rejecting())


def test_leap_errors_are_mapped_and_never_show_the_token():
    assert "no D-Wave Leap API token" in str(leap_error(ValueError("API token not defined"), None))
    odd = leap_error(RuntimeError(f"failed for {FAKE_TOKEN}\nsecond line"), FAKE_TOKEN)
    assert FAKE_TOKEN not in str(odd) and "second line" not in str(odd) and "RuntimeError" in str(odd)


def test_timing_info_converts_microseconds_and_ignores_the_rest():
    info = {"run_time": 5_230_000, "charge_time": 5_000_000, "constraint_labels": ["a"], "problem_id": "x"}
    assert timing_info(info) == {"run_time_s": 5.23, "charge_time_s": 5.0, "problem_id": "x"}
