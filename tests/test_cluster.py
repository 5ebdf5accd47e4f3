"""Ray at the edges: evaluate --ray, imitation labels on Ray, and a two-trial sweep.

One local Ray (2 CPUs) serves the whole module; every test runs under an alarm, and Ray's
waits are bounded, so that nothing here can hang the suite.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from agv_rl.catalog import load_instance
from agv_rl.cli import main
from agv_rl.cluster import RayExecutor, executor_for
from agv_rl.errors import InputError, MissingDependency

ray = pytest.importorskip("ray")

TWO_PAPER = "paper-4agv,paper-7agv"


@pytest.fixture
def alarm():
    """Fail a test that runs past its limit instead of hanging (POSIX alarm)."""

    def expire(signum, frame):
        raise TimeoutError("test ran past its limit")

    previous = signal.signal(signal.SIGALRM, expire)

    def arm(seconds: int) -> None:
        signal.alarm(seconds)

    yield arm
    signal.alarm(0)
    signal.signal(signal.SIGALRM, previous)


@pytest.fixture(scope="module")
def local_ray():
    ray.init(num_cpus=2, include_dashboard=False, logging_level="WARNING")
    yield ray
    ray.shutdown()


def _records(folder: Path) -> list[dict]:
    return json.loads((folder / "results.json").read_text())


def _key(record: dict) -> tuple:
    return record["instance"], record["method"], record["repeat"]


def test_bad_addresses_are_one_line_errors():
    with pytest.raises(InputError, match="--ray: use local, auto"):
        RayExecutor("not an address")


def test_without_ray_the_error_says_what_to_install(monkeypatch):
    if ray.is_initialized():
        pytest.skip("Ray is already imported and running in this process")
    monkeypatch.setitem(sys.modules, "ray", None)
    with pytest.raises(MissingDependency, match=r"pip install 'agv-rl\[cluster\]'"), executor_for("local"):
        pass


def test_deterministic_time_is_refused_for_wall_clock_warm_starts(tmp_path, capsys):
    args = ["evaluate", "--instances", "paper-4agv", "--methods", "rule:fcfs+lns"]
    assert main([*args, "--deterministic-time", "1", "--out", str(tmp_path)]) == 2
    assert "deterministic_time" in capsys.readouterr().err


def test_the_local_executor_keeps_item_order():
    with executor_for(None) as executor:
        assert list(executor.map(str, [3, 1, 2])) == [(0, "3"), (1, "1"), (2, "2")]


def test_a_record_reserves_its_solver_workers_and_a_rollout_one_cpu():
    from agv_rl.evaluation import Method, RecordTask

    instance = load_instance("paper-4agv")
    cpus = {
        name: RecordTask(instance, Method.parse(name), 0, 1.0, 3, 0, 1).cpus
        for name in ("cold", "rule:fcfs", "rule:fcfs+hint")
    }
    assert cpus == {"cold": 3, "rule:fcfs": 1, "rule:fcfs+hint": 3}


def test_the_shipped_sweeps_parse():
    from training.sweep import load_sweep

    for path in sorted(Path("training/configs/sweeps").glob("*.toml")):
        sweep = load_sweep(path)
        assert sweep.trials() >= 1 and sweep.bundle.suffix == ".safetensors"


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ('[sweep.grid]\n"ppo.learnig_rate" = [0.1]', "sweep: ppo.learnig_rate"),
        ("[sweep.grid]\nseed = []", "sweep.grid.seed"),
        ('[sweep.sample]\n"ppo.ent_coef" = { normal = [0, 1] }', "sweep.sample.ppo.ent_coef"),
        ("[sweep.grid]\nn_envs = [0]", "n_envs"),
        ("[sweep.grid]\nseed = [0]\n[sweep.extra]", "sweep.extra"),
    ],
)
def test_bad_sweeps_name_the_field(tmp_path, table, field):
    from training.sweep import load_sweep

    path = tmp_path / "sweep.toml"
    path.write_text(f'[sweep]\nbundle = "b.safetensors"\n{table}\n')
    with pytest.raises(InputError) as caught:
        load_sweep(path)
    assert caught.value.field == field


@pytest.mark.slow
def test_evaluate_on_ray_gives_the_local_records(local_ray, alarm, tmp_path):
    alarm(240)
    # one worker and a deterministic budget: CP-SAT's objectives cannot depend on timing
    common = ["evaluate", "--instances", TWO_PAPER, "--methods", "cold,rule:fcfs", "--repeats", "2"]
    common += ["--workers", "1", "--time-limit", "60", "--deterministic-time", "0.5", "--quiet"]
    assert main([*common, "--no-plot", "--out", str(tmp_path / "local")]) == 0
    assert main([*common, "--ray", "local", "--out", str(tmp_path / "ray")]) == 0
    local, remote = _records(tmp_path / "local"), _records(tmp_path / "ray")
    assert [_key(r) for r in remote] == [_key(r) for r in local]  # same records, same order
    assert len(local) == 2 * 2 * 2
    for here, there in zip(local, remote, strict=True):
        assert set(here) == set(there)
        assert (here["status"], here["objective"]) == (there["status"], there["objective"])
    for name in ("results.json", "table.md", "objective_over_time.png"):
        assert (tmp_path / "ray" / name).stat().st_size > 0
    assert local_ray.is_initialized()  # a Ray that was already up is left running for others


@pytest.mark.slow
def test_ray_records_arrive_as_they_finish(local_ray, alarm):
    alarm(60)
    # task functions are shipped by reference, so they must be importable (not from tests/)
    order = [index for index, _ in RayExecutor().map(subprocess.call, [["sleep", "4"], ["true"]], cpus=1)]
    assert order == [1, 0]  # the short task came back first, with its index


@pytest.mark.slow
def test_an_input_error_inside_a_task_reads_as_locally(local_ray, alarm):
    alarm(60)
    with pytest.raises(InputError, match="instance: is neither a bundled name"):
        list(RayExecutor().map(load_instance, ["no-such-instance"], cpus=1))


@pytest.mark.slow
def test_a_task_needing_more_cpus_than_ray_has_is_refused_not_left_waiting(local_ray, alarm):
    alarm(30)
    with pytest.raises(InputError, match="--workers"):
        list(RayExecutor().map(subprocess.call, [["true"]], cpus=3))


@pytest.mark.slow
def test_imitation_labels_on_ray_equal_the_local_ones(local_ray, alarm):
    alarm(240)
    np = pytest.importorskip("numpy")
    from training.config import load_config
    from training.imitation import collect

    config = load_config("training/configs/tiny.toml")
    settings = dataclasses.replace(config.imitation, instances=3, time_limit=60.0, deterministic_time=0.5)
    config = dataclasses.replace(config, imitation=settings)
    here = collect(config, log=None)
    there = collect(
        dataclasses.replace(config, imitation=dataclasses.replace(settings, ray="local")), log=None
    )
    assert here.instances == there.instances > 0
    assert np.array_equal(here.actions, there.actions)
    assert here.observations.keys() == there.observations.keys()
    for key in here.observations:
        assert np.array_equal(here.observations[key], there.observations[key])


@pytest.mark.slow
def test_look_ahead_value_labels_on_ray_equal_the_local_ones(local_ray, alarm):
    alarm(240)
    np = pytest.importorskip("numpy")
    from training.config import config_from_dict
    from training.imitation import collect

    table = {
        "init_bundle": "agv_rl/data/policies/zone-order-ppo.safetensors",
        "curriculum": [{"family": "factory", "min_agvs": 8, "max_agvs": 10, "window_slack": 1.0}],
        "imitation": {
            "instances": 2,
            "expert": "look_ahead_values",
            "expert_prior": 4.0,
            "value_finishers": 1,
        },
    }
    here = collect(config_from_dict(table), log=None)
    table["imitation"]["ray"] = "local"
    there = collect(config_from_dict(table), log=None)
    assert here.instances == there.instances == 2 and len(here) > 0
    assert np.array_equal(here.best_sets, there.best_sets) and np.array_equal(here.priors, there.priors)
    for key in here.observations:
        assert np.array_equal(here.observations[key], there.observations[key])


@pytest.mark.slow
def test_a_two_trial_sweep_writes_a_loadable_bundle(local_ray, alarm, tmp_path, capsys):
    alarm(400)
    from agv_rl.policies.ppo import load_bundle

    text = Path("training/configs/sweeps/tiny.toml").read_text()
    text = text.replace(
        '"runs/sweep-tiny/policy.safetensors"', json.dumps(str(tmp_path / "best.safetensors"))
    )
    text = text.replace('"runs/sweeps"', json.dumps(str(tmp_path / "tune")))
    sweep_file = tmp_path / "sweep.toml"
    sweep_file.write_text(text)
    assert main(["sweep", "--config", str(sweep_file), "--quiet"]) == 0
    policy = load_bundle(tmp_path / "best.safetensors")
    summary = json.loads((tmp_path / "tune" / "tiny-sweep" / "sweep.json").read_text())
    assert len(summary["trials"]) == 2 and {t["overrides"]["seed"] for t in summary["trials"]} == {0, 1}
    scores = [t["best_mean_ratio"] for t in summary["trials"]]
    assert summary["best"]["best_mean_ratio"] == min(scores)
    assert policy.metadata["evaluation"]["mean_ratio"] == pytest.approx(min(scores))
    assert "policy bundle written to" in capsys.readouterr().out
    # a second run on the same experiment wants --resume rather than overwriting it
    assert main(["sweep", "--config", str(sweep_file), "--quiet"]) == 2


class _FakeTune:
    """Stands in for Tune inside one trial: keeps every reported checkpoint, hands one back."""

    def __init__(self, keep: Path, checkpoint=None) -> None:
        self.keep, self.checkpoint, self.reports = keep, checkpoint, []

    def get_context(self):
        return type("Context", (), {"get_trial_id": staticmethod(lambda: "trial-0")})()

    def get_checkpoint(self):
        return self.checkpoint

    def report(self, metrics, checkpoint):
        kept = self.keep / f"checkpoint-{len(self.reports)}"
        shutil.copytree(checkpoint.path, kept)
        self.reports.append((dict(metrics), kept))


@pytest.mark.slow
def test_a_trial_resumed_from_its_checkpoint_goes_on_where_it_stopped(alarm, tmp_path, monkeypatch):
    alarm(240)
    from ray import tune

    from training.sweep import load_sweep, run_trial

    sweep = load_sweep("training/configs/sweeps/tiny.toml")
    base = {**sweep.base, "total_timesteps": 192}
    params = {"seed": 0, "ppo.learning_rate": 3e-4}

    def run(fake: _FakeTune) -> list[dict]:
        for name in ("get_context", "get_checkpoint", "report"):
            monkeypatch.setattr(tune, name, getattr(fake, name))
        run_trial(params, base=base, experiment=str(tmp_path / "experiment"))
        return [metrics for metrics, _ in fake.reports]

    first = _FakeTune(tmp_path)
    full = run(first)
    assert [m["steps"] for m in full][-1] >= 192
    stopped_metrics, stopped_at = first.reports[0]  # as if the trial died after its first report
    resumed = run(_FakeTune(tmp_path / "resumed", tune.Checkpoint.from_directory(str(stopped_at))))
    steps = [m["steps"] for m in resumed]
    assert min(steps) > stopped_metrics["steps"] and max(steps) >= 192  # went on, did not restart
    assert resumed[0]["best_mean_ratio"] <= stopped_metrics["best_mean_ratio"]  # the best is kept
    assert (tmp_path / "experiment" / "trials" / "trial-0" / "best.safetensors").exists()
