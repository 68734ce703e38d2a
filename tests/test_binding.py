"""The LIGGGHTS binding and DEM adapter against independent computations."""
from __future__ import annotations

import numpy as np
import pytest

from meshes.tube import Centreline, tube_wall
from tests.oracles import point_triangle_distance, sphere_pairs


def test_pair_contacts_match_kdtree(small_scene):
    dem = small_scene.dem
    x, r = dem.positions(), dem.radii()
    ids = np.arange(1, len(x) + 1)
    expected = sphere_pairs(x, r, ids)
    pairs, _ = dem.contacts()
    got = {(int(min(a, b)), int(max(a, b))): d for a, b, d in zip(pairs.i, pairs.j, pairs.overlap)}
    assert len(got) > 50
    assert set(got) == set(expected)
    assert max(abs(got[k] - expected[k]) for k in got) < 1e-12
    # the reported positions and normals are those of the particles
    assert np.array_equal(pairs.xi, x[pairs.i - 1]) and np.array_equal(pairs.xj, x[pairs.j - 1])
    assert np.allclose(np.linalg.norm(pairs.normal, axis=1), 1.0)

    # at rest (no dashpot force) the normal force is the linear spring's: kn * overlap
    v, omega = dem.velocities(), dem.lmp.gather("omega", 3)
    dem.set_velocities(0 * v)
    dem.lmp.scatter("omega", 0 * omega)
    at_rest, _ = dem.contacts()
    fn = np.linalg.norm(at_rest.force_normal, axis=1)
    assert np.allclose(fn, small_scene.case.particles.kn * at_rest.overlap, rtol=1e-9)
    dem.set_velocities(v)
    dem.lmp.scatter("omega", omega)


def assert_wall_contacts_match(dem, mesh, name):
    """Wall contacts of ``name`` agree with point-to-triangle distances to ``mesh``."""
    x, r = dem.positions(), dem.radii()
    _, walls = dem.contacts()
    tri = mesh.points[mesh.triangles]
    on_mesh = walls.mesh == dem.wall_index(name)
    assert on_mesh.sum() > 10
    dist = {pid: point_triangle_distance(x[pid - 1], tri) for pid in range(1, len(x) + 1)}
    expected = {pid for pid, d in dist.items() if d.min() < r[pid - 1]}
    assert set(walls.particle[on_mesh].tolist()) == expected
    # a ball may touch several facets of the polygonal bore: one row per facet touched,
    # and the nearest facet is always among them
    for pid, t, overlap in zip(walls.particle[on_mesh], walls.triangle[on_mesh], walls.overlap[on_mesh]):
        assert overlap == pytest.approx(r[pid - 1] - dist[pid][t], abs=1e-12)
    for pid in expected:
        assert np.argmin(dist[pid]) in walls.triangle[on_mesh & (walls.particle == pid)]


def bore(scene, segments=None):
    tube = scene.case.tube
    return tube_wall(tube.bore_radius, Centreline(tube.straight_length), segments or tube.wall_segments)


def test_wall_contacts_match_triangle_distances(small_scene):
    assert_wall_contacts_match(small_scene.dem, bore(small_scene), "tube")


def test_memory_and_dump_routes_agree(small_scene):
    dem = small_scene.dem
    for a, b in zip(dem.contacts(route="memory"), dem.contacts(route="dump")):
        assert len(a) > 0 and len(a) == len(b)
        assert np.array_equal(a.force, b.force) and np.array_equal(a.overlap, b.overlap)


def test_positions_round_trip_bit_for_bit(small_scene):
    dem = small_scene.dem
    x0 = dem.positions()
    rng = np.random.default_rng(1)
    x1 = x0 + rng.uniform(-1e-6, 1e-6, x0.shape) * np.pi
    dem.set_positions(x1)
    assert np.array_equal(dem.positions(), x1)
    view = dem.lmp.atom("x")
    ids = dem.lmp.atom("id")
    assert np.array_equal(view, x1[ids - 1])
    v1 = rng.normal(size=x0.shape) * 1e-3
    dem.set_velocities(v1)
    assert np.array_equal(dem.velocities(), v1)
    dem.set_positions(x0)
    dem.set_velocities(np.zeros_like(v1))
    assert np.array_equal(dem.positions(), x0)


def test_mesh_swap_keeps_particles(small_scene, tmp_path):
    dem = small_scene.dem
    x0, n0 = dem.positions(), dem.lmp.natoms
    # the same bore meshed finer: another STL, whose facets lie closer to the circle
    finer = bore(small_scene, 2 * small_scene.case.tube.wall_segments)
    finer.write_stl(tmp_path / "finer.stl")
    dem.swap_mesh("tube", tmp_path / "finer.stl")
    assert dem.lmp.natoms == n0
    assert np.array_equal(dem.positions(), x0)
    assert_wall_contacts_match(dem, finer, "tube")
    dem.swap_mesh("tube", small_scene.out / "wall_tube.stl")
    assert np.array_equal(dem.positions(), x0)
    assert_wall_contacts_match(dem, bore(small_scene), "tube")


@pytest.mark.parametrize("steps_before", [0, 50], ids=["after-run-0", "after-run-50"])
def test_net_force_is_the_sum_of_contact_forces_and_gravity(small_scene, steps_before):
    """LIGGGHTS' per-particle force equals the contact lists summed per particle plus weight,
    also right after a run (the local computes would otherwise be stale)."""
    dem = small_scene.dem
    dem.run(steps_before)
    pairs, walls = dem.contacts()
    f = dem.net_forces()
    n = len(f)
    total = np.zeros((n, 3))
    np.add.at(total, pairs.i - 1, pairs.force)
    np.add.at(total, pairs.j - 1, -pairs.force)
    np.add.at(total, walls.particle - 1, walls.force)
    total[:, 0] -= small_scene.case.particles.mass * small_scene.case.dem.gravity
    scale = np.linalg.norm(pairs.force, axis=1).mean()
    assert np.abs(total - f).max() < 1e-9 * scale


def test_a_smooth_bores_contacts_are_the_forces_liggghts_applies(tmp_path):
    """tube.bore = "smooth" (LIGGGHTS' primitive cylinder, whose contacts LIGGGHTS does not
    list): the contacts the adapter computes for it, with the pair and cap lists and the
    weight, sum to LIGGGHTS' own net force on every ball at rest."""
    import copy

    from orchestrator.case import parse_case
    from orchestrator.scenes.compress import CompressScene
    from tests.conftest import SMALL_CASE

    data = copy.deepcopy(SMALL_CASE)
    data["tube"]["bore"] = "smooth"
    data["particles"].update(friction=0.0, wall_friction=0.0)
    scene = CompressScene(parse_case(data), tmp_path / "smooth.toml", tmp_path)
    scene.initialise()
    dem = scene.dem
    dem.set_velocities(np.zeros((dem.lmp.natoms, 3)))
    dem.set_angular_velocities(np.zeros((dem.lmp.natoms, 3)))    # at rest: no sliding damped
    pairs, walls = dem.contacts()
    bore = walls.mesh == dem.wall_index("tube")
    assert bore.sum() >= 3 and np.all(walls.triangle[bore] == -1)
    total = np.zeros((dem.lmp.natoms, 3))
    np.add.at(total, pairs.i - 1, pairs.force)
    np.add.at(total, pairs.j - 1, -pairs.force)
    np.add.at(total, walls.particle - 1, walls.force)
    total[:, 0] -= scene.case.particles.mass * scene.case.dem.gravity
    scale = np.linalg.norm(pairs.force, axis=1).mean()
    np.testing.assert_allclose(total, dem.net_forces(), atol=1e-9 * scale)
    scene.close()
