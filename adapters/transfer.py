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
