"""The tube alone pushed into the elbow die's bend (dolfinx, no filler): the leading
plug turns the front section with the die and rides its centreline; without it the free
front follows the bend by shearing, its section staying nearly square to the entry axis.
Units mm, degrees."""
from __future__ import annotations

import math

import numpy as np
import pytest

from fem.plug import pose
from meshes.tube import Centreline
from orchestrator.studies.push_bend import push


def test_the_plug_pose_follows_the_centreline_and_its_derivatives_are_the_difference_quotients():
    line = Centreline(40.0, 45.0, math.pi / 2, 30.0)
    for s in (10.0, 40.0, 40.0 + 45.0 * 0.3, 40.0 + 45.0 * math.pi / 2 + 5.0):
        c, Q, dc, dQ = pose(line, s)
        np.testing.assert_allclose(c, line.at([s])[0], atol=1e-12)
        np.testing.assert_allclose(Q.T @ Q, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(Q[:, 0], dc, atol=1e-12)       # the axis along the tangent
        h = 1e-6
        c1, Q1, _, _ = pose(line, s + h)
        np.testing.assert_allclose((c1 - c) / h, dc, atol=1e-6)
        np.testing.assert_allclose((Q1 - Q) / h, dQ, atol=1e-6)


@pytest.mark.slow
def test_the_leading_plug_turns_the_front_section_with_the_die():
    plugged = push(plug=3.0, stroke=1.5, step=0.5, say=lambda *a, **k: None)[-1]
    free = push(plug=0.0, stroke=1.5, step=0.5, say=lambda *a, **k: None)[-1]
    assert plugged["converged"] and free["converged"]
    assert plugged["front_rotation_deg"] >= 0.85 * plugged["die_angle_deg"], plugged
    assert plugged["off_centreline_mm"] <= 0.01, plugged
    assert free["front_rotation_deg"] <= 0.1 * free["die_angle_deg"], free
