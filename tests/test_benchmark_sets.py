"""The benchmarks' held-out sets: each family draws instances from seeds of its own."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parents[1] / "benchmarks"))
try:
    from learning import (
        AISLES_SEED,
        LOOP_SEED,
        add_family_arguments,
        chosen_families,
        criterion,
        family_instances,
    )
finally:
    sys.path.pop(0)


def test_held_out_families_draw_seeds_of_their_own_and_the_loop_set_is_unchanged():
    aisles = family_instances("aisles", 3, (20, 30), 1.0, 0)
    assert [inst.name.split("-")[2] for inst in aisles] == [f"seed{AISLES_SEED + i}" for i in range(3)]
    assert all(inst.name.startswith("aisles-") and 20 <= len(inst.agvs) <= 30 for inst in aisles)
    # the loop set every earlier stop read: the same instances (the first three, by name)
    loops = family_instances("loop", 3, (20, 100), 1.0, 0)
    assert [inst.name for inst in loops] == [
        f"loop-{agvs}agv-seed{LOOP_SEED + i}-slack1" for i, agvs in enumerate((62, 92, 100))
    ]
    # the same sizes for either family: both are drawn by the same seeded generator
    assert [len(inst.agvs) for inst in family_instances("aisles", 3, (20, 100), 1.0, 0)] == [62, 92, 100]
    with pytest.raises(KeyError):
        family_instances("factory", 1, (20, 30), 1.0, 0)  # its held-out set is learning.py's generated one


def test_the_family_options_pick_each_familys_set_and_default_to_none_but_the_loops_asked_for():
    parser = argparse.ArgumentParser()
    parser.add_argument("--window-slack", type=float, default=1.0)
    parser.add_argument("--seed", type=int, default=0)
    add_family_arguments(parser, loop_instances=2)
    families = chosen_families(parser.parse_args([]))
    assert families["aisles"] == [] and families["loop"] == family_instances("loop", 2, (20, 100), 1.0, 0)
    families = chosen_families(
        parser.parse_args(["--loop-instances", "0", "--aisles-instances", "2", "--aisles-agvs", "20", "30"])
    )
    assert families["loop"] == [] and families["aisles"] == family_instances("aisles", 2, (20, 30), 1.0, 0)


def test_the_gap_criterion_reads_the_share_closed_and_says_when_there_is_no_gap():
    row = {"objectives": {"ppo": 10.2}, "best_guarded": 10.4, "best_known": 10.0}
    assert "closes 50% of the gap (half needed: met; 1 instances)" in criterion([row], "ppo")
    assert "not met" in criterion([dict(row, objectives={"ppo": 10.3})], "ppo")
    tied = {"objectives": {"ppo": 10.0}, "best_guarded": 10.0, "best_known": 10.0}
    assert "no gap to close (half needed: met" in criterion([tied], "ppo")
