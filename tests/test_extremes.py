"""``make extremes``' fast subset (orchestrator.extremes): three of its cases, each an
ordinary CLI run of the short elbow (8 mm in 4 increments). Every case completes with its
energy-balance residual under the bound, or stops with a named cause; no NaN, no
traceback. About 4 minutes."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from orchestrator import extremes
from orchestrator.case import Limits

SUBSET = ["default", "kn=2e4", "kn=2e7,fixed-timestep"]


@pytest.fixture(scope="module")
def table(tmp_path_factory):
    out = tmp_path_factory.mktemp("extremes")
    rows = extremes.run_all(out, SUBSET, time_limit=900)
    extremes.report(rows, out)
    return {r["label"]: r for r in rows}, out


def test_each_case_completes_in_bounds_or_stops_with_a_named_cause(table):
    rows, _ = table
    assert list(rows) == SUBSET
    bound = Limits().energy_residual
    for label, r in rows.items():
        assert "Traceback" not in (Path(r["run"]) / "run.log").read_text(), label
        if r["completed"]:
            assert r["increments"] == 4 and r["stroke_mm"] == pytest.approx(8.0)
            for key in extremes.THRESHOLDS:
                assert math.isfinite(r[key]), (label, key)
            assert r["energy_residual"] <= bound, label
            assert r["punch_work_J"] > 0 and r["forming_force_N"] > 0
        else:
            assert r["cause"], label
    assert rows["default"]["completed"]
    assert rows["default"]["grades"]["energy_residual"] in ("green", "amber")


def test_a_time_step_above_critical_is_refused_before_anything_runs(table):
    """kn × 100 with the base's time step: the case check names the field and the limit."""
    r = table[0]["kn=2e7,fixed-timestep"]
    assert not r["completed"] and r["status"] is None          # no summary: the run never started
    assert "dem.timestep" in r["cause"] and "above the critical step" in r["cause"]


def test_results_json_and_the_table_are_written(table):
    rows, out = table
    results = json.loads((out / "results.json").read_text())
    assert [c["label"] for c in results["cases"]] == SUBSET
    assert set(results["thresholds"]) == set(extremes.THRESHOLDS)
    assert (out / "extremes.png").stat().st_size > 10_000
