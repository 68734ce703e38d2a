"""H x = r for the network's stiffness on the ranks of a communicator, by a
decomposition of the network: each rank factorises its own part of it, and the
separator between the parts is condensed and solved as one small dense system.

The pattern's node graph is split by METIS into one part per rank and a vertex
separator Γ (:func:`~orchestrator.accelerator.ordering.split`). Rank r holds its part's
interior I_r, in a nested-dissection order, and the separator nodes next to it. MUMPS
(:mod:`~orchestrator.accelerator.mumps`, one sequential instance per rank) factorises
H_II of its interior and returns the Schur complement −H_ΓI H_II⁻¹ H_IΓ on those
separator nodes; the sum over the ranks plus H_ΓΓ is S, factorised densely on every
rank. A solve is then two interior solves on each rank around one with S:
x_Γ = S⁻¹(r_Γ − Σ_r H_ΓI H_II⁻¹ r_I), x_I = H_II⁻¹(r_I − H_IΓ x_Γ). On one rank there is
no separator: one MUMPS factorisation of H in METIS' nested-dissection order.
Units: those of H (N/m) and r (N)."""
from __future__ import annotations

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from mpi4py import MPI

from orchestrator.accelerator.mumps import Mumps, MumpsError
from orchestrator.accelerator.ordering import nested_dissection, split


class Singular(Exception):
    """A factorisation met a non-positive pivot (on any rank)."""


def _dofs(nodes: np.ndarray) -> np.ndarray:
    return (3 * nodes[:, None] + np.arange(3)).ravel()


class Decomposed:
    """The factorisation of one pattern's matrices (``pattern``: a
    :class:`~orchestrator.accelerator.stiffness.Pattern`) on the ranks of ``comm`` (an
    mpi4py communicator; None: this process). Every rank passes the same values and
    right-hand side and gets the whole solution."""

    def __init__(self, pattern, comm=None):
        self.comm = MPI.COMM_SELF if comm is None else comm
        ranks, rank = self.comm.size, self.comm.rank
        start, col = pattern.graph
        nodes = len(start) - 1
        part = split(start, col, ranks) if rank == 0 else None
        part = self.comm.bcast(part, root=0) if ranks > 1 else part
        graph = sp.csr_matrix((np.ones(len(col)), col, start), shape=(nodes, nodes))
        mine = np.flatnonzero(part == rank)
        inner = graph[mine][:, mine]
        mine = mine[nested_dissection(inner.indptr, inner.indices)]
        separator = np.flatnonzero(part < 0)
        near = np.zeros(nodes, dtype=bool)
        near[graph[mine].indices] = True
        border = separator[near[separator]]                  # the separator nodes next to this rank's interior
        self.interior, self.separator = _dofs(mine), _dofs(separator)
        self.border = _dofs(np.searchsorted(separator, border))    # their places in the separator's dofs
        ni, local = len(self.interior), np.full(pattern.size, -1)
        local[np.concatenate([self.interior, _dofs(border)])] = np.arange(ni + len(self.border))
        lr, lc = local[pattern.rows], local[pattern.indices]
        inside = (lr >= 0) & (lc >= 0)
        own = inside & (lr >= lc) & (lc < ni)               # lower triangle, the separator block left out
        self.entries = np.flatnonzero(own)
        coupling = inside & (lr >= ni) & (lc < ni)          # H_ΓI: separator rows, interior columns
        self.coupling = (np.flatnonzero(coupling), lr[coupling] - ni, lc[coupling])
        at = np.full(pattern.size, -1)
        at[self.separator] = np.arange(len(self.separator))
        block = (at[pattern.rows] >= 0) & (at[pattern.indices] >= 0)
        self.block = (np.flatnonzero(block), at[pattern.rows[block]], at[pattern.indices[block]])
        self.mumps = None
        if len(self.entries):
            self.mumps = Mumps(MPI.COMM_SELF)
            self.mumps.analyse(lr[own], lc[own], ni + len(self.border), schur=len(self.border))
        self.size = pattern.size
        self.schur = self.h_gi = None

    def _agree(self, failed: bool):
        """Raise Singular on every rank where one failed."""
        if (self.comm.allreduce(int(failed)) if self.comm.size > 1 else failed):
            raise Singular("a factorisation met a non-positive pivot")

    def factor(self, data: np.ndarray):
        """The matrix with ``data`` (the pattern's values) factorised; raises Singular."""
        failed = False
        try:
            if self.mumps is not None:
                self.mumps.factor(data[self.entries])
        except MumpsError:
            failed = True
        self._agree(failed)
        k = len(self.separator)
        if not k:
            return
        entry, row, col = self.coupling
        self.h_gi = sp.csr_matrix((data[entry], (row, col)), shape=(len(self.border), len(self.interior)))
        s = np.zeros((k, k))
        if self.mumps is not None and len(self.border):
            s[np.ix_(self.border, self.border)] = self.mumps.schur
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, s)
        entry, row, col = self.block
        s[row, col] += data[entry]
        try:
            self.schur = sla.cho_factor(s, lower=True, check_finite=False)
        except np.linalg.LinAlgError:
            raise Singular("the separator's Schur complement is not positive definite") from None

    def _interior(self, r_interior: np.ndarray) -> np.ndarray:
        if self.mumps is None:
            return np.zeros(0)
        return self.mumps.solve(np.r_[r_interior, np.zeros(len(self.border))])[:len(self.interior)]

    def solve(self, r: np.ndarray) -> np.ndarray:
        """H⁻¹ r (the whole vector on every rank) for the values last factorised."""
        r_interior = r[self.interior]
        x = np.zeros(self.size)
        if len(self.separator):
            reduced = np.zeros(len(self.separator))
            reduced[self.border] = self.h_gi @ self._interior(r_interior)
            if self.comm.size > 1:
                self.comm.Allreduce(MPI.IN_PLACE, reduced)
            x_separator = sla.cho_solve(self.schur, r[self.separator] - reduced, check_finite=False)
            r_interior = r_interior - self.h_gi.T @ x_separator[self.border]
        x[self.interior] = self._interior(r_interior)
        if self.comm.size > 1:
            self.comm.Allreduce(MPI.IN_PLACE, x)
        if len(self.separator):
            x[self.separator] = x_separator
        return x

    @property
    def analyses(self) -> int:
        """MUMPS' symbolic analyses on this rank (one per pattern)."""
        return 0 if self.mumps is None else self.mumps.jobs[1]

    @property
    def memory_mb(self) -> int:
        """This rank's MUMPS memory for its factorisation (MB)."""
        return 0 if self.mumps is None else self.mumps.memory_mb

    @property
    def flops(self) -> float:
        """This rank's factorisation's floating-point operations (its part's)."""
        return 0.0 if self.mumps is None else self.mumps.flops

    def close(self):
        if self.mumps is not None:
            self.mumps.close()
            self.mumps = None
