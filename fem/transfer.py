"""Forces from the DEM onto the FEM, and the FEM's inner wall as a triangle surface for the DEM.

Units: mm, N. Total Lagrangian: points are given in the reference configuration (the
mesh geometry); the displacement u is a Function in V = VectorFunctionSpace(mesh,
("Lagrange", 2)) on the hex8 mesh of ``meshes.blank``. A nodal force array has the
layout of ``Function.x.array`` of V: (owned + ghost block dofs) × 3 components. Like an
assembled vector before its reverse scatter, it may hold contributions on ghost dofs:
add them to their owners with ``scatter_reverse`` (``la.ScatterMode.add``) under MPI.
"""
from __future__ import annotations

from pathlib import Path

import basix
import numpy as np
from dolfinx import geometry
from mpi4py import MPI

from meshes.blank import INNER
from meshes.tube import TriMesh


def nodal_forces(V, points: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Consistent nodal forces f_i = Σ_p N_i(X_p) F_p (N) of point forces ``forces``
    (k, 3) N at reference points ``points`` (k, 3) mm.

    A point uses the P2 basis of the cell containing it; a point in no cell (just off the
    solid) uses the closest cell, its basis extrapolated to the point, which still keeps
    Σ N_i = 1 and Σ N_i X_i = X_p, so Σ F and Σ X × F are conserved.

    MPI: every rank must be given the same points. Each point is taken by one rank only:
    the lowest rank owning a cell that contains it, or else the rank owning the closest
    cell (owned cells only; ghost cells are never used). Only run serially so far.
    """
    points = np.ascontiguousarray(points, dtype=float).reshape(-1, 3)
    forces = np.asarray(forces, dtype=float).reshape(-1, 3)
    cells = _owning_cells(V.mesh, points)
    mine = cells >= 0
    return _scatter(V, cells[mine], points[mine], forces[mine])


def _owning_cells(mesh, points: np.ndarray) -> np.ndarray:
    """The local cell each point is applied in on this rank, −1 where another rank takes it."""
    comm, tdim = mesh.comm, mesh.topology.dim
    owned = np.arange(mesh.topology.index_map(tdim).size_local, dtype=np.int32)
    tree = geometry.BoundingBoxTree(mesh, tdim, owned)
    hits = geometry.compute_colliding_cells(mesh, geometry.compute_collisions(tree, points), points)
    offsets = hits.offsets
    found = np.diff(offsets) > 0
    cells = np.full(len(points), -1, dtype=np.int32)
    cells[found] = hits.array[offsets[:-1][found]]
    distance = np.where(found, 0.0, np.inf)
    if not found.all():
        off = points[~found]
        closest = geometry.compute_closest_entity(tree, geometry.create_midpoint_tree(mesh, tdim, owned), mesh, off)
        cells[~found] = closest
        distance[~found] = geometry.squared_distance(mesh, tdim, closest, off)
    best = distance.copy()
    comm.Allreduce(MPI.IN_PLACE, best, op=MPI.MIN)
    claim = np.where(distance == best, comm.rank, comm.size).astype(np.int32)
    comm.Allreduce(MPI.IN_PLACE, claim, op=MPI.MIN)
    return np.where(claim == comm.rank, cells, -1)


def _scatter(V, cells: np.ndarray, points: np.ndarray, forces: np.ndarray) -> np.ndarray:
    """Nodal force array of forces (k, 3) at reference points (k, 3), each in its local cell."""
    index_map = V.dofmap.index_map
    f = np.zeros((index_map.size_local + index_map.num_ghosts, 3))
    if len(cells) == 0:  # basix aborts the process when tabulating at no points
        return f.ravel()
    geo = V.mesh.geometry
    order = np.argsort(cells, kind="stable")
    cells, points, forces = cells[order], points[order], forces[order]
    _, starts = np.unique(cells, return_index=True)
    ref = np.empty_like(points)
    for a, b in zip(starts, np.r_[starts[1:], len(cells)]):
        ref[a:b] = geo.cmap.pull_back(points[a:b], geo.x[geo.dofmap.links(cells[a])])
    basis = V.element.basix_element.tabulate(0, ref)[0, :, :, 0]  # (k, dofs per cell)
    cell_dofs = V.dofmap.list.array.reshape(-1, basis.shape[1])[cells]
    np.add.at(f, cell_dofs.ravel(), (basis[:, :, None] * forces[:, None, :]).reshape(-1, 3))
    return f.ravel()


def plug_loads(points: np.ndarray, centre: np.ndarray, force: np.ndarray, moment: np.ndarray) -> np.ndarray:
    """Nodal forces (n, 3) on ``points`` (n, 3) of a face carrying a rigid plug: the
    least-squares-smallest set with Σ f = ``force`` and Σ (p − centre) × f = ``moment``."""
    r = points - centre
    n = len(points)
    A = np.zeros((6, 3 * n))
    for d in range(3):
        A[d, d::3] = 1.0
    rx, ry, rz = r.T
    A[3, 1::3], A[3, 2::3] = -rz, ry       # (r × f)_x = r_y f_z − r_z f_y
    A[4, 0::3], A[4, 2::3] = rz, -rx
    A[5, 0::3], A[5, 1::3] = -ry, rx
    f, *_ = np.linalg.lstsq(A, np.r_[force, moment], rcond=None)
    return f.reshape(n, 3)


class InnerWall:
    """The tagged (inner) facets as triangles: each quadrilateral facet's 9 P2 nodes make
    a 3 × 3 grid, split into 8 triangles, with normals pointing out of the solid (into the
    bore). Per triangle: ``triangles`` (m, 3) indices into ``nodes``, ``dofs`` (m, 3) block
    dof indices, ``facets`` and ``cells`` (m,) local indices. ``nodes`` (n,) are the block
    dofs used. MPI: each rank holds the facets of its owned cells.
    """

    def __init__(self, V, facet_tags, tag: int = INNER):
        mesh = V.mesh
        tdim = mesh.topology.dim
        if V.element.needs_dof_transformations:
            raise ValueError("InnerWall needs one dof per edge and face (P2 on hexahedra)")
        mesh.topology.create_connectivity(tdim - 1, tdim)
        mesh.topology.create_connectivity(tdim, tdim - 1)
        f2c = mesh.topology.connectivity(tdim - 1, tdim)
        num_cells = mesh.topology.index_map(tdim).size_local + mesh.topology.index_map(tdim).num_ghosts
        cell_facets = mesh.topology.connectivity(tdim, tdim - 1).array.reshape(num_cells, -1)
        facets = facet_tags.indices[facet_tags.values == tag]
        cells = f2c.array[f2c.offsets[facets]]  # a boundary facet has one cell
        keep = cells < mesh.topology.index_map(tdim).size_local
        facets, cells = facets[keep], cells[keep]
        local = np.argmax(cell_facets[cells] == facets[:, None], axis=1)
        grids = np.array([_facet_grid(V.dofmap.dof_layout, k).ravel() for k in range(cell_facets.shape[1])])
        split = np.array([[[i, i + 1, i + 4], [i, i + 4, i + 3]] for i in (0, 1, 3, 4)]).reshape(-1, 3)
        cell_dofs = V.dofmap.list.array.reshape(num_cells, -1)[cells]
        dofs = np.take_along_axis(cell_dofs, grids[local], axis=1)[:, split].reshape(-1, 3)
        self.V = V
        self.facets = np.repeat(facets, len(split))
        self.cells = np.repeat(cells, len(split))
        self.nodes, triangles = np.unique(dofs, return_inverse=True)
        self._X = V.tabulate_dof_coordinates()[self.nodes]
        flat = TriMesh(self._X, triangles.reshape(-1, 3))
        centres = mesh.geometry.x[mesh.geometry.dofmap.array.reshape(num_cells, -1)[self.cells]].mean(axis=1)
        self.triangles = flat.oriented(2 * flat.centroids() - centres).triangles
        self.dofs = self.nodes[self.triangles]

    def points(self, u=None) -> np.ndarray:
        """Current positions X + u (n, 3) mm of ``nodes``; u a Function in V (ghosts up
        to date), None for the reference configuration."""
        if u is None:
            return self._X.copy()
        return self._X + u.x.array.reshape(-1, 3)[self.nodes]

    def node_areas(self) -> np.ndarray:
        """Each node's share of the reference wall area (mm²): a third of each of its
        triangles."""
        p = self._X[self.triangles]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        return np.bincount(self.triangles.ravel(), weights=np.repeat(area / 3, 3), minlength=len(self.nodes))

    def mesh(self, u=None) -> TriMesh:
        """The wall in the configuration u (mm), normals into the bore."""
        return TriMesh(self.points(u), self.triangles)

    def write_stl(self, path: Path, u=None):
        """ASCII STL of ``mesh(u)`` (mm); under MPI, this rank's part only."""
        self.mesh(u).write_stl(path)

    def to_nodes(self, triangle: np.ndarray, barycentric: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """Nodal force array of forces (k, 3) N acting on triangles ``triangle`` (k,) at
        barycentric weights (k, 3): the point X = Σ_j w_j X_j of the reference triangle,
        loaded with the P2 basis of the triangle's cell, so Σ F and Σ X × F are conserved."""
        triangle = np.asarray(triangle, dtype=int)
        w = np.asarray(barycentric, dtype=float).reshape(-1, 3)
        X = np.einsum("kj,kjd->kd", w, self._X[self.triangles[triangle]])
        return _scatter(self.V, self.cells[triangle], X, np.asarray(forces, dtype=float).reshape(-1, 3))


def _facet_grid(layout, facet: int) -> np.ndarray:
    """Local cell dofs of hexahedron facet ``facet`` as a 3 × 3 grid (corners, edge
    midpoints, centre) in the facet's tensor order: basix lists a quadrilateral's vertices
    a, b, c, d with edges a–b, a–c, b–d, c–d."""
    topology = basix.topology(basix.CellType.hexahedron)
    edge = {frozenset(v): e for e, v in enumerate(topology[1])}
    a, b, c, d = topology[2][facet]

    def on(dim, entity):
        return layout.entity_dofs(dim, entity)[0]

    def mid(p, q):
        return on(1, edge[frozenset((p, q))])

    return np.array([[on(0, a), mid(a, b), on(0, b)],
                     [mid(a, c), on(2, facet), mid(b, d)],
                     [on(0, c), mid(c, d), on(0, d)]])
