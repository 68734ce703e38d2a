"""The benchmark's bookkeeping (orchestrator/studies/bench.py) without the solvers: the time
to a tolerance is from the last crossing, the force error is the relative L2 difference of
the wall forces, speedups are against the fastest baseline at the same tolerance, and the
table quotes them."""
from __future__ import annotations

import numpy as np
import pytest

from orchestrator.studies import bench


def trace(method: str, points: list[tuple[float, float]], force: float = 1.0) -> bench.Trace:
    t = bench.Trace(method, [], {})
    for time_s, ratio in points:
        t.observe(time_s, ratio, None, lambda walls: np.full((2, 3), force))
    return t


def test_the_time_to_a_tolerance_is_from_the_last_crossing():
    """A ratio that dips below 1e-3, climbs back and falls again counts from its second
    crossing; 1e-4, crossed once, from that one; 1e-5 never."""
    t = trace("x", [(0.0, 2e-3), (1.0, 5e-4), (2.0, 2e-3), (3.0, 5e-4), (4.0, 5e-5), (5.0, 8e-5)])
    assert t.snapshots[1e-3]["time_s"] == 3.0
    assert t.snapshots[1e-4]["time_s"] == 4.0
    assert 1e-5 not in t.snapshots
    assert t.final["time_s"] == 5.0 and t.final["ratio"] == 8e-5


def test_the_force_error_is_the_relative_l2_difference_of_the_wall_forces():
    reference = {"force": np.array([[3.0, 0, 0], [0, 4.0, 0]])}
    state = {"force": np.array([[3.0, 0, 0], [0, 4.0, 1.0]])}
    assert bench.force_error(state, reference) == pytest.approx(1 / 5, rel=1e-14)


def test_speedups_are_against_the_fastest_baseline_at_the_same_tolerance():
    slow = trace("liggghts-z0.3-c0", [(0.0, 1e-2), (4.0, 5e-4), (8.0, 5e-5)])
    fast = trace("liggghts-z0.7-c3000", [(0.0, 1e-2), (2.0, 5e-4), (9.0, 8e-5)])
    pushed = trace("eq3.2", [(0.0, 1e-2), (0.5, 5e-4), (1.0, 5e-5), (2.0, 5e-6), (3.0, 5e-8)], force=1.1)
    rows = bench.records("frictionless-10k", "faceted", "shrink-0.5", [pushed, slow, fast], [slow, fast], 60.0)
    by = {(r["method"], r["tolerance"]): r for r in rows}
    assert by["eq3.2", 1e-3]["speedup_vs_baseline"] == pytest.approx(2.0 / 0.5)
    assert by["eq3.2", 1e-4]["speedup_vs_baseline"] == pytest.approx(8.0 / 1.0)
    assert by["eq3.2", 1e-5]["speedup_vs_baseline"] is None         # no baseline got there
    assert by["liggghts-z0.3-c0", 1e-5]["reached"] is False
    assert by["eq3.2", 1e-3]["reference"] == "eq3.2" and by["eq3.2", 1e-3]["force_error"] == 0.0
    assert by["liggghts-z0.3-c0", 1e-3]["force_error"] == pytest.approx(0.1 / 1.1)
    assert bench.sweep_best([slow, fast]) == (0.3, 0.0)              # the faster to 1e-4, the tightest both reached
    lines = bench.table({"runs": rows}).splitlines()
    row = next(line for line in lines if "| eq3.2 |" in line)
    assert "| 0.5 s | 1 s | 2 s | 4 / 8 / – |" in row
    assert "not in 60 s" in next(line for line in lines if "| liggghts-z0.3-c0 |" in line)
