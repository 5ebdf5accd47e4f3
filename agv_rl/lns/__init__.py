"""Large-neighbourhood search around a proposer's timetable (see :mod:`agv_rl.lns.search`)."""

from agv_rl.lns.neighbourhoods import KINDS
from agv_rl.lns.search import solve_lns

__all__ = ["KINDS", "solve_lns"]
