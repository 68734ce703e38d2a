"""The benchmark's bookkeeping (orchestrator/studies/bench.py) without the solvers: the time to a
tolerance is from the last crossing, the force error over the union of contacts, the
speedups against the baseline run and the table that quotes them."""
from __future__ import annotations

import math
from types import SimpleNamespace

import numpy as np
import pytest

from orchestrator.studies import bench


def snap(pairs: dict, piston: float) -> dict:
    return {"keys": np.array(list(pairs), dtype=int).reshape(-1, 2), "fn": np.array(list(pairs.values()), float),
            "piston": piston}


def test_the_time_to_a_tolerance_is_from_the_last_crossing():
    """A ratio that dips below 1e-2, climbs back and falls again counts from its second
    crossing; 1e-3, crossed once, from that one."""
    run = bench.Run.__new__(bench.Run)
    run.trace, run.snapshots, run.final = [], {}, None
    run.snapshot = lambda pairs, walls: snap({(0, 1): 1.0}, 1.0)
    for t, ratio in [(0.0, 2e-2), (1.0, 5e-3), (2.0, 2e-2), (3.0, 5e-3), (4.0, 5e-4), (5.0, 8e-4)]:
        run.observe(t, ratio, None, None)
    assert run.snapshots[1e-2]["time_s"] == 3.0
    assert run.snapshots[1e-3]["time_s"] == 4.0
    assert 1e-4 not in run.snapshots
    assert run.final["time_s"] == 5.0 and run.final["ratio"] == 8e-4


def test_the_force_error_covers_contacts_made_and_lost():
    """Pairs of the reference only, or of the state only, count with force 0 on the other side."""
    ref = snap({(0, 1): 2.0, (1, 2): 1.0}, 10.0)
    state = snap({(0, 1): 2.0, (2, 3): 1.0}, 9.0)
    pairs, piston = bench.force_error(state, ref)
    assert pairs == pytest.approx(math.sqrt(2) / math.sqrt(5), rel=1e-14)
    assert piston == pytest.approx(0.1, rel=1e-14)


def fake_run(method: str, reached: dict, final_ratio: float) -> SimpleNamespace:
    return SimpleNamespace(method=method, trace=[(0.0, 1e-1)], mean_overlap=2e-6, increment=1e-6,
                           snapshots={tol: {"time_s": t, **snap({(0, 1): 1.0}, 1.0)} for tol, t in reached.items()},
                           final={"time_s": 9.0, "ratio": final_ratio, **snap({(0, 1): 1.0}, 1.0)})


def test_speedups_are_against_the_baseline_of_the_same_packing_and_tolerance():
    results = {"runs": [], "sizes": {}, "profiles": []}
    base = fake_run("liggghts", {1e-2: 1.0, 1e-3: 4.0}, 5e-4)
    accelerated = fake_run("eq3.2", {1e-2: 0.5, 1e-3: 1.0, 1e-4: 2.0}, 5e-5)
    bench.record(results, "frictionless", 2000, [base, accelerated], budget=120.0)
    by = {(r["method"], r["tolerance"]): r for r in results["runs"]}
    assert by["eq3.2", 1e-2]["speedup_vs_baseline"] == pytest.approx(2.0)
    assert by["eq3.2", 1e-3]["speedup_vs_baseline"] == pytest.approx(4.0)
    assert by["eq3.2", 1e-4]["speedup_vs_baseline"] is None       # the baseline never got there
    assert by["liggghts", 1e-4]["reached"] is False
    assert results["sizes"]["frictionless 2000"]["reference"] == "eq3.2"
    lines = bench.table(results).splitlines()
    row = next(line for line in lines if "| eq3.2 |" in line)
    assert "| 0.5 s | 1 s | 2 s | 2 / 4 / – |" in row
    assert "not in 120 s" in next(line for line in lines if "| liggghts |" in line)
