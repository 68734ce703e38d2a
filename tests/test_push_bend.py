"""The tube alone pushed into the elbow die's bend (dolfinx, no filler): the leading
plug turns the front section with the die; without it the free front follows the bend
by shearing, its section staying nearly square to the entry axis. Units mm, degrees."""
from __future__ import annotations

from fem.push_bend import push


def test_the_leading_plug_turns_the_front_section_with_the_die():
    plugged = push(plug=3.0, stroke=1.5, step=0.5, say=lambda *a, **k: None)[-1]
    free = push(plug=0.0, stroke=1.5, step=0.5, say=lambda *a, **k: None)[-1]
    assert plugged["converged"] and free["converged"]
    assert plugged["front_rotation_deg"] >= 0.6 * plugged["die_angle_deg"], plugged
    assert free["front_rotation_deg"] <= 0.1 * free["die_angle_deg"], free
