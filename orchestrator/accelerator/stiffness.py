"""The contact network's stiffness A K Aᵀ on a fixed nonzero pattern, and its sparse
Cholesky factorisation.

The pattern holds every contact's block of the network, open or closed, sticking or
sliding, and the whole diagonal: a change of the active set (or of the stick states)
changes values only. Each refactorisation is then numeric, the symbolic analysis (the
ordering and the elimination tree) done once per pattern. Held dofs keep their place in
the pattern (their rows and columns zeroed, a unit diagonal), so that holding a rattler
does not change the pattern either. Units: SI (N/m; N·m/rad for rotations).
"""
from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from orchestrator.accelerator.decomposition import Decomposed, Singular
from orchestrator.accelerator.network import Network, skew

CG_MAX_ITERATIONS = 5000
REGULARISATION = 1e-9    # of the mean diagonal: added where a factorisation finds the matrix singular
SOLVE_RESIDUAL = 1e-6    # a direct solve leaving more than this share of |r| in |H dx − r| met a zero pivot


class Mechanism(Exception):
    """The load drives a motion no contact resists (internal to the Newton loop)."""


class Pattern:
    """The nonzero pattern of a network's stiffness (CSR ``indptr``, ``indices``, ``size``)
    and where each contact's block lands in it. It is made of dense 3 × 3 blocks, one per
    pair of nodes (a ball's translation, with ``rotations`` its spin too) that a contact
    couples, so that the pattern is found among node pairs, not among the nine times as
    many dof pairs."""

    def __init__(self, net: Network, rotations: bool):
        n, size = net.n, net.dofs(rotations)
        nodes = size // 3
        self.net, self.rotations, self.size = net, rotations, size
        self.pair = ~net.is_wall
        other = np.where(self.pair, net.b, net.a)       # a wall's second body: no dofs, coefficient 0
        slots = [np.stack([net.a, other], axis=1)]      # (m, 2) the nodes of a contact's normal block
        if rotations:
            slots.append(np.concatenate([slots[0], n + slots[0]], axis=1))                        # (m, 4)
        keys = [(c[:, :, None] * nodes + c[:, None, :]).ravel() for c in slots]
        diagonal = np.arange(nodes, dtype=np.int64) * (nodes + 1)
        blocks, inverse = np.unique(np.concatenate(keys + [diagonal]), return_inverse=True)
        row, col = blocks // nodes, blocks % nodes
        start = np.searchsorted(row, np.arange(nodes + 1))        # each node row's first block
        self.graph = (start, col)                                 # the node graph, CSR
        width = np.diff(start)[row]                               # blocks in its row
        r, c = np.arange(3)[:, None], np.arange(3)[None, :]
        # the entry (r, c) of block b: the node row's earlier entries, its earlier dof rows, the earlier blocks
        entry = (9 * start[row] + 3 * (np.arange(len(blocks)) - start[row]))[:, None, None] \
            + 3 * width[:, None, None] * r + c                                                   # (blocks, 3, 3)
        self.nnz = 9 * len(blocks)
        self.rows = np.empty(self.nnz, np.int32)
        self.indices = np.empty(self.nnz, np.int32)
        self.rows[entry] = 3 * row[:, None, None] + r
        self.indices[entry] = 3 * col[:, None, None] + c
        self.indptr = np.r_[(9 * start[:-1, None] + 3 * np.diff(start)[:, None] * np.arange(3)).ravel(),
                            self.nnz].astype(np.int32)
        cut = np.cumsum([len(x) for x in keys])

        def entries(block: np.ndarray, k: int) -> np.ndarray:
            """The entries of contacts' (m, k·3, k·3) dof blocks, from their (m, k, k) node blocks."""
            e = entry[block.reshape(-1, k, k)]                    # (m, k, k, 3, 3)
            return e.transpose(0, 1, 3, 2, 4).ravel()
        self.normal_index = entries(inverse[:cut[0]], 2)
        self.tangential_index = entries(inverse[cut[0]:cut[-1]], 4) if rotations else None
        self.diagonal = entry[inverse[cut[-1]:]][:, r.ravel(), r.ravel()].ravel()

    def values(self, kn: np.ndarray, kt: np.ndarray | None = None, normal: np.ndarray | None = None) -> np.ndarray:
        """The matrix's values in the pattern: normal springs ``kn`` (m,) (0 for an open
        contact) along the stored normals (or ``normal`` (m, 3)), and for rotations
        tangential springs ``kt`` (m,) (0 for a sliding contact)."""
        net = self.net
        normal = net.normal if normal is None else normal
        v = np.concatenate([normal, -normal * self.pair[:, None]], axis=1)
        data = np.bincount(self.normal_index, (kn[:, None, None] * v[:, :, None] * v[:, None, :]).ravel(),
                           minlength=self.nnz)
        if self.rotations:
            proj = np.eye(3)[None] - net.normal[:, :, None] * net.normal[:, None, :]
            cross = skew(net.normal)
            arm_a, arm_b = net.arms()
            bt = np.concatenate([-proj, proj * self.pair[:, None, None], arm_a[:, None, None] * cross,
                                 arm_b[:, None, None] * cross], axis=2)                                  # (m, 3, 12)
            block = kt[:, None, None] * np.einsum("mri,mrj->mij", bt, bt)
            data += np.bincount(self.tangential_index, block.ravel(), minlength=self.nnz)
        return data

    def hold(self, data: np.ndarray, free: np.ndarray) -> np.ndarray:
        """``data`` with the held dofs (not ``free``) cut off: their rows and columns 0, their
        diagonal 1, so that their step is exactly 0 for a 0 right-hand side."""
        out = np.where(free[self.rows] & free[self.indices], data, 0.0)
        out[self.diagonal[~free]] = 1.0
        return out

    def matrix(self, data: np.ndarray) -> sp.csr_matrix:
        return sp.csr_matrix((data, self.indices, self.indptr), shape=(self.size, self.size))


class LinearSolver:
    """H dx = r for matrices of one :class:`Pattern`: a sparse Cholesky, the symbolic
    analysis once and a numeric factorisation per new set of values; or block-Jacobi CG
    (``"cg"``). ``"mumps"``: MUMPS in METIS' nested-dissection order, on the ranks of
    ``comm`` (an mpi4py communicator; None: this process alone) by a decomposition of the
    network (:class:`~orchestrator.accelerator.decomposition.Decomposed`): every rank
    passes the same values and load and gets the whole step. ``"cholmod"``: CHOLMOD
    through PETSc, on each rank alone. A matrix the factorisation finds singular (a
    floppy mode no hold caught) is factorised again with REGULARISATION on its diagonal.
    Counts its factorisations, their time and the regularised ones."""

    def __init__(self, pattern: Pattern, kind: str = "mumps", cg_tolerance: float = 1e-12, comm=None):
        self.pattern, self.kind, self.cg_tolerance = pattern, kind, cg_tolerance
        self.factorisations = self.iterations = self.regularised = self.symbolic = 0
        self.factor_time = 0.0
        self.memory_mb = 0            # MUMPS' memory for the factorisation (INFOG(22), MB)
        self.flops = 0.0              # MUMPS' operations of one factorisation on this rank (its part's)
        self.data = None
        self.is_regularised = False   # the values last factorised carry REGULARISATION
        if kind == "mumps":
            self.direct = Decomposed(pattern, comm if comm is not None and comm.size > 1 else None)
            self.symbolic = self.direct.analyses
        elif kind == "cholmod":
            self._petsc()

    def _petsc(self):
        """The pattern as a PETSc matrix and a Cholesky of it through CHOLMOD."""
        from petsc4py import PETSc

        PETSc.Options().setValue("mat_cholmod_print", 0)     # a singular matrix is handled here, not printed
        self.petsc = PETSc
        self.error = PETSc.Error
        p = self.pattern
        self.mat = PETSc.Mat().createAIJ(size=(p.size, p.size), csr=(p.indptr, p.indices, np.zeros(p.nnz)),
                                         comm=PETSc.COMM_SELF)
        self.mat.setOption(PETSc.Mat.Option.SPD, True)
        self.rhs, self.x = self.mat.createVecLeft(), self.mat.createVecRight()
        self._new_factor()

    def _new_factor(self):
        """A new Cholesky (its symbolic analysis at the next factorisation): after a failed
        one, whose state CHOLMOD does not take up again."""
        for name in ("pc", "ksp"):
            if hasattr(self, name):
                getattr(self, name).destroy()
        self.ksp = self.petsc.KSP().create(self.petsc.COMM_SELF)
        self.ksp.setType("preonly")
        self.pc = self.ksp.getPC()
        self.pc.setType("cholesky")
        self.pc.setFactorSolverType(self.kind)
        self.symbolic += 1

    def step(self, data: np.ndarray, r: np.ndarray, singular: bool = False) -> np.ndarray:
        """H⁻¹ r for the values ``data`` (the pattern's), factorised if they are new;
        regularised where H is singular (from the start where the caller knows it is, a
        rigid mode it projects out of r); raises Mechanism where even that fails."""
        if self.data is None or not np.array_equal(data, self.data):
            self.data = data
            try:
                self._factor(self._regularised(data) if singular else data)
                self.is_regularised = singular
            except Mechanism:
                if singular:
                    raise
                self._regularise()
        try:
            return self.solve(r)
        except Mechanism:
            if self.is_regularised:
                raise
            self._regularise()
            return self.solve(r)

    def _regularise(self):
        """The present values factorised again with REGULARISATION on the diagonal."""
        self.regularised += 1
        if self.kind == "cholmod":
            self._new_factor()
        self._factor(self._regularised(self.data))
        self.is_regularised = True

    def _regularised(self, data: np.ndarray) -> np.ndarray:
        out = data.copy()
        out[self.pattern.diagonal] += REGULARISATION * max(float(np.mean(data[self.pattern.diagonal])), 1e-300)
        return out

    def _factor(self, data: np.ndarray):
        """New values, factorised now (CG: kept for the solves)."""
        self.matrix_data = data
        if self.kind == "cg":
            return
        t = time.perf_counter()
        if self.kind == "mumps":
            try:
                self.direct.factor(data)
            except Singular as e:
                raise Mechanism(f"the stiffness matrix is singular ({e})") from None
            self.memory_mb = max(self.memory_mb, self.direct.memory_mb)
            self.flops = self.direct.flops
        else:
            self.mat.setValuesCSR(self.pattern.indptr, self.pattern.indices, data)
            self.mat.assemble()
            self.ksp.setOperators(self.mat)
            try:
                self.ksp.setUp()
            except self.error:
                raise Mechanism("the stiffness matrix is singular (the factorisation failed)") from None
        self.factor_time += time.perf_counter() - t
        self.factorisations += 1

    def solve(self, r: np.ndarray) -> np.ndarray:
        """H⁻¹ r for the values last factorised; raises Mechanism where H is singular."""
        if self.kind == "cg":
            dx = self._cg(self.pattern.matrix(self.matrix_data), r)
        elif self.kind == "mumps":
            dx = self.direct.solve(r)
        else:
            self.rhs.array[:] = r
            try:
                self.ksp.solve(self.rhs, self.x)
            except self.error:
                raise Mechanism("the stiffness matrix is singular (the solve failed)") from None
            if self.ksp.getConvergedReason() < 0:
                raise Mechanism("the stiffness matrix is singular (the factorisation failed)")
            dx = self.x.array.copy()
        if not np.all(np.isfinite(dx)):
            raise Mechanism("the stiffness matrix is numerically singular")
        if self.kind == "cg":      # converged to cg_tolerance, else _cg raised
            return dx
        # A Cholesky told the matrix is SPD meets a (near) zero pivot without an error
        # and returns a step that solves nothing (a bed with a floppy mode no hold caught)
        residual, load = np.linalg.norm(self.pattern.matrix(self.matrix_data) @ dx - r), np.linalg.norm(r)
        if residual > SOLVE_RESIDUAL * load:
            raise Mechanism("the stiffness matrix is numerically singular (the solve's residual is "
                            f"{residual / load:.2g} of its load)")
        return dx

    def _cg(self, h: sp.csr_matrix, r: np.ndarray) -> np.ndarray:
        nb = h.shape[0] // 3
        inverse = np.linalg.inv(diagonal_blocks(h))
        precondition = spla.LinearOperator(h.shape, lambda v: np.einsum("kij,kj->ki", inverse, v.reshape(nb, 3)).ravel())
        count = [0]

        def tick(_):
            count[0] += 1

        dx, info = spla.cg(h, r, tol=self.cg_tolerance, atol=0.0, M=precondition,
                           maxiter=min(20 * h.shape[0], CG_MAX_ITERATIONS), callback=tick)
        self.iterations += count[0]
        if info != 0:
            raise Mechanism(f"CG did not converge in {count[0]} iterations")
        return dx

    def close(self):
        """Free MUMPS' and PETSc's objects: on every rank of ``comm`` at once (where a
        garbage collection freed them on one rank only, the others would never join)."""
        if hasattr(self, "direct"):
            self.direct.close()
        for name in ("pc", "ksp", "mat", "rhs", "x"):
            if hasattr(self, name):
                getattr(self, name).destroy()
                delattr(self, name)

    __del__ = close


def diagonal_blocks(h: sp.csr_matrix) -> np.ndarray:
    """The 3 × 3 diagonal blocks of h, shape (dofs/3, 3, 3)."""
    nb = h.shape[0] // 3
    idx = 3 * np.arange(nb)[:, None] + np.arange(3)
    return np.asarray(h[idx.repeat(3, 1).ravel(), np.tile(idx, (1, 3)).ravel()]).reshape(nb, 3, 3)


def wall_stiffness(balls: int, pair_ab: np.ndarray, pair_normal: np.ndarray, pair_k: np.ndarray,
                   wall_ball: np.ndarray, wall_normal: np.ndarray, wall_k: np.ndarray) -> np.ndarray:
    """Each wall contact's stiffness (N/m) along its normal, the network A Kⁿ Aᵀ condensed
    onto it with the ball's neighbours held: its spring ``wall_k`` (w,) in series with
    its ball's other contacts, Σ k (n·n_w)² over the ball's diagonal block. Pairs
    ``pair_ab`` (m, 2) (0-based balls of ``balls``) with normals (m, 3) and springs (m,);
    wall contacts on balls ``wall_ball`` (w,) with normals (w, 3). An upper bound of what
    the bed's normal springs give: its compliance beyond the first ball is left out."""
    block = np.zeros((balls, 3, 3))
    for ball, n, k in ((pair_ab[:, 0], pair_normal, pair_k), (pair_ab[:, 1], pair_normal, pair_k),
                       (wall_ball, wall_normal, wall_k)):
        np.add.at(block, ball, k[:, None, None] * n[:, :, None] * n[:, None, :])
    others = np.maximum(np.einsum("wi,wij,wj->w", wall_normal, block[wall_ball], wall_normal) - wall_k, 0.0)
    return np.divide(wall_k * others, wall_k + others, out=np.zeros(len(wall_k)), where=wall_k + others > 0)


def condensed_stiffness(net: Network, motion: np.ndarray, rotations: bool = False, kind: str = "mumps",
                        balls: "BallBlock | None" = None) -> float:
    """The network's stiffness (N/m) against one motion of its walls: ``motion`` (m, 3)
    per contact (0 on pairs and on walls that stay), the balls free to follow; with
    ``rotations`` the sticking tangential springs and the spins too (eq. 3.1's network:
    a frictional packing's normal springs alone are a mechanism). With the balls'
    stiffness K (the closed contacts' springs) and f the load the unit motion puts on
    them, S = Σ kn (n·w)² + Σ kt |P w|² − fᵀ K⁻¹ f: the Schur complement of A K Aᵀ on
    that motion. Balls no closed contact holds are held; a floppy mode of the rest is
    regularised (one sparse Cholesky; ``balls``: one already made for ``rotations``)."""
    balls = BallBlock(net, rotations, kind) if balls is None else balls
    kn, kt = balls.kn, balls.kt
    reach = np.einsum("md,md->m", net.normal, motion)
    f = net.normal_load(kn * reach, rotations)
    s = float(np.sum(kn * reach ** 2))
    if rotations:
        slip = motion - net.normal * reach[:, None]
        f -= net.tangential_operator().T @ (np.repeat(kt, 3) * slip.ravel())
        s += float(np.sum(kt[:, None] * slip ** 2))
    return s - float(f @ balls.solve(f))


class BallBlock:
    """The balls' block of A K Aᵀ with the walls held: the closed contacts' normal springs
    (with ``rotations`` their tangential springs and the spins too), balls no closed
    contact holds held, factorised once (sparse Cholesky, regularised where a floppy
    mode remains, which the loads it is given must not drive)."""

    def __init__(self, net: Network, rotations: bool, kind: str = "mumps"):
        pattern = Pattern(net, rotations)
        closed = net.overlap > 0
        self.kn = np.where(closed, net.kn, 0.0)
        self.kt = np.where(closed, net.kt, 0.0) if rotations else None
        data = pattern.values(self.kn, self.kt)
        self.free = data[pattern.diagonal] > 0
        self.data = pattern.hold(data, self.free)
        self.solver = LinearSolver(pattern, kind)

    def solve(self, f: np.ndarray) -> np.ndarray:
        """K⁻¹ f (m), f (dofs,) N on the balls, 0 on the held ones."""
        return self.solver.step(self.data, np.where(self.free, f, 0.0), singular=True)


class WallCondensation:
    """The network condensed on the motions of some of its wall contacts along their
    normals, the balls free to follow: S r = k r − k B K⁻¹ Bᵀ (k r), with r (w,) m each
    contact's wall motion towards its ball (its normal's direction, from the ball to the
    wall), k their normal springs, B their normal rows and K the balls' block
    (:class:`BallBlock`, one factorisation). S r (N) are the contacts' forces against that
    motion: symmetric, positive semi-definite, at most the springs k themselves. The
    contacts are ``rows`` of the network's list; a wall contact's tangential spring
    stiffens K (with ``rotations``), its own tangential motion is not coupled."""

    def __init__(self, net: Network, rows: np.ndarray, rotations: bool, kind: str = "mumps"):
        self.balls = BallBlock(net, rotations, kind)
        self.k = self.balls.kn[rows]
        self.B = net.normal_operator(rotations)[rows]

    def __call__(self, r: np.ndarray) -> np.ndarray:
        f = self.k * r
        return f - self.k * (self.B @ self.balls.solve(self.B.T @ f))
