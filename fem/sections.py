"""The tube's cross-sections: the inner wall's nodes as rings, each ring's centre and
frame, and the shape measures of push-bending read off them (ovality, wall thickness,
the inner arc's distance from the die centreline, wrinkling, bend-plane asymmetry).

Units: mm. The blank is straight along x in its reference configuration; angle 0 about
its axis is +y, the bend's inside; z = 0 is the bend plane.
"""
from __future__ import annotations

import math

import numpy as np


def ring_layout(reference: np.ndarray, half: bool = False) -> np.ndarray:
    """The wall nodes of a straight blank (axis x) as rings: indices (stations, around)
    into ``reference`` (n, 3), stations by increasing x, each ring by angle about x from
    +y (``half``: the z >= 0 half, angles 0 to π, the cut's nodes at both ends)."""
    x = np.round(reference[:, 0], 9)
    stations = np.unique(x)
    rings = [np.flatnonzero(x == s) for s in stations]
    if len({len(r) for r in rings}) != 1:
        raise ValueError("wall nodes do not form rings of equal size")
    angle = np.arctan2(np.abs(reference[:, 2]) if half else reference[:, 2], reference[:, 1])
    return np.array([r[np.argsort(angle[r])] for r in rings])


def section_frames(rings: np.ndarray, angle: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Centre (s, 3) and orthonormal frame (s, 3, 3) of each ring of points (s, a, 3):
    columns tangent t (the normal of the ring's best-fit plane, pointing from ring to
    ring), e1 (the ring's cos-weighted direction, angles ``angle`` (a,) of its nodes in
    the blank), e2 = t × e1."""
    c = rings.mean(axis=1)
    t = np.linalg.svd(rings - c[:, None])[2][:, -1]
    t *= np.sign(np.einsum("sd,sd->s", t, np.gradient(c, axis=0)))[:, None]
    e1 = np.einsum("a,sad->sd", np.cos(angle), rings - c[:, None])
    e1 -= np.einsum("sd,sd->s", e1, t)[:, None] * t
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    return c, np.stack([t, e1, np.cross(t, e1)], axis=2)


class Sections:
    """The rings of one tube's inner wall, from its nodes' reference positions (n, 3) in
    the wall's order; ``half``: a half model's half rings, completed by their mirror
    images in z = 0 wherever whole rings are needed."""

    def __init__(self, reference: np.ndarray, half: bool = False):
        self.reference, self.half = reference, half
        self.rings = ring_layout(reference, half=half)
        first = self.ring_points(reference)[0]
        self.angle = np.arctan2(first[:, 2], first[:, 1])      # of each position of ring_points
        a = self.angle
        self.mirror = np.abs(np.angle(np.exp(1j * (a[:, None] + a[None, :])))).argmin(axis=1)   # angle −a for a

    def ring_points(self, points: np.ndarray) -> np.ndarray:
        """Whole rings (stations, around, 3) of the wall nodes ``points`` (n, 3), in
        angle order from +y: a half model's half rings completed by their mirror images
        in z = 0 (the cut's nodes once)."""
        rings = points[self.rings]
        if not self.half:
            return rings
        return np.concatenate([rings, rings[:, -2:0:-1] * [1.0, 1.0, -1.0]], axis=1)

    def frames(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Section centres (s, 3) and frames (s, 3, 3) of the wall nodes ``points``."""
        return section_frames(self.ring_points(points), self.angle)

    def bend_angle(self, points: np.ndarray) -> float:
        """Rotation of the front ring's tangent from the entry axis (deg)."""
        _, R = self.frames(points)
        return math.degrees(math.acos(np.clip(R[-1][0, 0], -1.0, 1.0)))

    def shape(self, points: np.ndarray, thickness_ratio: np.ndarray, die_distance, entry_length: float) -> dict:
        """Per ring of the wall ``points`` (reference position along the blank): ovality,
        max − min over the ring's diameters (node to opposite node) of D / D_reference (so
        the polygonal mesh reads 0 when round); the wall thickness ratio t / t0 at each
        node ``thickness_ratio`` (min, max); the inner-arc line's distance from the die
        centreline, ``die_distance(points)`` (r_i when the wall is undisturbed).
        Wrinkling indicator: the largest second difference of that distance over the rings
        in the bend, beyond the die's ``entry_length``. Asymmetry: the largest distance of
        a node from its mirror partner's image in the bend plane z = 0 (0 in a half model,
        whose rings are mirrored: a full model that breaks that symmetry is one a half
        model cannot follow)."""
        rings = self.ring_points(points)
        half = len(self.angle) // 2

        def diameters(r):
            return np.linalg.norm(r[:, :half] - r[:, half:], axis=2)
        relative = diameters(rings) / diameters(self.ring_points(self.reference))
        ratio = thickness_ratio[self.rings]
        t_min, t_max = np.nanmin(ratio, axis=1), np.nanmax(ratio, axis=1)
        inner = rings[:, np.argmin(np.abs(self.angle))]   # angle 0: +y, the bend's inside
        distance = die_distance(inner)
        in_bend = (inner[:, 0] > entry_length)[1:-1]
        second = np.abs(distance[1:-1] - 0.5 * (distance[:-2] + distance[2:]))
        return {"position_mm": self.reference[self.rings[:, 0], 0],
                "ovality": relative.max(axis=1) - relative.min(axis=1),
                "thickness_min": t_min, "thickness_max": t_max, "inner_arc_distance_mm": distance,
                "wrinkle_mm": float(second[in_bend].max()) if in_bend.any() else 0.0,
                "asymmetry_mm": float(np.linalg.norm(rings - rings[:, self.mirror] * [1.0, 1.0, -1.0],
                                                     axis=2).max())}
