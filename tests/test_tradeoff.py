"""The speed/accuracy sweep (``orchestrator tradeoff``): its plan, its Pareto front, and a
small compress case swept through the command line (runs reused on a second call)."""
from __future__ import annotations

import copy
import json
import tomllib

import numpy as np
import pytest

from orchestrator.case import dump_case
from orchestrator.studies.tradeoff import COARSEST, REFERENCE, pareto, plan
from tests.conftest import SMALL_CASE, cli, write_case


def test_case_text_round_trips():
    data = {**copy.deepcopy(SMALL_CASE), "accelerator": {"mode": "eq3.2", "write_history": False, "tolerance": 1e-3}}
    data["tube"]["note"] = 'a "quoted" \\ text'
    assert tomllib.loads(dump_case(data)) == data


def test_the_plan_varies_one_setting_at_a_time_around_the_finest():
    runs = dict(plan({"load.increments": [8, 4, 2], "fem.around": [64, 32]}))
    assert runs[REFERENCE] == {"load.increments": 8, "fem.around": 64}
    assert runs["load.increments=4"] == {"load.increments": 4, "fem.around": 64}
    assert runs["fem.around=32"] == {"load.increments": 8, "fem.around": 32}
    assert runs[COARSEST] == {"load.increments": 2, "fem.around": 32}
    assert len(runs) == 5


def test_the_pareto_front_is_what_no_point_beats_in_both():
    rng = np.random.default_rng(3)
    t, e = rng.random(40), rng.random(40)
    front = pareto(t, e)
    for i in range(40):
        beaten = any(t[j] <= t[i] and e[j] <= e[i] and (t[j] < t[i] or e[j] < e[i]) for j in range(40))
        assert front[i] == (not beaten)


@pytest.mark.slow
def test_a_sweep_of_a_small_case_writes_its_table_and_plot_and_resumes(tmp_path):
    data = copy.deepcopy(SMALL_CASE)
    data["scene"] = "compress"
    data["load"] = {"stroke": "0.1 mm", "increments": 1, "piston_speed": "0.1 m/s", "relax_time": "0.5 ms"}
    case = write_case(tmp_path / "small.toml", data)
    out = tmp_path / "sweep"
    args = ("tradeoff", case, "--vary", "load.increments", "2", "1", "--out", out)
    r = cli(*args)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    table = json.loads((out / "table.json").read_text())["runs"]
    assert [row["label"] for row in table] == [REFERENCE, "load.increments=1"]
    assert table[0]["force_error"] == 0 and table[0]["pareto_force_error"]
    assert table[1]["forming_force_N"] > 0 and np.isfinite(table[1]["force_error"])
    assert (out / "tradeoff.png").stat().st_size > 10_000
    again = cli(*args)
    assert again.returncode == 0 and again.stdout.count("completed before, reused") == 2, again.stdout[-2000:]


def test_a_bad_swept_value_names_the_field_and_runs_nothing(tmp_path):
    data = copy.deepcopy(SMALL_CASE)
    case = write_case(tmp_path / "small.toml", data)
    r = cli("tradeoff", case, "--vary", "particles.diameter", '"1.58 mm"', '"-1 mm"', "--out", tmp_path / "sweep")
    assert r.returncode == 2
    assert "particles.diameter" in r.stderr and "greater than 0" in r.stderr, r.stderr
    assert not (tmp_path / "sweep" / "reference" / "summary.json").exists()
