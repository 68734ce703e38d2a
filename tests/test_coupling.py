"""FEM ↔ DEM transfer and the coupled bulge case (LIGGGHTS + dolfinx). Units SI, FEM mm."""
from __future__ import annotations

import numpy as np
import pytest

from adapters.dem import WallContacts
from adapters.fem import MM, barycentric, wall_loads
from fem.tube import Tube, TubeSetup
from meshes.blank import Blank
from orchestrator.case import load_case
from orchestrator.studies.fem_benchmarks import ELASTIC

ROOT = __import__("pathlib").Path(__file__).resolve().parent.parent


def totals(nodal: np.ndarray, x_mm: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    f = nodal.reshape(-1, 3)
    return f.sum(axis=0), np.cross(x_mm, f).sum(axis=0)


def test_random_wall_forces_keep_force_and_moment():
    """Random contact forces on random points of the FEM wall's triangles (as LIGGGHTS
    would report them, in m): the nodal forces have the same Σ F and Σ x × F."""
    tube = Tube(TubeSetup(Blank(15.0, 0.3, 20.0, around=32, along=8), ELASTIC, "linear_elastic"))
    wall = tube.wall
    rng = np.random.default_rng(3)
    k = 3000
    tri = rng.integers(len(wall.triangles), size=k)
    w = rng.dirichlet(np.ones(3), size=k)
    point = np.einsum("kj,kjc->kc", w, wall.points()[wall.triangles[tri]]) * MM
    force = rng.standard_normal((k, 3))
    zeros = np.zeros((k, 3))
    walls = WallContacts(np.zeros(k, int), tri, np.arange(k), zeros, point, zeros, -force, zeros, zeros)
    t, bary, on_wall = wall_loads(walls, 0, wall.points(), wall.triangles)
    np.testing.assert_allclose(bary, w, atol=1e-12)
    tube.set_wall_forces(t, bary, on_wall)
    total, moment = totals(tube.loads, tube.solid.V.tabulate_dof_coordinates())
    np.testing.assert_allclose(total, force.sum(axis=0), rtol=0, atol=1e-12 * np.abs(force).sum())
    expected = np.cross(point / MM, force).sum(axis=0)
    np.testing.assert_allclose(moment, expected, rtol=0, atol=1e-12 * np.abs(np.cross(point / MM, force)).sum())


def test_friction_of_another_state_replaces_only_the_tangential_loads():
    """The wall loads of one state's normal contact forces and another's tangential ones
    (coupling.friction_loads = "first"): with the same state both ways, its whole forces'
    loads; with a frictionless copy as the friction, its normal forces' alone."""
    from dataclasses import replace

    from adapters.fem import Fem

    fem = Fem(load_case(ROOT / "cases" / "elbow-short.toml"))
    wall = fem.tube.wall
    rng = np.random.default_rng(5)
    k = 500
    tri = rng.integers(len(wall.triangles), size=k)
    point = np.einsum("kj,kjc->kc", rng.dirichlet(np.ones(3), size=k), wall.points()[wall.triangles[tri]]) * MM
    normal, tangential, zeros = rng.standard_normal((k, 3)), 0.05 * rng.standard_normal((k, 3)), np.zeros((k, 3))
    walls = WallContacts(np.zeros(k, int), tri, np.arange(k), zeros, point, zeros, normal + tangential, normal,
                         tangential)
    frictionless = replace(walls, force=normal, force_tangential=zeros)
    fem.set_wall_loads(walls, 0)
    whole = fem.loads()
    fem.set_wall_loads(walls, 0, friction=walls)
    np.testing.assert_allclose(fem.loads(), whole, rtol=0, atol=1e-12)
    fem.set_wall_loads(frictionless, 0)
    alone = fem.loads()
    fem.set_wall_loads(walls, 0, friction=frictionless)
    np.testing.assert_allclose(fem.loads(), alone, rtol=0, atol=1e-12)
    assert np.abs(whole - alone).max() > 1e-3


def test_barycentric_of_points_off_the_plane_is_their_projection():
    corners = np.array([[[0.0, 0, 0], [2, 0, 0], [0, 1, 0]]])
    np.testing.assert_allclose(barycentric(np.array([[0.5, 0.25, 3.0]]), corners), [[0.5, 0.25, 0.25]])


@pytest.fixture(scope="module")
def bulge(tmp_path_factory):
    from orchestrator.stage import Stage

    case = load_case(ROOT / "cases" / "bulge.toml")
    stage = Stage(case, ROOT / "cases" / "bulge.toml", tmp_path_factory.mktemp("bulge"))
    summary = stage.run()
    return stage.scene, summary


@pytest.mark.slow
def test_liggghts_triangle_ids_are_the_fem_triangles(bulge):
    """Every tube-wall contact point of LIGGGHTS lies in the FEM triangle of its id (in
    the wall LIGGGHTS had)."""
    scene, _ = bulge
    w = scene.fem.barycentric
    assert len(w) > 100
    assert w.min() > -1e-6 and w.max() < 1 + 1e-6


@pytest.mark.slow
def test_bulge_matches_the_hoop_relation(bulge):
    _, summary = bulge
    assert summary["status"] == "ok" and summary["increments_done"] == 4
    hoop = summary["hoop_check"]
    assert hoop["wall_pressure_Pa"] > 0
    assert abs(hoop["relative_error"]) < 0.05, hoop
    assert summary["model"]["material"] == "linear_elastic" and summary["model"]["die"] == "none"
