"""Whole runs through the command line: summary, solver errors, MPI."""
from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess

import numpy as np
import pytest

from tests.conftest import PYTHON, ROOT, SMALL_CASE, cli, mpirun, write_case


@pytest.fixture(scope="module")
def serial_settle(tmp_path_factory):
    d = tmp_path_factory.mktemp("settle")
    case = write_case(d / "small.toml", SMALL_CASE)
    r = cli("run", case, "--out", d / "out")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return case, json.loads((d / "out" / "summary.json").read_text()), r


def test_summary_has_the_promised_fields(serial_settle):
    _, s, r = serial_settle
    for key in ("case", "accelerator", "particles", "contacts", "increments_done", "wall_time_s",
                "dem_time_s", "final_unbalanced_ratio", "model"):
        assert key in s
    assert s["status"] == "ok" and s["particles"] == 101
    assert s["contacts"]["pair"] > 100 and s["contacts"]["wall"] > 10
    assert s["model"]["rotations"] is True and s["model"]["plasticity"] == "none"
    assert 0 < s["dem_time_s"] <= s["wall_time_s"]
    assert s["phases_s"]["relax"] > 0 and min(s["phases_s"].values()) >= 0
    assert sum(s["phases_s"].values()) == pytest.approx(s["wall_time_s"], rel=1e-3)
    assert "settle: t =" in r.stdout  # progress output


def test_frictionless_case_models_no_rotations(tmp_path):
    from orchestrator.case import parse_case
    from orchestrator.summary import dem_model

    data = copy.deepcopy(SMALL_CASE)
    data["particles"].update(friction=0.0, wall_friction=0.0)
    case = parse_case(data)
    m = dem_model(case, case.contact_model)
    assert m["rotations"] is False and m["tangential_springs"].startswith("none")


def test_template_error_is_reported_with_liggghts_text(tmp_path):
    templates = tmp_path / "templates"
    shutil.copytree(ROOT / "ligghts_inputs", templates)
    setup = templates / "setup.in"
    setup.write_text(setup.read_text().replace("limitForce on", "limitForce on bogusKeyword"))
    env = dict(os.environ, ORCHESTRATOR_TEMPLATES=str(templates))
    case = write_case(tmp_path / "small.toml", SMALL_CASE)
    r = cli("run", case, "--out", tmp_path / "out", env=env)
    assert r.returncode == 1
    assert "ERROR" in r.stderr and "bogusKeyword" in (r.stderr + r.stdout)
    assert "Traceback" not in r.stderr
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and "ERROR" in summary["reason"]


@pytest.mark.mpi
def test_mpi_two_ranks_matches_serial(serial_settle, tmp_path):
    case, serial, _ = serial_settle
    r = mpirun(2, "-m", "orchestrator", "run", case, "--out", tmp_path / "out")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    par = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert par["mpi_ranks"] == 2
    assert par["particles"] == serial["particles"]
    total_s, total_p = serial["contacts"]["total"], par["contacts"]["total"]
    assert abs(total_p - total_s) <= 0.03 * total_s


@pytest.fixture(scope="module")
def compress_runs(tmp_path_factory):
    """One small compress case run twice: accelerator off and eq. 3.2."""
    d = tmp_path_factory.mktemp("compress")
    data = copy.deepcopy(SMALL_CASE)
    data["scene"] = "compress"
    data["load"] = {"stroke": "0.1 mm", "increments": 1, "piston_speed": "0.1 m/s", "relax_time": "0.5 ms",
                    "slide": "1 mm"}
    outs = {}
    for mode in ("off", "eq3.2"):
        data["accelerator"] = {"mode": mode, "tolerance": 1e-3, "window": 40}
        case = write_case(d / "compress.toml", data)
        outs[mode] = d / mode
        r = cli("run", case, "--out", outs[mode])
        assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return outs


def test_accelerated_compress_run_writes_its_stages(compress_runs):
    """The accelerator through the command line: summary names it, history.h5 has its stages."""
    from orchestrator.output import read_history

    out = compress_runs["eq3.2"]
    s = json.loads((out / "summary.json").read_text())
    assert s["model"]["accelerator"].startswith("eq. 3.2")
    assert s["accelerator_stages"]["total"] > 0
    stages = read_history(out / "history.h5", "accelerator")
    assert {"ratio_before", "ratio_after", "newton_iterations", "solve_time_s", "active_set_changes",
            "kind"} <= set(stages)
    assert len(stages["kind"]) == s["accelerator_stages"]["total"]


def test_the_wall_friction_carries_at_most_its_coulomb_limit(compress_runs):
    """The bore's friction mobilisation, |wall axial force| / (μ_w × wall normal force): each
    contact's |Ft| ≤ μ_w Fn bounds the sum (2 % for the faceted bore's normals against the
    radial direction); the summary repeats the last increment's."""
    from orchestrator.output import read_history

    for mode, out in compress_runs.items():
        h = read_history(out / "history.h5")
        m = h["friction_mobilisation"]
        assert np.all(np.isfinite(m)) and np.all((m >= 0) & (m <= 1.02)), (mode, m)
        assert np.all(h["wall_normal_force"] > 0)
        s = json.loads((out / "summary.json").read_text())
        assert s["results"]["wall_friction_mobilisation"] == pytest.approx(m[-1])


def test_a_column_the_bore_slides_past_passes_janssens_share_to_the_wall(compress_runs):
    """While the bore slides along the pressed column (load.slide), its friction is fully
    mobilised and the wall carries Janssen's share of the piston force, 1 − exp(−4 μ_w K
    L / D), with the column's own lateral pressure ratio K (3 %); the sliding column's ends
    and wall balance (2 % of the piston force)."""
    from orchestrator.output import read_history

    out = compress_runs["off"]
    slide = json.loads((out / "summary.json").read_text())["results"]["slide"]
    assert slide["slide_m"] == pytest.approx(1e-3, rel=0.01)
    assert slide["wall_friction_mobilisation"] >= 0.95
    assert slide["wall_share"] == pytest.approx(slide["janssen_share"], rel=0.03)
    h = read_history(out / "history.h5", "slide")
    assert h["piston_force"][-1] - h["bottom_force"][-1] == pytest.approx(-h["wall_axial_force"][-1],
                                                                          abs=0.02 * h["piston_force"][-1])
    before = read_history(out / "history.h5")["friction_mobilisation"][-1]
    assert before < 0.8, before          # after the piston's hold the column had sprung back


def test_compare_plots_the_runs_side_by_side(compress_runs, tmp_path):
    from orchestrator.output import read_history

    png = tmp_path / "cmp.png"
    r = cli("compare", compress_runs["off"], compress_runs["eq3.2"], "--out", png)
    assert r.returncode == 0, r.stderr
    rows = json.loads(png.with_suffix(".json").read_text())["runs"]
    assert [row["accelerator"] for row in rows] == ["off", "eq3.2"]
    for row, mode in zip(rows, ("off", "eq3.2")):
        h = read_history(compress_runs[mode] / "history.h5")
        assert row["final_piston_force_N"] == h["piston_force"][-1] and row["wall_time_s"] == h["elapsed_s"][-1]
    assert png.stat().st_size > 10000
    bad = cli("compare", compress_runs["off"], tmp_path)
    assert bad.returncode == 2 and "not a finished run folder" in bad.stderr


def test_a_terminated_run_stops_its_solver_and_says_so(tmp_path):
    """SIGTERM to the command line reaches the solver process (it used to run on, holding
    the run's files); the summary records the failure."""
    import signal
    import time

    data = copy.deepcopy(SMALL_CASE)
    data["dem"]["max_settle_time"] = "10 s"          # far longer than the test waits
    data["dem"]["settle_tolerance"] = 1e-12
    case = write_case(tmp_path / "long.toml", data)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    front = subprocess.Popen([PYTHON, "-m", "orchestrator", "run", str(case), "--out", str(tmp_path / "out")],
                             cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in front.stdout:
        if "settle: t =" in line:
            break
    worker = int(subprocess.run(["pgrep", "-P", str(front.pid)], capture_output=True, text=True).stdout.split()[0])
    front.send_signal(signal.SIGTERM)
    _, err = front.communicate(timeout=60)
    assert front.returncode == 1, err[-2000:]
    for _ in range(50):
        if not os.path.exists(f"/proc/{worker}"):
            break
        time.sleep(0.1)
    assert not os.path.exists(f"/proc/{worker}")
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and "signal 15" in summary["reason"]


def test_a_killed_run_keeps_the_summary_of_its_last_increment(tmp_path):
    """The solver process killed outright (as the kernel does when memory runs out) after
    its first increment: summary.json still has what that increment reached, and the
    failure."""
    import signal

    data = copy.deepcopy(SMALL_CASE)
    data["scene"] = "compress"
    data["dem"].update(max_settle_time="1 ms", settle_tolerance=1e-12)
    data["load"] = {"stroke": "0.2 mm", "increments": 2, "piston_speed": "0.1 m/s", "relax_time": "0.5 ms"}
    case = write_case(tmp_path / "two.toml", data)
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    front = subprocess.Popen([PYTHON, "-m", "orchestrator", "run", str(case), "--out", str(tmp_path / "out")],
                             cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    for line in front.stdout:
        if line.startswith("increment 2 ("):
            break
    worker = int(subprocess.run(["pgrep", "-P", str(front.pid)], capture_output=True, text=True).stdout.split()[0])
    os.kill(worker, signal.SIGKILL)
    _, err = front.communicate(timeout=60)
    assert front.returncode == 1, err[-2000:]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["status"] == "failed" and "signal 9" in summary["reason"], summary
    assert summary["increments_done"] == 1 and summary["particles"] > 50, summary
