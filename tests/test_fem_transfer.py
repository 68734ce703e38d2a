"""Point forces to nodal forces and the inner wall surface (fem.wall) on a small P2 tube."""
from __future__ import annotations

import math

import meshio
import numpy as np
import pytest

dolfinx = pytest.importorskip("dolfinx")

from dolfinx import fem  # noqa: E402

from fem.wall import InnerWall, nodal_forces  # noqa: E402
from meshes.blank import INNER, Blank, area, build  # noqa: E402

BLANK = Blank(15, 0.3, 20, around=16, through=1, along=4)


@pytest.fixture(scope="module")
def tube():
    mesh, facets = build(BLANK)
    V = fem.VectorFunctionSpace(mesh, ("Lagrange", 2))
    return V, facets, InnerWall(V, facets)


def surface_points(k, rng):
    """k random points on the inner facets: the chords between the nominal vertex angles
    on the inner radius, times the length. gmsh's arc nodes are off those angles by
    ~1e-7°, so about half the points fall ~1e-9 mm outside the solid: both the cell
    search and the closest-cell fallback are used."""
    j = rng.integers(BLANK.around, size=k)
    angles = 2 * math.pi * np.stack([j, j + 1], axis=1) / BLANK.around
    s = rng.random((k, 1))
    ends = BLANK.inner_radius * np.stack([np.cos(angles), np.sin(angles)], axis=2)
    return np.c_[BLANK.length * rng.random(k), (1 - s) * ends[:, 0] + s * ends[:, 1]]


def totals(X, F):
    return F.sum(axis=0), np.cross(X, F).sum(axis=0)


def assert_conserved(V, f, X, F, rtol=1e-12):
    """Σ f_i = Σ F_p and Σ X_i × f_i = Σ X_p × F_p, X_i the dof coordinates."""
    force, moment = totals(V.tabulate_dof_coordinates(), f.reshape(-1, 3))
    want_force, want_moment = totals(X, F)
    assert np.linalg.norm(force - want_force) <= rtol * np.linalg.norm(want_force)
    assert np.linalg.norm(moment - want_moment) <= rtol * np.linalg.norm(want_moment)


def test_point_forces_on_and_off_the_wall_conserve_force_and_moment(tube):
    V, _, _ = tube
    rng = np.random.default_rng(7)
    on = surface_points(1500, rng)
    off = surface_points(500, rng)
    r = np.hypot(off[:, 1], off[:, 2])
    off[:, 1:] *= ((r - 0.05) / r)[:, None]  # 0.05 mm into the bore, outside every cell
    X = np.r_[on, off]
    F = rng.normal(size=X.shape) + [0.0, 0.0, 0.5]
    f = nodal_forces(V, X, F)
    index_map = V.dofmap.index_map
    assert f.shape == (3 * (index_map.size_local + index_map.num_ghosts),)
    assert_conserved(V, f, X, F)
    assert_conserved(V, nodal_forces(V, off, F[-500:]), off, F[-500:])


def test_a_point_off_the_wall_loads_the_nodes_of_the_cell_beneath(tube):
    V, _, _ = tube
    X = surface_points(20, np.random.default_rng(5))
    r = np.hypot(X[:, 1], X[:, 2])
    X[:, 1:] *= ((r - 0.05) / r)[:, None]
    nodes = V.tabulate_dof_coordinates()
    size = math.hypot(2 * math.pi * BLANK.outer_radius / BLANK.around, BLANK.length / BLANK.along, BLANK.thickness)
    for x in X:
        f = nodal_forces(V, x[None], [[1.0, 2.0, 3.0]]).reshape(-1, 3)
        loaded = np.abs(f).sum(axis=1) > 0
        assert 9 <= loaded.sum() <= 27
        assert np.linalg.norm(nodes[loaded] - x, axis=1).max() < size + 0.05


def test_a_point_at_a_node_loads_only_that_node(tube):
    V, _, wall = tube
    nodes = np.r_[wall.nodes, [V.dofmap.cell_dofs(0)[-1]]]  # wall nodes and one cell centre
    X = V.tabulate_dof_coordinates()[nodes]
    F = np.random.default_rng(3).normal(size=X.shape)
    want = np.zeros((len(V.tabulate_dof_coordinates()), 3))
    want[nodes] = F
    assert np.abs(nodal_forces(V, X, F).reshape(-1, 3) - want).max() < 1e-12


def test_wall_has_eight_triangles_per_facet_on_the_facet_nodes(tube):
    V, facets, wall = tube
    inner = np.sort(facets.indices[facets.values == INNER])
    assert len(inner) == BLANK.around * BLANK.along
    assert np.array_equal(np.unique(wall.facets, return_counts=True), (inner, np.full(len(inner), 8)))
    topology = V.mesh.topology
    cell_facets = topology.connectivity(3, 2)
    for f in inner[::7]:
        tri = wall.facets == f
        (cell,) = np.unique(wall.cells[tri])
        local = list(cell_facets.links(cell)).index(f)
        closure = V.dofmap.cell_dofs(cell)[V.dofmap.dof_layout.entity_closure_dofs(2, local)]
        assert set(wall.dofs[tri].ravel()) == set(closure) and len(closure) == 9
    # The whole wall, in canonical order, is this rank's triangles (in serial: all) reordered.
    dof_of = np.empty_like(wall.nodes)
    dof_of[wall.shared.index] = wall.nodes
    assert sorted(map(tuple, dof_of[wall.triangles].tolist())) == sorted(map(tuple, wall.dofs.tolist()))
    assert np.array_equal(wall.points()[wall.shared.index], V.tabulate_dof_coordinates()[wall.nodes])


def test_wall_triangles_form_a_consistently_oriented_tube(tube):
    _, _, wall = tube
    t = wall.triangles
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    assert len(np.unique(directed, axis=0)) == len(directed)  # each directed edge once
    edges, count = np.unique(np.sort(directed, axis=1), axis=0, return_counts=True)
    assert count.max() == 2
    x = wall.points()[edges[count == 1], 0]  # open edges: only round the two ends
    assert np.all(np.isclose(x, 0) | np.isclose(x, BLANK.length)) and np.allclose(x[:, 0], x[:, 1])
    assert len(edges[count == 1]) == 2 * 2 * BLANK.around


def test_wall_area_is_the_assembled_inner_area(tube):
    V, facets, wall = tube
    assert wall.mesh().area() == pytest.approx(area(V.mesh, facets, INNER), rel=1e-12)


def test_wall_normals_point_to_the_axis(tube):
    _, _, wall = tube
    m = wall.mesh()
    c = m.centroids()
    to_axis = -c * [0, 1, 1] / np.hypot(c[:, 1], c[:, 2])[:, None]
    assert np.einsum("ij,ij->i", m.normals(), to_axis).min() > math.cos(math.pi / BLANK.around) - 1e-12


def test_rigid_translation_moves_every_wall_point(tube):
    V, _, wall = tube
    u = fem.Function(V)
    c = np.array([0.3, -1.2, 2.5])
    u.x.array[:] = np.tile(c, len(u.x.array) // 3)
    assert np.abs(wall.points(u) - wall.points() - c).max() < 1e-14
    assert np.array_equal(wall.mesh(u).triangles, wall.mesh().triangles)


def test_stl_reads_back_with_the_same_triangles(tube, tmp_path):
    V, _, wall = tube
    u = fem.Function(V)
    u.interpolate(lambda x: np.stack([0.01 * x[1], 0.02 * x[0], -0.01 * x[2] ** 2]))
    path = tmp_path / "inner.stl"
    wall.write_stl(path, u)
    back = meshio.read(path)
    m = wall.mesh(u)
    assert np.array_equal(back.points[back.cells_dict["triangle"]], m.points[m.triangles])


def test_triangle_forces_conserve_force_and_moment(tube):
    V, _, wall = tube
    rng = np.random.default_rng(11)
    k = 1000
    tri = rng.integers(len(wall.triangles), size=k)
    w = rng.dirichlet(np.ones(3), size=k)
    F = rng.normal(size=(k, 3)) + [0.5, 0.0, 0.0]
    X = np.einsum("kj,kjd->kd", w, wall.points()[wall.triangles[tri]])
    f = wall.to_nodes(tri, w, F)
    assert_conserved(V, f, X, F)
    assert np.allclose(f, nodal_forces(V, X, F), rtol=0, atol=1e-12)
