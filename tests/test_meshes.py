"""Tube, cap and punch meshes: orientation, geometry, and LIGGGHTS reads them without warnings."""
from __future__ import annotations

import math

import numpy as np
import pytest

from meshes.tube import Centreline, disc, plane, tube_wall
from tests.conftest import cli

RI = 0.0147
BENT = Centreline(0.03, 0.045, math.pi / 2, 0.03)


@pytest.mark.parametrize("line", [Centreline(0.02), BENT], ids=["straight", "bent"])
def test_wall_normals_point_into_the_bore(line):
    m = tube_wall(RI, line, 48)
    c = m.centroids()
    inward = line.axis_point(c) - c
    assert np.all(np.einsum("ij,ij->i", m.normals(), inward) > 0)
    # every vertex lies on the bore radius around the centreline
    assert np.abs(np.linalg.norm(m.points - line.axis_point(m.points), axis=1) - RI).max() < 1e-12


def test_wall_area_is_the_inscribed_polygon_area():
    n, length = 48, 0.02
    m = tube_wall(RI, Centreline(length), n)
    polygon_perimeter = 2 * n * RI * math.sin(math.pi / n)
    assert m.area() == pytest.approx(polygon_perimeter * length, rel=1e-12)


def test_bent_wall_area_matches_the_torus_section():
    m = tube_wall(RI, BENT, 96)
    exact = 2 * math.pi * RI * (0.06 + 0.045 * math.pi / 2)  # Pappus: the torus part has the same area
    assert m.area() == pytest.approx(exact, rel=2e-3)


def test_cap_faces_the_tube():
    d = disc(RI, [0.02, 0, 0], [-1, 0, 0], 48)
    assert np.allclose(d.normals(), [-1, 0, 0])
    assert np.allclose(d.points[:, 0], 0.02)
    assert d.area() == pytest.approx(48 / 2 * RI ** 2 * math.sin(2 * math.pi / 48), rel=1e-9)


@pytest.mark.parametrize("normal", [[1, 0, 0], [-1, 0, 0]])
def test_half_cap_is_the_z_positive_half_of_the_cap(normal):
    full, half = disc(RI, [0.02, 0, 0], normal, 48), disc(RI, [0.02, 0, 0], normal, 48, half=True)
    assert np.allclose(half.normals(), normal)
    assert half.points[:, 2].min() > -1e-15 and half.points[:, 2].max() == pytest.approx(RI)
    assert half.area() == pytest.approx(full.area() / 2, rel=1e-9)
    with pytest.raises(ValueError, match="plane z = 0"):
        disc(RI, [0, 0, 0], [0, 0, 1], 48, half=True)


def test_symmetry_plane_covers_its_rectangle_facing_plus_z():
    m = plane((-0.01, -0.02), (0.05, 0.02), 0.007)
    assert np.allclose(m.normals(), [0, 0, 1]) and np.all(m.points[:, 2] == 0)
    assert m.area() == pytest.approx(0.06 * 0.04, rel=1e-12)
    assert np.allclose(m.points.min(axis=0), [-0.01, -0.02, 0]) and np.allclose(m.points.max(axis=0), [0.05, 0.02, 0])


def test_liggghts_reads_the_meshes_without_warnings(tmp_path):
    tube_wall(RI, Centreline(0.02), 48).write_stl(tmp_path / "straight.stl")
    tube_wall(RI, BENT, 48).write_stl(tmp_path / "bent.stl")
    disc(RI, [0, 0, 0], [1, 0, 0], 48).write_stl(tmp_path / "cap.stl")
    deck = tmp_path / "in.meshes"
    deck.write_text(f"""atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
region box block -0.02 0.12 -0.02 0.12 -0.02 0.02 units box
create_box 1 box
fix m1 all property/global kn peratomtypepair 1 1e5
fix m2 all property/global kt peratomtypepair 1 1e5
fix m3 all property/global gamman peratomtypepair 1 0
fix m4 all property/global gammat peratomtypepair 1 0
fix m5 all property/global coefficientFriction peratomtypepair 1 0.1
pair_style gran model hooke/stiffness tangential history
pair_coeff * *
neighbor 0.001 bin
neigh_modify delay 0
create_atoms 1 single 0.01 0 0
set atom 1 diameter 0.002 density 7000
fix straight all mesh/surface file {tmp_path / 'straight.stl'} type 1
fix bent all mesh/surface file {tmp_path / 'bent.stl'} type 1
fix cap all mesh/surface file {tmp_path / 'cap.stl'} type 1
fix walls all wall/gran model hooke/stiffness tangential history mesh n_meshes 3 meshes straight bent cap
run 0
""")
    r = cli("dem-script", deck, "--log", tmp_path / "log", cwd=tmp_path)
    assert r.returncode == 0, r.stderr
    log = (tmp_path / "log").read_text()
    assert "WARNING" not in log and "WARNING" not in r.stdout
    assert "Loop time" in log
