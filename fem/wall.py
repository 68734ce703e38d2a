"""The tube's inner wall: point forces onto the FEM's nodes, and the wall as a triangle
surface (the surface the DEM's filler touches).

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
import scipy.sparse as sp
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
    cell (owned cells only; ghost cells are never used).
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
    basis, cell_dofs = _basis(V, cells, points)
    np.add.at(f, cell_dofs.ravel(), (basis[:, :, None] * np.asarray(forces)[:, None, :]).reshape(-1, 3))
    return f.ravel()


def _basis(V, cells: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The P2 basis N_i (k, dofs per cell) at reference points (k, 3), each in its local
    cell ``cells`` (k,), and those cells' block dofs (k, dofs per cell)."""
    per_cell = V.dofmap.dof_layout.num_dofs
    if len(cells) == 0:  # basix aborts the process when tabulating at no points
        return np.zeros((0, per_cell)), np.zeros((0, per_cell), dtype=np.int32)
    geo = V.mesh.geometry
    order = np.argsort(cells, kind="stable")
    _, starts = np.unique(cells[order], return_index=True)
    ref = np.empty_like(points)
    for a, b in zip(starts, np.r_[starts[1:], len(cells)]):
        rows = order[a:b]
        ref[rows] = geo.cmap.pull_back(points[rows], geo.x[geo.dofmap.links(cells[rows[0]])])
    basis = V.element.basix_element.tabulate(0, ref)[0, :, :, 0]
    return basis, V.dofmap.list.array.reshape(-1, per_cell)[cells]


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


class SharedNodes:
    """Some of the FEM's nodes (block dofs of V), seen whole on every rank. Each rank holds
    those of them in its part of the mesh: ``local`` (local block dofs, ghosts included).
    :meth:`gather` puts a per-node array together in the nodes' canonical order: by
    reference position (x, then y, then z, to 1 nm), the same for every partition of the
    mesh (dolfinx's differs from process to process) and every number of ranks.
    ``index`` is each local node's position in that order; ``owned`` marks the local
    nodes this rank owns."""

    def __init__(self, V, local: np.ndarray):
        index_map = V.dofmap.index_map
        self.comm = V.mesh.comm
        self.local = np.asarray(local, dtype=np.int32)
        ids = index_map.local_to_global(self.local)
        key = np.round(V.tabulate_dof_coordinates()[self.local] * 1e6).astype(np.int64)
        every_ids = np.concatenate(self.comm.allgather(ids))
        every_key = np.concatenate(self.comm.allgather(key))
        unique, first = np.unique(every_ids, return_index=True)
        order = np.lexsort(every_key[first].T[::-1])
        self._first = first[order]
        position = np.empty(len(order), dtype=np.int64)
        position[order] = np.arange(len(order))
        self.index = position[np.searchsorted(unique, ids)]
        self.owned = self.local < index_map.size_local

    def gather(self, values: np.ndarray) -> np.ndarray:
        """Values (len(local), ...) of the local nodes, ghosts up to date → (len(self), ...)
        in canonical order, the same on every rank."""
        every = values if self.comm.size == 1 else np.concatenate(self.comm.allgather(values))
        return every[self._first]


class InnerWall:
    """The tagged (inner) facets as triangles: each quadrilateral facet's 9 P2 nodes make
    a 3 × 3 grid, split into 8 triangles, with normals pointing out of the solid (into the
    bore). The whole wall on every rank: ``triangles`` (m, 3) indices into the wall's
    nodes (``shared``, in canonical order), :meth:`points`, :meth:`mesh`; the triangles
    too in an order that does not depend on the partition (by their sorted node indices),
    so a triangle id (LIGGGHTS' wall contacts) means the same triangle in any run of the
    same mesh. Each rank's part is the facets of its owned cells: ``nodes`` (n,) its block
    dofs, and per local triangle ``dofs`` (m_r, 3) block dofs, ``facets`` and ``cells``
    (m_r,) local indices.
    """

    def __init__(self, V, facet_tags, tag: int = INNER):
        mesh = V.mesh
        comm, tdim = mesh.comm, mesh.topology.dim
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
        self._X_local = V.tabulate_dof_coordinates()[self.nodes]
        flat = TriMesh(self._X_local, triangles.reshape(-1, 3))
        centres = mesh.geometry.x[mesh.geometry.dofmap.array.reshape(num_cells, -1)[self.cells]].mean(axis=1)
        self._local_triangles = flat.oriented(2 * flat.centroids() - centres).triangles
        self.dofs = self.nodes[self._local_triangles]
        self.shared = SharedNodes(V, self.nodes)
        counts = comm.allgather(len(self._local_triangles))
        triangles = np.concatenate(comm.allgather(self.shared.index[self._local_triangles]))
        order = np.lexsort(np.sort(triangles, axis=1).T[::-1])
        self.triangles = triangles[order]
        self._rank_of = np.repeat(np.arange(comm.size), counts)[order]     # per triangle: the rank holding it
        self._local_of = np.concatenate([np.arange(c) for c in counts])[order]   # and its local index there
        self._X = self.shared.gather(self._X_local)

    def gather(self, values: np.ndarray) -> np.ndarray:
        """A per-block-dof array (V's local blocks, ghosts up to date, ...) at the whole
        wall's nodes."""
        return self.shared.gather(np.asarray(values)[self.nodes])

    def points(self, u=None) -> np.ndarray:
        """Current positions X + u (n, 3) mm of the wall's nodes; u a Function in V
        (ghosts up to date), None for the reference configuration."""
        if u is None:
            return self._X.copy()
        return self._X + self.gather(u.x.array.reshape(-1, 3))

    def node_areas(self) -> np.ndarray:
        """Each node's share of the reference wall area (mm²): a third of each of its
        triangles."""
        p = self._X[self.triangles]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        return np.bincount(self.triangles.ravel(), weights=np.repeat(area / 3, 3), minlength=len(self._X))

    def mesh(self, u=None) -> TriMesh:
        """The wall in the configuration u (mm), normals into the bore."""
        return TriMesh(self.points(u), self.triangles)

    def write_stl(self, path: Path, u=None):
        """ASCII STL of ``mesh(u)`` (mm), written by rank 0."""
        m = self.mesh(u)
        if self.V.mesh.comm.rank == 0:
            m.write_stl(path)

    def per_area(self, triangle: np.ndarray, values: np.ndarray, cells: int) -> np.ndarray:
        """Values (k,) at the whole wall's triangles ``triangle`` (k,), summed over each wall
        facet and divided by its reference area (per mm²): an array over the ``cells``
        local cells (a DG0 layout), 0 off the wall; each rank fills its own facets."""
        triangle = np.asarray(triangle, dtype=int)
        mine = self._rank_of[triangle] == self.V.mesh.comm.rank
        p = self._X_local[self._local_triangles]
        area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
        sums = np.bincount(self.cells[self._local_of[triangle[mine]]], weights=np.asarray(values, float)[mine],
                           minlength=cells)
        areas = np.bincount(self.cells, weights=area, minlength=cells)
        return np.divide(sums, areas, out=np.zeros(cells), where=areas > 0)

    def to_nodes(self, triangle: np.ndarray, barycentric: np.ndarray, forces: np.ndarray) -> np.ndarray:
        """Nodal force array of forces (k, 3) N acting on the whole wall's triangles
        ``triangle`` (k,) at barycentric weights (k, 3): the point X = Σ_j w_j X_j of the
        reference triangle, loaded with the P2 basis of the triangle's cell, so Σ F and
        Σ X × F are conserved. Every rank is given all forces and loads those on its own
        triangles (ghost contributions included, see the module docstring)."""
        mine, cells, X = self._points_on(triangle, barycentric)
        return _scatter(self.V, cells, X, np.asarray(forces, dtype=float).reshape(-1, 3)[mine])

    def normal_rows(self, triangle: np.ndarray, barycentric: np.ndarray, normal: np.ndarray) -> sp.csr_matrix:
        """The operator (k × local dofs) from a displacement array (the Function layout,
        ghosts up to date) to its component along ``normal`` (k, 3) at the points of
        :meth:`to_nodes`: row c is N_i(X_c) n_c over the P2 nodes of its cell, its
        transpose :meth:`to_nodes` of the forces n_c. Each rank holds the rows of its own
        triangles (the others empty): their sum over the ranks is the whole operator."""
        mine, cells, X = self._points_on(triangle, barycentric)
        basis, cell_dofs = _basis(self.V, cells, X)
        index_map = self.V.dofmap.index_map
        rows = np.flatnonzero(mine)
        n = np.asarray(normal, dtype=float).reshape(-1, 3)[mine]
        values = basis[:, :, None] * n[:, None, :]
        columns = 3 * cell_dofs[:, :, None] + np.arange(3)
        shape = (len(mine), 3 * (index_map.size_local + index_map.num_ghosts))
        return sp.csr_matrix((values.ravel(), (np.repeat(rows, values[0].size), columns.ravel())), shape=shape)

    def _points_on(self, triangle: np.ndarray, barycentric: np.ndarray):
        """Of points on the whole wall's triangles at barycentric weights: those on this
        rank's triangles (mask (k,)), their local cells and reference positions (mm)."""
        triangle = np.asarray(triangle, dtype=int)
        mine = self._rank_of[triangle] == self.V.mesh.comm.rank
        t = self._local_of[triangle[mine]]
        w = np.asarray(barycentric, dtype=float).reshape(-1, 3)[mine]
        return mine, self.cells[t], np.einsum("kj,kjd->kd", w, self._X_local[self._local_triangles[t]])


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
