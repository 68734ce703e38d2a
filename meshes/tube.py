"""The tube's inner wall, end caps and punch as triangle meshes (gmsh), written as STL.

Units: m. The centreline starts at the origin and runs along +x for the entry
straight, bends towards +y about the axis (x = L, y = R, z-direction) through the bend
angle, then runs straight again. z = 0 is the bend plane (the symmetry plane).
Wall normals point into the bore; cap normals point into the tube.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import gmsh
import meshio
import numpy as np


@dataclass(frozen=True)
class Centreline:
    """Entry straight, torus arc and exit straight of the tube axis (m, rad)."""
    straight_length: float
    bend_radius: float = 0.0
    bend_angle: float = 0.0
    exit_length: float = 0.0

    def arc_end(self) -> tuple[np.ndarray, np.ndarray]:
        """End point and unit tangent of the arc (the exit straight's start)."""
        L, R, a = self.straight_length, self.bend_radius, self.bend_angle
        return np.array([L + R * math.sin(a), R * (1 - math.cos(a)), 0.0]), np.array([math.cos(a), math.sin(a), 0.0])

    def end(self) -> tuple[np.ndarray, np.ndarray]:
        """End point and unit tangent of the centreline."""
        p, t = self.arc_end()
        return p + self.exit_length * t, t

    def at(self, s: np.ndarray) -> np.ndarray:
        """Points (k, 3) at arc lengths ``s`` (k,) from the start (beyond the exit straight's
        end, along its tangent)."""
        L, R, a = self.straight_length, self.bend_radius, self.bend_angle
        s = np.asarray(s, float)
        phi = np.clip((s - L) / R, 0.0, a) if R > 0 else np.zeros_like(s)
        out = np.stack([np.minimum(s, L) + R * np.sin(phi), R * (1 - np.cos(phi)), 0 * s], axis=1)
        beyond = np.maximum(s - L - R * a, 0.0)
        return out + beyond[:, None] * np.array([math.cos(a), math.sin(a), 0.0])

    def axis_point(self, x: np.ndarray) -> np.ndarray:
        """The centreline point nearest to each of the points ``x`` (n, 3)."""
        L, R, a = self.straight_length, self.bend_radius, self.bend_angle
        out = np.zeros_like(x)
        out[:, 0] = np.clip(x[:, 0], 0.0, L)
        if a > 0:
            c = np.array([L, R, 0.0])
            phi = np.arctan2(x[:, 0] - L, R - x[:, 1])
            in_arc = (phi > 0) & (phi < a) & (x[:, 0] > L)
            out[in_arc] = c + R * np.stack([np.sin(phi[in_arc]), -np.cos(phi[in_arc]),
                                            0 * phi[in_arc]], axis=1)
            pe, t = self.end()
            start = pe - self.exit_length * t
            s = (x - start) @ t
            past = s > 0
            out[past] = start + np.clip(s[past], 0, self.exit_length)[:, None] * t
        return out


@dataclass
class TriMesh:
    points: np.ndarray      # (n, 3) m
    triangles: np.ndarray   # (m, 3) vertex indices

    def normals(self) -> np.ndarray:
        p = self.points[self.triangles]
        n = np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    def centroids(self) -> np.ndarray:
        return self.points[self.triangles].mean(axis=1)

    def area(self) -> float:
        p = self.points[self.triangles]
        return 0.5 * float(np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1).sum())

    def oriented(self, towards: np.ndarray) -> "TriMesh":
        """Triangles reordered so that each normal points towards ``towards`` (m, 3)."""
        flip = np.einsum("ij,ij->i", self.normals(), towards - self.centroids()) < 0
        tri = self.triangles.copy()
        tri[flip] = tri[flip][:, ::-1]
        return TriMesh(self.points, tri)

    def write_stl(self, path: Path):
        meshio.write_points_cells(str(path), self.points, [("triangle", self.triangles)],
                                  file_format="stl", binary=False)


def _circle_at_origin(radius: float) -> int:
    """An OCC circle of ``radius`` centred on the origin in the plane x = 0."""
    c = gmsh.model.occ.addCircle(0, 0, 0, radius)
    gmsh.model.occ.rotate([(1, c)], 0, 0, 0, 0, 1, 0, math.pi / 2)
    gmsh.model.occ.synchronize()
    return c


def _collect(dim: int) -> TriMesh:
    """Triangles of every entity of dimension ``dim`` in the present gmsh model."""
    tags, coords, _ = gmsh.model.mesh.getNodes()
    index = {t: k for k, t in enumerate(tags)}
    tris = []
    for _, tag in gmsh.model.getEntities(dim):
        types, _, nodes = gmsh.model.mesh.getElements(dim, tag)
        for etype, enodes in zip(types, nodes):
            if etype == 2:
                tris.append(np.vectorize(index.get)(enodes.reshape(-1, 3)))
    points = coords.reshape(-1, 3)
    tri = np.concatenate(tris)
    used = np.unique(tri)
    remap = np.full(len(points), -1)
    remap[used] = np.arange(len(used))
    return TriMesh(points[used], remap[tri])


def _session():
    gmsh.initialize(["gmsh", "-v", "0"])
    gmsh.model.add("tube")


def tube_wall(radius: float, line: Centreline, segments: int) -> TriMesh:
    """Structured triangle mesh of the bore surface of ``radius`` along ``line``.

    ``segments`` elements around; axial element length about the same as around.
    """
    if segments < 8:
        raise ValueError(f"segments = {segments}: at least 8 around the circumference")
    h = 2 * math.pi * radius / segments
    _session()
    try:
        occ = gmsh.model.occ
        c = _circle_at_origin(radius)
        gmsh.model.mesh.setTransfiniteCurve(c, segments + 1)
        pieces = [(1, c)]
        out = occ.extrude(pieces, line.straight_length, 0, 0,
                          numElements=[max(1, round(line.straight_length / h))])
        end = [d for d in out if d[0] == 1][0]
        if line.bend_angle > 0:
            arc = line.bend_radius * line.bend_angle
            out = occ.revolve([end], line.straight_length, line.bend_radius, 0, 0, 0, 1,
                              line.bend_angle, numElements=[max(1, round(arc / h))])
            end = [d for d in out if d[0] == 1][0]
            if line.exit_length > 0:
                _, t = line.end()
                out = occ.extrude([end], *(line.exit_length * t),
                                  numElements=[max(1, round(line.exit_length / h))])
        occ.synchronize()
        gmsh.model.mesh.generate(2)
        mesh = _collect(2)
    finally:
        gmsh.finalize()
    return mesh.oriented(line.axis_point(mesh.centroids()))


def disc(radius: float, centre: np.ndarray, normal: np.ndarray, segments: int, half: bool = False) -> TriMesh:
    """A flat disc (end cap or punch face) with ``segments`` edges around; normal as given.
    ``half``: only its z >= 0 half (``segments`` / 2 edges on the arc), for a half model
    cut on z = 0; the normal must then lie in that plane."""
    _session()
    try:
        occ = gmsh.model.occ
        if half:
            # The arc from +y over +z to −y in the plane x = 0 (after the rotation about y).
            arc = occ.addCircle(0, 0, 0, radius, angle1=math.pi / 2, angle2=3 * math.pi / 2)
            occ.rotate([(1, arc)], 0, 0, 0, 0, 1, 0, math.pi / 2)
            occ.synchronize()
            ends = [tag for _, tag in gmsh.model.getBoundary([(1, arc)])]
            cut = occ.addLine(ends[1], ends[0])
            occ.synchronize()
            gmsh.model.mesh.setTransfiniteCurve(arc, segments // 2 + 1)
            loop = occ.addCurveLoop([arc, cut])
        else:
            c = _circle_at_origin(radius)
            gmsh.model.mesh.setTransfiniteCurve(c, segments + 1)
            loop = occ.addCurveLoop([c])
        occ.addPlaneSurface([loop])
        occ.synchronize()
        gmsh.option.setNumber("Mesh.MeshSizeMax", 2 * math.pi * radius / segments)
        gmsh.model.mesh.generate(2)
        mesh = _collect(2)
    finally:
        gmsh.finalize()
    normal = np.asarray(normal, float) / np.linalg.norm(normal)
    if half and abs(normal[2]) > 1e-12:
        raise ValueError(f"disc: the normal {normal.tolist()} of a half disc must lie in the plane z = 0")
    rot = _rotation_from_x(normal)
    points = mesh.points @ rot.T + np.asarray(centre, float)
    m = TriMesh(points, mesh.triangles)
    return m.oriented(m.centroids() + normal)


def plane(lo: tuple[float, float], hi: tuple[float, float], cell: float) -> TriMesh:
    """The rectangle lo <= (x, y) <= hi of the plane z = 0 in squares of about ``cell``,
    two triangles each, normal +z (the symmetry wall of a half model)."""
    nx, ny = (max(1, math.ceil((h - l) / cell)) for l, h in zip(lo, hi))
    gx, gy = np.meshgrid(np.linspace(lo[0], hi[0], nx + 1), np.linspace(lo[1], hi[1], ny + 1), indexing="ij")
    points = np.c_[gx.ravel(), gy.ravel(), np.zeros(gx.size)]
    k = (np.arange(nx)[:, None] * (ny + 1) + np.arange(ny)[None, :]).ravel()
    triangles = np.r_[np.c_[k, k + ny + 1, k + ny + 2], np.c_[k, k + ny + 2, k + 1]]
    m = TriMesh(points, triangles)
    return m.oriented(m.centroids() + [0.0, 0.0, 1.0])


def _rotation_from_x(n: np.ndarray) -> np.ndarray:
    """Rotation matrix taking +x onto the unit vector ``n``."""
    x = np.array([1.0, 0.0, 0.0])
    v = np.cross(x, n)
    c = float(x @ n)
    if np.linalg.norm(v) < 1e-12:
        return np.eye(3) if c > 0 else np.diag([-1.0, -1.0, 1.0])
    k = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
    return np.eye(3) + k + k @ k / (1 + c)
