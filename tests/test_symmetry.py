"""The half model's symmetry plane in LIGGGHTS: a ball meets it as it would meet its
mirror image, and it holds no friction. Units: SI."""
from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from mpi4py import MPI

from adapters.constants import SYMMETRY_WALL
from adapters.dem import Dem, contact_properties, new_box
from adapters.liggghts import Liggghts
from meshes.tube import plane
from orchestrator.case import parse_case
from orchestrator.contact import ContactModel
from tests.conftest import ROOT

R, KN, RHO, MU = 1e-3, 2e5, 7300.0, 0.5


def scene(out, name: str, centres, walls: dict) -> Dem:
    """Balls of radius R at ``centres`` at rest, the walls named in ``walls`` (STL paths),
    the contact properties the scenes set (adapters.dem.contact_properties), friction MU
    between balls and at walls."""
    lmp = Liggghts(MPI.COMM_WORLD, log=out / f"{name}.log", screen=out / f"{name}.screen")
    dem = Dem(lmp, wall_model="model hooke/stiffness tangential history", wall_keywords="limitForce on",
              workdir=out)
    c = ContactModel(KN, KN, MU, MU, RHO * 4 / 3 * math.pi * R ** 3, damping=0.3)
    dem.run_template("setup.in", processors="* * *", box=new_box(-0.01, 0.01, -0.01, 0.01, -0.01, 0.01),
                     skin=2e-4, **contact_properties(c.kn, c.kt, c.gamma, c.gamma, MU, MU), timestep=1e-7,
                     gravity=0.0, thermo=10 ** 6)
    dem.define_pair_computes()
    dem.set_walls(walls)
    dem.add_balls(np.asarray(centres, float), 2 * R, RHO)
    return dem


@pytest.fixture(scope="module")
def planes(tmp_path_factory):
    out = tmp_path_factory.mktemp("symmetry")
    plane((-0.009, -0.009), (0.009, 0.009), 0.004).write_stl(out / "plane.stl")
    far = plane((-0.009, -0.009), (0.009, 0.009), 0.004)
    far.points[:, 2] = -0.009
    far.write_stl(out / "far.stl")
    return out


def test_a_ball_meets_the_symmetry_plane_as_its_mirror_image(planes):
    z = 0.9 * R
    half = scene(planes, "half", [[0.0, 0.0, z]], {SYMMETRY_WALL: planes / "plane.stl"})
    half.run(0)
    pair = scene(planes, "pair", [[0.0, 0.0, z], [0.0, 0.0, -z]], {"far": planes / "far.stl"})
    pair.run(0)
    f_half, f_pair = half.net_forces()[0], pair.net_forces()[0]
    assert f_half[2] == pytest.approx(2 * KN * (R - z), rel=1e-12)
    assert f_half == pytest.approx(f_pair, rel=1e-12, abs=1e-12)
    half.lmp.close()
    pair.lmp.close()


@pytest.mark.parametrize("wall, frictional", [(SYMMETRY_WALL, False), ("floor", True)])
def test_the_symmetry_plane_holds_no_friction(planes, wall, frictional):
    dem = scene(planes, f"slide_{wall}", [[0.0, 0.0, 0.9 * R]], {wall: planes / "plane.stl"})
    dem.set_velocities(np.array([[0.1, 0.0, 0.0]]))
    dem.run(20)
    _, walls = dem.contacts()
    tangential = np.linalg.norm(walls.force_tangential, axis=1)
    assert len(walls) == 1
    if frictional:
        assert tangential[0] > 1e-3 * np.linalg.norm(walls.force_normal[0])
    else:
        assert tangential[0] == 0.0
    dem.lmp.close()


def test_a_half_model_holds_half_the_filler():
    import tomllib

    data = tomllib.loads((ROOT / "cases" / "bulge.toml").read_text())
    full = parse_case(data).particle_count
    halved = copy.deepcopy(data)
    halved["symmetry"] = "half"
    mirrored = copy.deepcopy(data)
    mirrored["dem"]["mirrored_fill"] = True
    assert parse_case(halved).particle_count == pytest.approx(full / 2, abs=1)
    assert parse_case(mirrored).particle_count == 2 * parse_case(halved).particle_count
    assert parse_case(halved).mirror == 2


def test_the_accelerator_models_the_symmetry_plane_as_the_mirror_image():
    """Its network gives symmetry-plane contacts 2 kn, 2 kt and no friction, as LIGGGHTS."""
    from orchestrator.accelerator.network import network_from_contacts

    contact = ContactModel(KN, KN, 0.3, 0.2, mass=1e-5)
    stiffness, friction = contact.walls(np.array([0, 3, 1, 3]), symmetry=3)
    np.testing.assert_array_equal(stiffness, [1, 2, 1, 2])
    np.testing.assert_array_equal(friction, [0.2, 0, 0.2, 0])
    x = np.array([[0.0, 0.0, 0.9 * R], [0.0, 0.0, 3 * R]])
    net = network_from_contacts(np.full(2, R), x, np.zeros((0, 2)), np.zeros(0), np.array([0, 1]),
                                np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 4 * R]]), np.array([0.1 * R, 0.0]),
                                KN, KN, 0.3, friction[:2], wall_stiffness=stiffness[:2])
    np.testing.assert_array_equal(net.kn, [KN, 2 * KN])
    np.testing.assert_array_equal(net.friction, [0.2, 0.0])
    assert contact.walls(np.array([0, 3]), symmetry=None)[0].tolist() == [1, 1]
