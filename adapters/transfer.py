"""FEM ↔ DEM transfer: the FEM inner wall as LIGGGHTS' wall mesh, and LIGGGHTS' wall
contact forces back onto that wall's triangles.

Units at this boundary: the DEM side is SI (m, N), the FEM side mm and N. The wall STL
LIGGGHTS reads is :class:`fem.transfer.InnerWall`'s triangles in their own order, so
LIGGGHTS' triangle id of a wall contact is the FEM triangle, and each force goes to
that triangle's FEM nodes (:meth:`fem.transfer.InnerWall.to_nodes`) with the
barycentric weights of its contact point: Σ F and Σ X × F are kept.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from adapters.dem import WallContacts
from meshes.tube import TriMesh

MM = 1e-3   # m per mm


def barycentric(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric weights (k, 3) of points (k, 3) projected onto the planes of their
    triangles, corners (k, 3, 3)."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    e1, e2, d = b - a, c - a, points - a
    g11, g12, g22 = (np.einsum("ij,ij->i", p, q) for p, q in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("ij,ij->i", d, e1), np.einsum("ij,ij->i", d, e2)
    det = g11 * g22 - g12 ** 2
    w1 = (g22 * r1 - g12 * r2) / det
    w2 = (g11 * r2 - g12 * r1) / det
    return np.stack([1 - w1 - w2, w1, w2], axis=1)


def wall_mesh(points_mm: np.ndarray, triangles: np.ndarray) -> TriMesh:
    """The FEM wall (vertices in mm) as the DEM's mesh, in m, triangles in FEM order."""
    return TriMesh(points_mm * MM, triangles)


def wall_loads(walls: WallContacts, mesh_index: int, points_mm: np.ndarray, triangles: np.ndarray):
    """The contacts on wall ``mesh_index`` as (triangle (k,), barycentric (k, 3), force
    on the wall (k, 3) N), the contact points located in the deformed FEM triangles."""
    on = walls.mesh == mesh_index
    tri = walls.triangle[on]
    if len(tri) and (tri.min() < 0 or tri.max() >= len(triangles)):
        raise ValueError(f"wall contact on triangle {tri.max()} of a wall of {len(triangles)} triangles")
    corners = points_mm[triangles[tri]]
    return tri, barycentric(walls.point[on] / MM, corners), -walls.force[on]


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


def transport(x: np.ndarray, before: tuple, after: tuple) -> np.ndarray:
    """Points x (k, 3) carried with the tube's sections from frames ``before`` to
    ``after`` (each (centres (s, 3), frames (s, 3, 3)) of :func:`section_frames`): each
    point's coordinates in the two rings around it, moved with those rings and blended
    by its axial position between them; beyond the end rings, with the end ring. Exact
    for a rigid motion of the whole tube."""
    ca, Ra = before
    cb, Rb = after
    s = len(ca)
    k = cKDTree(ca).query(x)[1]
    dk = np.einsum("kd,kd->k", x - ca[k], Ra[k][:, :, 0])
    j = np.clip(np.where(dk >= 0, k + 1, k - 1), 0, s - 1)
    dj = np.einsum("kd,kd->k", x - ca[j], Ra[j][:, :, 0])
    between = (j != k) & (np.sign(dj) != np.sign(dk))
    wk = np.where(between, np.abs(dj) / np.maximum(np.abs(dj) + np.abs(dk), 1e-300), 1.0)

    def carried(i):
        local = np.einsum("kdc,kd->kc", Ra[i], x - ca[i])
        return cb[i] + np.einsum("kdc,kc->kd", Rb[i], local)
    return wk[:, None] * carried(k) + (1 - wk)[:, None] * carried(j)

