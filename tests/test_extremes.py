"""``make extremes``' fast subset (orchestrator.studies.extremes): three of its cases, each an
ordinary CLI run of the short elbow (8 mm in 4 increments). Every case completes with its
energy-balance residual under the bound, or stops with a named cause; no NaN, no
traceback. About 4 minutes."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from orchestrator.case import Limits, load_case
from orchestrator.scenes.elbow import ElbowScene, passed_limits
from orchestrator.scenes.filler import SceneError
from orchestrator.studies import extremes
from tests.conftest import ROOT

pytestmark = [pytest.mark.slow]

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


def limit_row(**values) -> dict:
    """An elbow history row within every default limit at 29.5 mm of stroke, but ``values``."""
    return {"stroke": 0.0295, "wrinkle_mm": 0.0, "max_die_penetration_mm": 0.0, "energy_relative_residual": 0.01,
            **values}


def test_each_limit_names_its_cause_and_a_warn_only_limit_lets_the_run_go_on():
    """passed_limits names every bound a row passes (a NaN residual passes its bound); with
    limits.warn_only = ["wrinkle"] a scene warns of wrinkling and keeps the first passage,
    and still stops on the die penetration."""
    t = 0.3
    assert passed_limits(Limits(), t, limit_row()) == []
    every = limit_row(wrinkle_mm=0.1, max_die_penetration_mm=0.031, energy_relative_residual=float("nan"))
    assert [name for name, _ in passed_limits(Limits(), t, every)] == ["wrinkle", "die_penetration", "energy_residual"]
    [(_, onset)] = passed_limits(Limits(), t, limit_row(wrinkle_mm=0.1))
    assert onset == "wrinkling onset at stroke 29.5 mm: wrinkle indicator 0.1 mm > limits.wrinkle 0.25 x t"

    scene = ElbowScene.__new__(ElbowScene)      # check_limits reads the case and says, nothing else
    scene.case = load_case(ROOT / "cases" / "elbow.toml").copy(update={"limits": Limits(warn_only=["wrinkle"])})
    said = []
    scene.say = said.append
    scene.check_limits(limit_row(wrinkle_mm=0.1))
    scene.check_limits(limit_row(stroke=0.0314, wrinkle_mm=0.2))
    assert scene.limits_passed == {"wrinkle": onset}
    assert len(said) == 2 and said[1].startswith("  warning: wrinkling onset at stroke 31.4 mm")
    with pytest.raises(SceneError, match="die penetration above tolerance at stroke 29.5 mm"):
        scene.check_limits(limit_row(max_die_penetration_mm=0.031))
