"""The coupled elbow scene on a short blank (LIGGGHTS + dolfinx, two increments of
1.25 mm into the bend): its outputs, the tube's force balance, the front plug's load and
the balls kept in the bore. Units: SI, the FEM in mm."""
from __future__ import annotations

import tomllib

import numpy as np
import pytest

from adapters.fem import MM
from orchestrator.case import parse_case

pytestmark = [pytest.mark.slow]

ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent
STEP_MM = 1.25      # stroke per increment


def small_elbow() -> dict:
    """cases/elbow-small.toml (a 40 mm blank with 2 mm balls, about 3,900, the softened
    filler, staggered), elastic, 2.5 mm of stroke; the filler pressed to 1 MPa first, a
    3 mm leading plug in the front end (with the case's 10 mm one this elastic blank's
    second increment stalls, see the README).
    The full model may collapse out of the bend plane soon after, which a half model
    cannot follow: at 4 mm on one machine (ovality 7.9 %, 5 FEM cutbacks), at 2.74 mm on
    another (its Newton stalled at 10 N after 7 cutbacks on the way to 3 mm)."""
    data = tomllib.loads((ROOT / "cases" / "elbow-small.toml").read_text())
    data["die"]["leading_plug"] = "3 mm"
    data["load"].update(stroke=f"{2 * STEP_MM} mm", increments=2)
    for key in ("yield_stress", "swift_strength", "swift_exponent"):
        data["fem"].pop(key)
    data["output"]["snapshot_every"] = 1
    return data


def run_elbow(out, symmetry: str):
    """The small elbow with ``symmetry``; the scene, its summary, the front plug's filler
    forces (points, forces) and the balls at the end, the forming force per increment."""
    from orchestrator.stage import Stage

    data = small_elbow()
    data["symmetry"] = symmetry
    stage = Stage(parse_case(data), ROOT / "cases" / "elbow-small.toml", out)
    scene = stage.scene
    stage.initialise()
    forces = []
    for k in (1, 2):
        forces.append(scene.increment(k, k * STEP_MM * MM)["piston_force"])
        stage.increment_done(k)
    front = scene.walls.mesh == scene.dem.wall_index("front")
    plug = (scene.walls.point[front], -scene.walls.force[front])
    balls = scene.dem.positions()
    summary = stage.finalise()
    return scene, summary, out, plug, balls, forces


@pytest.fixture(scope="module")
def elbows(tmp_path_factory):
    """The full and the half model of the small elbow."""
    return {s: run_elbow(tmp_path_factory.mktemp(f"elbow-{s}"), s) for s in ("full", "half")}


@pytest.fixture(scope="module")
def elbow(elbows):
    """The full model: scene, summary, output folder, front plug forces and balls."""
    return elbows["full"][:5]


def test_the_half_model_gives_the_full_models_forming_force(elbows):
    """The half model on the bend plane (FEM cut with u_z = 0, the filler behind a
    frictionless symmetry wall) against the full model, forming force within 2 % at each
    increment; bend angle within 1 %."""
    full, half = elbows["full"], elbows["half"]
    assert half[1]["model"]["symmetry"].startswith("half model")
    assert half[1]["particles"] == pytest.approx(full[1]["particles"] / 2, rel=0.01)
    assert half[1]["fem_dofs"] < 0.6 * full[1]["fem_dofs"]
    # The premise: the full model stays symmetric (no collapse out of the bend plane,
    # which gave a largest ovality of 7.9 % against the half model's 0.34 %). The largest
    # ovality is one ring's: 0.65 % full against 1.04 % half, where the half model's
    # second increment needed an FEM cutback, with forming forces 0.2 % apart.
    assert half[1]["max_ovality"] == pytest.approx(full[1]["max_ovality"], abs=0.005)
    assert full[1]["model"]["symmetry_check"].startswith("held: "), full[1]["model"]["symmetry_check"]
    assert half[1]["model"]["symmetry_check"].startswith("half model: symmetric by construction")
    np.testing.assert_allclose(half[5], full[5], rtol=0.02)
    assert half[1]["bend_angle_deg"] == pytest.approx(full[1]["bend_angle_deg"], rel=0.01)
    assert half[4][:, 2].min() > 0          # every ball behind the symmetry plane


def test_elbow_writes_what_a_forming_engineer_reads(elbow):
    scene, summary, out, *_ = elbow
    assert summary["status"] == "completed" and summary["increments_done"] == 2
    assert summary["stroke_mm"] == pytest.approx(2 * STEP_MM)
    assert 0 < summary["bend_angle_deg"] < 10
    for key in ("forming_force_N", "fem_dofs", "fem_time_s", "accel_time_s", "max_ovality", "wrinkle_mm"):
        assert np.isfinite(summary[key]), key
    results = summary["results"]          # the headline results, as the last history row has them
    assert results["forming_force_N"] == summary["forming_force_N"] > 0
    assert results["bend_angle_deg"] == summary["bend_angle_deg"]
    assert 0 < results["min_thickness_ratio"] <= results["max_thickness_ratio"] < 2 and results["max_ovality"] >= 0
    assert 0 < results["wall_friction_mobilisation"] <= 1 + 1e-6   # the wall contacts' share of their Coulomb limit
    phases = summary["fem_phases_s"]                # the FEM's time by Newton phase, the rest as "other"
    assert all(phases[k] > 0 for k in ("material", "assembly", "linear_solve")) and phases["other"] >= 0
    assert sum(phases.values()) == pytest.approx(summary["fem_time_s"])
    assert summary["model"]["material"] == "elastic" and summary["model"]["plasticity"] == "none"
    assert summary["model"]["die"].startswith("rigid analytic")
    assert summary["model"]["leading_plug"].startswith("3 mm")
    pre = summary["precompression"]
    assert abs(pre["force_N"] / pre["target_N"] - 1) <= 0.05 and pre["offset_m"] > 0
    for f in ("plots/forming.png", "plots/shape.png", "plots/wall_pressure.png", "tube.xdmf", "tube.h5",
              "history.h5", "particles/balls_0002.vtk", "particles/network_0002.vtk"):
        assert (out / f).is_file(), f


def test_report_tables_the_runs_increments(elbow, tmp_path):
    """``orchestrator report DIR``: one row per increment with the history's forming force
    and stroke, the wrinkle indicator over the case's wall thickness; the table written
    with --out; a folder without a run refused with exit 2, no traceback."""
    from conftest import cli
    from orchestrator.output import read_history

    _, summary, out, *_ = elbow
    r = cli("report", out, "--out", tmp_path / "table.md")
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"{out}: completed, 2 increments") and (tmp_path / "table.md").read_text() == r.stdout
    rows = [line.split(" | ") for line in r.stdout.splitlines() if line.startswith("| ") and line[2].isdigit()]
    h = read_history(out / "history.h5")
    assert [int(row[0][2:]) for row in rows] == [1, 2]
    for row, stroke, force, wrinkle in zip(rows, h["stroke"], h["piston_force"], h["wrinkle_mm"]):
        assert float(row[1].split()[0]) == pytest.approx(stroke / MM, abs=0.005)
        assert float(row[3].split()[0]) == pytest.approx(force / 1e3, abs=0.005)
        assert float(row[9]) == pytest.approx(wrinkle / 0.3, abs=0.005)     # t = 0.3 mm
    for bad in (tmp_path, out / "plots"):
        r = cli("report", bad)
        assert r.returncode == 2 and "no summary.json" in r.stderr and "Traceback" not in r.stderr


def test_the_tube_is_in_equilibrium_with_its_loads(elbow):
    """Punch (virtual work) + die + leading plug + particle and front-plug forces + the stiffness predictor's
    force sum to zero along the punch axis, to the Newton tolerance."""
    scene, *_ = elbow
    tube = scene.fem.tube
    terms = np.array([tube.forming_force(), tube.die_reaction()[0], tube.plug_reaction()[0],
                      tube.solid.point_forces.reshape(-1, 3)[:, 0].sum(), tube.foundation_force()[0]])
    assert np.abs(terms).max() > 10
    assert abs(terms.sum()) < 1e-4 * np.abs(terms).max(), terms


def test_the_symmetry_check_sees_a_wall_moved_off_the_bend_plane(elbow):
    """The full model's asymmetry (a node against its mirror partner's image in z = 0):
    the wall shifted by t along z reads 2 t more, within what it read before (0.19 t
    measured: the random filler's dents), and the check calls the symmetry broken."""
    from orchestrator.scenes.elbow import ASYMMETRY

    scene, *_ = elbow
    t = scene.fem.thickness_mm
    u = scene.fem.tube.solid.u.x.array
    sections = scene.fem.sections
    reference = sections.ring_points(scene.fem.tube.wall.points())
    assert np.abs(reference - reference[:, sections.mirror] * [1.0, 1.0, -1.0]).max() < 1e-6 * t   # gmsh: 5e-8 mm
    before = scene.fem.shape()["asymmetry_mm"]
    assert 0 < before < ASYMMETRY * t
    u.reshape(-1, 3)[:, 2] += t
    try:
        after = scene.fem.shape()["asymmetry_mm"]
    finally:
        u.reshape(-1, 3)[:, 2] -= t
    assert abs(after - 2 * t) <= before
    row = {**scene.last_row, "asymmetry_mm": after}
    assert scene.symmetry_check(row).startswith("broken: ")
    assert "a half model cannot show this deformation" in scene.symmetry_check(row)


def test_the_front_plug_load_keeps_force_and_moment(elbow):
    """The filler's force on the front plug, as nodal forces on the front face (added
    to the wall forces): the face nodes carry its resultant and its moment."""
    scene, _, _, (point, force), _ = elbow
    tube = scene.fem.tube
    tube.loads[:] = 0
    centre = scene.fem.wall().frames()[0][-1]
    scene.fem.add_plug_load(scene.walls, scene.dem.wall_index("front"), centre)
    centre = centre / MM
    moment = np.cross(point / MM - centre, force).sum(axis=0)
    f = tube.loads.reshape(-1, 3)
    x = tube.X + tube.solid.u.x.array.reshape(-1, 3)
    assert np.abs(force.sum(axis=0)).max() > 1
    np.testing.assert_allclose(f.sum(axis=0), force.sum(axis=0), atol=1e-10 * np.abs(force).sum())
    np.testing.assert_allclose(np.cross(x - centre, f).sum(axis=0), moment, atol=1e-9 * np.abs(moment).sum())


def test_the_balls_stay_in_the_bore(elbow):
    """After the sections carried the balls 3 mm down the die, every ball is inside the
    deformed tube: its centre within r_i − (radius − overlap) of the die centreline."""
    scene, *_, balls = elbow
    d = scene.fem.setup.die.distance_numpy(balls / MM)
    ri = scene.fem.setup.blank.inner_radius
    radius = scene.case.particles.diameter / 2 / MM
    assert d.max() < ri - 0.9 * radius


def test_a_fill_pressed_above_its_target_backs_out_on_its_elastic_branch(tmp_path):
    """The small half elbow's settled fill presses the punch face with about 645 N; at
    load.filler_pressure 0.2 MPa (136 N) the face only backs out, beginning with
    PRECOMPRESS_PROBE diameters (the compaction rule had pushed it in 1 mm first, to
    1,053 N), to within 5 % of the target; no ball leaves, the filler keeps 90 % of its
    contacts."""
    from orchestrator.scenes.elbow import PRECOMPRESS_PROBE
    from orchestrator.stage import Stage

    data = small_elbow()
    data.update(symmetry="half")
    data["load"]["filler_pressure"] = "0.2 MPa"
    stage = Stage(parse_case(data), ROOT / "cases" / "elbow-small.toml", tmp_path)
    scene = stage.scene
    scene.open()
    scene.fill()
    contacts = len(scene.settle("settle")["pairs"])
    scene.precompress()
    pre, d = scene.precompression, stage.case.particles.diameter
    steps = pre["steps"]
    assert steps[0]["force_N"] > 2 * pre["target_N"]
    assert steps[1]["offset_m"] == pytest.approx(-PRECOMPRESS_PROBE * d)
    assert all(b["offset_m"] < a["offset_m"] for a, b in zip(steps[:-2], steps[1:-1]))    # backing out
    assert abs(pre["force_N"] / pre["target_N"] - 1) <= 0.05 and pre["offset_m"] < 0
    assert scene.dem.lmp.natoms == stage.case.particle_count
    assert len(scene.measure()["pairs"]) > 0.9 * contacts
    scene.close()
