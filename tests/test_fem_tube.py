"""The tube of push-bending in its die: punch, die reaction, friction, outputs.
Units mm, N, MPa."""
from __future__ import annotations

import dataclasses
import math

import meshio
import numpy as np
import pytest
import ufl
from dolfinx import io

from orchestrator.studies.fem_benchmarks import ELASTIC, E
from fem.die import Die
from fem.tube import Tube, TubeSetup
from meshes.blank import INNER, Blank
from meshes.tube import Centreline

P = 1.0   # MPa, internal pressure


@pytest.fixture(scope="module")
def pushed(tmp_path_factory):
    """A half tube pressed by internal pressure into a straight die (clearance half its
    free expansion, μ = 0.05), then pushed 0.01 mm by the punch: the whole tube slides."""
    blank = Blank(15.0, 0.3, 30.0, around=32, along=6, half=True)
    ri, ro = blank.inner_radius, blank.outer_radius
    gap = 0.5 * P * ri ** 2 / (E * (ro ** 2 - ri ** 2)) * 2 * ro
    tube = Tube(TubeSetup(blank, ELASTIC, "linear_elastic", Die(Centreline(100.0), ro + gap, friction=0.05)))
    tube.solid.add_residual(P * ufl.dot(ufl.FacetNormal(tube.mesh), tube.solid.v) * tube.solid.ds(INNER))
    pressed = tube.advance(0.0)      # the pressure alone, at the punch's start
    assert pressed.converged and pressed.newton_iterations > 0
    inc = tube.advance(0.01)
    return tube, inc, tmp_path_factory.mktemp("tube")


def test_punch_force_balances_die_friction(pushed):
    """Two routes to one force: the punch's (virtual work on its dofs) and the die's
    (integral of contact tractions); fully sliding, it is μ times the normal force."""
    tube, inc, _ = pushed
    assert inc.converged and inc.cutbacks == 0
    punch, die = tube.forming_force(), tube.die_reaction()
    assert punch > 0
    assert abs(punch + die[0]) < 1e-6 * punch
    assert abs(-die[0] / (0.05 * tube.contact.normal_force()) - 1) < 0.01
    assert 0 < tube.max_penetration() < 1e-3 * 0.3


def test_outputs_inner_wall_and_fields(pushed):
    tube, _, out = pushed
    tube.write_inner_wall(out / "wall.stl")
    stl = meshio.read(out / "wall.stl")
    assert len(stl.cells_dict["triangle"]) == len(tube.wall.triangles)
    pairs, thickness = tube.wall_thickness()
    assert len(pairs) == 17 * 13          # radial lines: 17 around the half, 13 along (P2 mid-edges on x)
    # elastic at 1 MPa: the wall keeps its thickness to 0.1 %
    np.testing.assert_allclose(thickness, 0.3, rtol=1e-3)
    with io.XDMFFile(tube.mesh.comm, out / "tube.xdmf", "w") as xdmf:
        xdmf.write_mesh(tube.mesh)
        tube.write_fields(xdmf, 0.0)
    assert (out / "tube.h5").stat().st_size > 0
    assert "material" in tube.modelled and math.isfinite(tube.forming_force())


def test_die_distance_exact_on_entry_arc_and_exit_and_same_in_ufl():
    """Points at known distances from the centreline (entry, torus arc, exit), and the
    UFL distance the contact integrates equals the numpy one at quadrature points."""
    from dolfinx import fem
    from dolfinx.mesh import CellType, create_box
    from mpi4py import MPI

    L, R, a = 20.0, 45.0, math.pi / 2
    die = Die(Centreline(L, R, a, 30.0), 15.1)
    phi, off = 0.6, np.array([3.0, 2.0])          # angle on the arc; (in-plane, z) offset
    centre = np.array([L, R, 0.0])
    radial = np.array([math.sin(phi), -math.cos(phi), 0.0])
    points = np.array([[5.0, 3.0, 4.0],                                          # entry: 5
                       centre + (R + off[0]) * radial + [0.0, 0.0, off[1]],     # arc: |off|
                       [L + R + 4.0, R + 10.0, 12.0]])                           # exit: hypot(4, 12)
    np.testing.assert_allclose(die.distance_numpy(points), [5.0, np.hypot(*off), np.hypot(4.0, 12.0)], rtol=1e-12)
    box = create_box(MPI.COMM_SELF, [[0.0, -20.0, -20.0], [110.0, 90.0, 20.0]], [6, 5, 2], CellType.hexahedron)
    X = ufl.SpatialCoordinate(box)
    q = np.array([[0.2, 0.3, 0.7], [0.9, 0.1, 0.4]])
    cells = np.arange(box.topology.index_map(3).size_local, dtype=np.int32)
    d = fem.Expression(die.distance(X), q).eval(cells).ravel()
    x = fem.Expression(X, q).eval(cells).reshape(-1, 3)
    np.testing.assert_allclose(d, die.distance_numpy(x), rtol=1e-12)


def test_failed_substep_is_undone_halved_and_completed(monkeypatch):
    """Fault injection: the first Newton solve of an increment fails. The sub-step is
    undone, halved and the stroke completed; a linear tube ends where one step puts it."""
    from fem.solid import Solid

    def tube():
        t = Tube(TubeSetup(Blank(15.0, 0.3, 10.0, around=16, along=2), ELASTIC, "linear_elastic", first_step=1.0))
        t.solid.fix(0, where=lambda x: np.isclose(x[0], 10.0))
        return t
    direct = tube()
    assert direct.advance(0.002).cutbacks == 0
    failing = tube()
    calls = {"n": 0}
    real = Solid.newton

    def flaky(self, **kw):
        calls["n"] += 1
        report = real(self, **kw)
        if calls["n"] == 1:
            self.u.x.array[:] = np.nan        # what a diverged solve leaves behind
            report.converged = False
        return report
    monkeypatch.setattr(Solid, "newton", flaky)
    inc = failing.advance(0.002)
    assert inc.converged and inc.cutbacks == 1 and inc.substeps == 2
    np.testing.assert_allclose(failing.solid.u.x.array, direct.solid.u.x.array, atol=1e-12)
    assert abs(failing.forming_force() / direct.forming_force() - 1) < 1e-9


def test_a_re_solve_begun_on_the_last_path_ends_where_a_cold_one_does():
    """An increment solved once (the pressure P as wall forces, pressed into a straight
    die with friction and pushed 0.01 mm from rest, in first_step sub-steps), then again
    from its start under 1 % more load: begun on the first solve's sub-steps (the strong
    coupling's re-solve) it takes the same sub-steps without a cutback, in fewer Newton
    iterations than the first solve (a cold re-solve: 4 cutbacks, 92 iterations against
    11; the first solve 35), and ends where the cold one does but for the friction's path
    (1e-4). At resolve_rtol it takes fewer iterations than to newton_rtol (11 against 15)
    and ends 1 nm from there (asserted 10 nm: the elbow's coupling asks 0.3 µm of the wall)."""
    blank = Blank(15.0, 0.3, 30.0, around=16, along=6, half=True)
    ri, ro = blank.inner_radius, blank.outer_radius
    gap = 0.5 * P * ri ** 2 / (E * (ro ** 2 - ri ** 2)) * 2 * ro
    tube, area = _filled_tube(blank, False, Die(Centreline(100.0), ro + gap, friction=0.05))
    start, loads = tube.checkpoint(), tube.loads.copy()
    first = tube.advance(0.01)
    assert first.converged and first.substeps > 2

    def resolve(path):
        tube.restart(start)
        tube.loads = 1.01 * loads
        return tube.advance(0.01, path), tube.solid.u.x.array.copy()
    cold, u_cold = resolve(None)
    warm, u_warm = resolve(first.path)
    assert cold.converged and warm.converged and warm.substeps == first.substeps and warm.cutbacks == 0
    assert np.abs(u_warm - u_cold).max() < 1e-4 * np.abs(u_cold).max()
    assert warm.newton_iterations < first.newton_iterations
    tube.setup = dataclasses.replace(tube.setup, resolve_rtol=tube.setup.newton_rtol)
    tight, u_tight = resolve(first.path)
    assert tight.newton_iterations > warm.newton_iterations
    assert np.abs(u_warm - u_tight).max() < 1e-5


def _filled_tube(blank: Blank, filler_tangent: bool, die: Die | None = None) -> tuple[Tube, np.ndarray]:
    """A linear elastic tube (in ``die``) loaded by the pressure P on its inner wall, as one
    contact force at each wall triangle's centre; the triangles' reference areas (mm²)."""
    tube = Tube(TubeSetup(blank, ELASTIC, "linear_elastic", die, filler_tangent=filler_tangent))
    corners = tube.wall.points()[tube.wall.triangles]
    area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
    centres = corners.mean(axis=1)
    radial = centres * [0, 1, 1] / np.linalg.norm(centres[:, 1:], axis=1, keepdims=True)
    tube.set_wall_forces(np.arange(len(area)), np.full((len(area), 3), 1 / 3), P * area[:, None] * radial)
    return tube, area


def _mid_expansion(tube: Tube) -> float:
    """The inner wall's mean radial displacement (mm) within 3 mm of mid-length."""
    X = tube.wall.points()
    mid = np.abs(X[:, 0] - 15.0) < 3.0
    return float(np.mean(np.linalg.norm(tube.wall.points(tube.solid.u)[mid, 1:], axis=1)
                         - np.linalg.norm(X[mid, 1:], axis=1)))


@pytest.mark.parametrize("relief", ["capped", "free"])
def test_the_filler_tangent_is_a_compression_only_foundation(relief):
    """A linear elastic half tube under a uniform filler pressure P, with the filler's
    stiffness k per area (set_filler_tangent, anchored at rest). The wall moves away from
    the filler by w, which relieves k w of the pressure: at mid-length w = w0 / (1 + k w0
    / P), w0 the response of the same tube without a foundation. With a zero cap (a
    filler with no pressure to lose) the foundation gives nothing against moving away: w
    = w0, the thin ring's P ri rm / (E t) within 3 %. The mismatch between the loads and
    what the tube carries is the relief, k w / P."""
    blank = Blank(15.0, 0.3, 30.0, around=16, along=6, half=True)
    tube, area = _filled_tube(blank, filler_tangent=True)
    k = 50.0                    # N/mm³, about 3 x the tube's hoop stiffness E t / r²
    tube.set_filler_tangent(np.arange(len(area)), k * area, P * area * (relief == "capped"), anchored=True)
    assert tube.advance(0.0).converged
    w = _mid_expansion(tube)
    mismatch = tube.nodal_norm(tube.loads - tube.filler_forces()) / tube.nodal_norm(tube.loads)
    if relief == "free":
        ring = P * blank.inner_radius * (blank.inner_radius + blank.thickness / 2) / (E * blank.thickness)
        assert w == pytest.approx(ring, rel=0.03) and mismatch < 1e-9
        return
    free, _ = _filled_tube(blank, filler_tangent=False)
    assert free.advance(0.0).converged
    w0 = _mid_expansion(free)
    assert w == pytest.approx(w0 / (1 + k * w0 / P), rel=0.01)
    X, tri = tube.wall.points(), tube.wall.triangles          # the relief: ∫ k w dA, triangle by triangle
    expansion = np.linalg.norm(tube.wall.points(tube.solid.u)[:, 1:], axis=1) - np.linalg.norm(X[:, 1:], axis=1)
    relief = k * np.sum(area * expansion[tri].mean(axis=1))
    nodes = tube.X.reshape(-1, 3) if tube.X.ndim == 1 else tube.X
    outward = nodes * [0, 1, 1] / np.maximum(np.linalg.norm(nodes[:, 1:], axis=1, keepdims=True), 1e-12)
    carried = np.sum((tube.filler_forces() - tube.solid.point_forces).reshape(-1, 3) * outward)
    assert -carried == pytest.approx(relief, rel=0.02)
    assert 0.5 * relief / (P * area.sum()) < mismatch < k * expansion.max() / P


@pytest.mark.parametrize("softer", [1.0, 0.4])
def test_the_spring_answer_is_the_fillers_stiffness_over_the_springs(softer):
    """The same half tube, its springs k per area anchored at rest, the pressure P as point
    forces at each wall triangle's three quadrature points (barycentric 2/3, 1/6, 1/6).
    After the advance a filler ``softer`` times as stiff answers the wall's motion: its
    pressure falls by softer · k · (the expansion, interpolated from the corners) at
    the same points. Tube.spring_answer, the change of the loads over the springs'
    forces at that wall, is ``softer`` within 1 % (two routes to the same relief: point
    forces on the triangles, the foundation's surface integral)."""
    blank = Blank(15.0, 0.3, 30.0, around=16, along=6, half=True)
    tube, area = _filled_tube(blank, filler_tangent=True)
    X, tri = tube.wall.points(), tube.wall.triangles
    bary = np.tile(np.full((3, 3), 1 / 6) + np.eye(3) / 2, (len(tri), 1))
    which = np.repeat(np.arange(len(tri)), 3)
    at = np.einsum("kc,kcd->kd", bary, X[tri[which]])
    radial = at * [0, 1, 1] / np.linalg.norm(at[:, 1:], axis=1, keepdims=True)

    def load(pressure):
        tube.set_wall_forces(which, bary, (pressure * area[which] / 3)[:, None] * radial)
    k = 50.0
    load(P)
    tube.set_filler_tangent(np.arange(len(area)), k * area, P * area, anchored=True)
    assert tube.advance(0.0).converged
    expansion = (np.linalg.norm(tube.wall.points(tube.solid.u)[:, 1:], axis=1) - np.linalg.norm(X[:, 1:], axis=1))
    load(P - softer * k * np.einsum("kc,kc->k", bary, expansion[tri[which]]))
    assert tube.spring_answer() == pytest.approx(softer, rel=0.01)


@pytest.mark.parametrize("uniform", [1.0, 0.2])
def test_the_filler_network_is_a_foundation_of_point_springs(uniform):
    """The same half tube with the filler's stiffness as a network term (FillerNetwork):
    a spring k·area at each triangle's centre, the uniform wall mode's stiffness
    multiplied by ``uniform`` (S = D − (1 − uniform) D 1 1ᵀ D / 1ᵀD1, a dense matrix in
    the contacts' motions). At mid-length w = w0 / (1 + uniform k w0 / P), as the
    smeared foundation, within 3 % (the tube's ends are held, so its expansion is not
    purely the uniform mode). The Newton converges with at most two GMRES iterations per
    step (the local springs precondition it exactly, the softening is rank one), and
    the network's nodal forces add up to the contacts' (Σ N_i = 1)."""
    blank = Blank(15.0, 0.3, 30.0, around=16, along=6, half=True)
    tube, area = _filled_tube(blank, filler_tangent=True)
    free, _ = _filled_tube(blank, filler_tangent=False)
    assert free.advance(0.0).converged
    w0 = _mid_expansion(free)
    k = 50.0 * area
    centres = tube.wall.points()[tube.wall.triangles].mean(axis=1)
    radial = centres * [0, 1, 1] / np.linalg.norm(centres[:, 1:], axis=1, keepdims=True)

    def condensed(r):
        return k * r - (1 - uniform) * k * (k @ r) / k.sum()
    tube.set_filler_tangent(np.arange(len(area)), k, P * area, anchored=True,
                            network=(np.full((len(area), 3), 1 / 3), radial, condensed))
    inc = tube.advance(0.0)
    assert inc.converged
    assert all(r.linear_iterations <= 2 * r.iterations for r in inc.reports)
    assert _mid_expansion(tube) == pytest.approx(w0 / (1 + uniform * 50.0 * w0 / P), rel=0.03)
    carried = tube.filler_forces() - tube.solid.point_forces
    motion = tube._network.rows @ tube.solid.u.x.array          # along the normals, from rest (mm)
    expected = -np.sum(condensed(motion)[:, None] * radial, axis=0)
    np.testing.assert_allclose(carried.reshape(-1, 3).sum(axis=0), expected, rtol=1e-9, atol=1e-9 * P * area.sum())
