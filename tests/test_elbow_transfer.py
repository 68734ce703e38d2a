"""Elbow transfers as arrays (no solver): the balls carried with the tube's sections,
the front plug's load on the face nodes, the die centreline. Units as in adapters.fem and fem.sections."""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from adapters.fem import carry as transport
from fem.sections import ring_layout, section_frames
from fem.wall import plug_loads
from meshes.tube import Centreline


def straight_rings(radius=2.0, length=10.0, stations=11, around=16):
    angle = np.linspace(-math.pi, math.pi, around, endpoint=False)
    x = np.array([[s, radius * math.cos(a), radius * math.sin(a)] for s in np.linspace(0, length, stations)
                  for a in angle])
    return x, angle


def test_rings_are_stations_by_angle():
    x, angle = straight_rings()
    rng = np.random.default_rng(0)
    order = rng.permutation(len(x))
    rings = ring_layout(x[order])
    assert rings.shape == (11, 16)
    np.testing.assert_allclose(x[order][rings][:, :, 0], np.linspace(0, 10, 11)[:, None].repeat(16, 1))
    np.testing.assert_allclose(np.arctan2(x[order][rings[3], 2], x[order][rings[3], 1]), angle)


def test_transport_is_exact_for_a_rigid_motion():
    """Balls inside and beyond the ends move with the tube as one rigid body."""
    x, angle = straight_rings()
    rings = ring_layout(x)
    rot = Rotation.from_rotvec([0.3, -0.2, 0.5]).as_matrix()
    shift = np.array([1.0, 2.0, 3.0])
    moved = x @ rot.T + shift
    rng = np.random.default_rng(1)
    balls = np.c_[rng.uniform(-1, 11, 300), rng.uniform(-1.3, 1.3, (300, 2))]
    out = transport(balls, section_frames(x[rings], angle), section_frames(moved[rings], angle))
    np.testing.assert_allclose(out, balls @ rot.T + shift, atol=1e-12)


def test_transport_follows_a_bend_continuously():
    """Each ring turned about the bend axis by an angle growing along the tube: a ball on
    a ring plane moves exactly with that ring; between rings the map is continuous."""
    x, angle = straight_rings(stations=21)
    rings = ring_layout(x)
    R = 20.0
    bent = x.copy()
    phi = x[:, 0] / R * 0.5
    bent[:, 0] = (R - x[:, 1]) * np.sin(phi)
    bent[:, 1] = R - (R - x[:, 1]) * np.cos(phi)
    frames0, frames1 = section_frames(x[rings], angle), section_frames(bent[rings], angle)
    on_ring = np.array([[5.0, 0.7, -0.4]])
    out = transport(on_ring, frames0, frames1)
    p5 = 5.0 / R * 0.5
    c, Rm = frames1
    k = 10    # the ring at x = 5
    np.testing.assert_allclose(out[0], c[k] + Rm[k] @ (frames0[1][k].T @ (on_ring[0] - frames0[0][k])), atol=1e-9)
    assert abs(out[0, 0] - (R - 0.7) * math.sin(p5)) < 0.01
    line = np.c_[np.linspace(0.2, 9.8, 500), np.full(500, 0.5), np.zeros(500)]
    jumps = np.linalg.norm(np.diff(transport(line, frames0, frames1), axis=0), axis=1)
    assert jumps.max() < 3 * np.linalg.norm(np.diff(line, axis=0), axis=1).max()


def test_plug_loads_keep_force_and_moment():
    rng = np.random.default_rng(2)
    points = rng.normal(size=(60, 3))
    centre, force, moment = points.mean(axis=0), rng.normal(size=3), rng.normal(size=3)
    f = plug_loads(points, centre, force, moment)
    np.testing.assert_allclose(f.sum(axis=0), force, atol=1e-12)
    np.testing.assert_allclose(np.cross(points - centre, f).sum(axis=0), moment, atol=1e-12)


def test_centreline_points_at_arc_length():
    line = Centreline(10.0, 5.0, math.pi / 2, 3.0)
    p = line.at(np.array([4.0, 10 + 5 * math.pi / 4, 10 + 5 * math.pi / 2 + 3]))
    np.testing.assert_allclose(p[0], [4, 0, 0])
    np.testing.assert_allclose(p[1], [10 + 5 * math.sin(math.pi / 4), 5 - 5 * math.cos(math.pi / 4), 0])
    np.testing.assert_allclose(p[2], line.end()[0], atol=1e-12)
