"""Static equilibrium of a contact network by minimising the incremental potential.

Units: SI. For a :class:`~orchestrator.network.Network` and the present unbalanced
load T (forces, and torques for eq. 3.1, as LIGGGHTS reports them), the increment ΔU
minimises the consistent incremental potential

    Ψ(ΔU) = Σ_c ½ kn_c max(α_c + Δα_c, 0)² + Σ_stick ½ kt_c |Δγ_c|² − Lᵀ ΔU,
    L     = T + B_nᵀ kn max(α, 0),

so that −∇Ψ(0) = T, and −∇Ψ(ΔU) is the net force after the increment: the minimiser
is in equilibrium. With every contact closed this is ½ ΔUᵀ A K Aᵀ ΔU − Tᵀ ΔU. The
paper prints −½ Tᵀ ΔU (eqs. 3.1, 3.2); that minimiser carries half the load
(:func:`potential` with ``load_factor=0.5`` shows it, see the tests). The max(·, 0)
is eq. 2.7's "Δα ≥ −α": contacts carry no tension.

Ψ is convex and piecewise quadratic. It is minimised by semismooth Newton on the
active set (closed contacts) with a backtracking line search on Ψ, so every step
descends. Particles whose own active contacts cannot hold them (rattlers, one or two
contacts, coplanar normals) and clusters touching no wall are held fixed (pinned)
for the step; nothing is added to the stiffness. eq. 3.1 keeps tangential springs
elastic (stick); contacts whose trial force exceeds Coulomb (|V| > μN) are then slid
at the Coulomb force in an outer iteration (``coulomb_passes``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph
import scipy.sparse.linalg as spla

from orchestrator.accelerator.network import Network

RANK_TOLERANCE = 1e-8   # a particle's own stiffness block with λmin < this·λmax is singular
CG_MAX_ITERATIONS = 5000
RECYCLE_ITERATIONS = 10    # CG steps preconditioned by the previous factorisation before a new one
RECYCLE_TOLERANCE = 1e-10   # relative residual those CG steps must reach
MUMPS_SINGULAR = -10        # MUMPS' INFOG(1) for a numerically singular matrix
MUMPS_MEMORY = (-8, -9, -11, -12, -13, -14, -15, -19)   # its codes for too little memory
LM_TRIES = 3            # shifts 0, 1e-3, 1e-2 of the Gauss–Newton diagonal
OUTLIERS = 0.02         # at most this fraction of balls beyond the trust radius are held, not followed
UNSTABLE_LIMIT = 0.3    # more than this fraction of balls unstable: the whole network is a mechanism


class EquilibriumError(RuntimeError):
    """The network has no equilibrium reachable by the solver, with the reason."""


@dataclass
class Settings:
    rotations: bool = False           # eq. 3.1 (True) or eq. 3.2 (False)
    linear_solver: str = "direct"     # "direct" (MUMPS), "superlu" (both reused) or "cg" (block-Jacobi CG)
    tolerance: float = 1e-11          # model ratio: mean |residual| / mean contact force
    max_newton: int = 60
    max_step: float = 0.1             # trust radius: largest centre move per Newton step, fraction of R
    coulomb_passes: int = 5
    cg_tolerance: float = 1e-12
    geometric: bool = True            # exact pair geometry (False: the paper's linearised network)


@dataclass
class Solution:
    du: np.ndarray                    # (n, 3) centre displacements (m)
    dtheta: np.ndarray                # (n, 3) rotations (rad), zeros for eq. 3.2
    status: str                       # "converged", "held", "mechanism", "max_iterations", "line_search_failed"
    message: str = ""
    newton_iterations: int = 0
    active_set_changes: int = 0       # contacts opened or closed, summed over Newton steps
    factorisations: int = 0
    linear_iterations: int = 0        # CG iterations (block-Jacobi, or preconditioned by an earlier factorisation)
    factor_time_s: float = 0.0        # of solve_time_s: the factorisations of the reused linear solver
    model_ratio: float = 0.0          # the model's own unbalanced ratio at the solution
    pinned: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # fully held particles
    held_dofs: int = 0                # dofs held fixed (no stiffness of their own)
    unstable: int = 0                 # balls held because the linear model lets them run away
    gauss_newton_steps: int = 0       # steps where the exact Hessian gave no usable step
    shifted_steps: int = 0            # exact-Hessian steps that needed a Levenberg–Marquardt shift
    open_contacts: int = 0            # contacts in the network that end with no force
    slipping: int = 0                 # contacts at the Coulomb limit
    coulomb_passes: int = 0
    solve_time_s: float = 0.0
    normal_force: np.ndarray | None = None   # (m,) kn·max(α + Δα, 0) at the solution (N)


def potential(net: Network, load: np.ndarray, x: np.ndarray, rotations: bool = False,
              load_factor: float = 1.0) -> float:
    """Ψ(x) on the linearised network, with L as in the module docstring (stick tangential
    springs for eq. 3.1). ``load_factor = 0.5`` is the functional as printed in the paper
    (½ on Tᵀ ΔU)."""
    return _Problem(net, load_factor * np.asarray(load, float), rotations, geometric=False).energy(x)


class _Problem:
    """Ψ, its gradient and Hessian for fixed stick/slip states.

    With ``geometric`` the pair overlaps follow the exact geometry, α = R_a + R_b − |r|
    with r = x_b − x_a, so the Hessian carries the geometric stiffness
    −kn α/|r| (I − n nᵀ) of every closed pair; walls are planar facets, exact as they are."""

    def __init__(self, net: Network, load: np.ndarray, rotations: bool, geometric: bool):
        self.net, self.rotations = net, rotations
        self.bn = net.normal_operator(rotations)
        self.alpha = net.shifted_overlap()
        self.load = load + self.bn.T @ (net.kn * np.maximum(net.overlap, 0.0))
        self.extra = np.zeros_like(load)
        self.pair = np.flatnonzero(~net.is_wall) if geometric and net.branch is not None else np.zeros(0, int)
        if len(self.pair):
            self.reach = net.overlap[self.pair] + np.linalg.norm(net.branch[self.pair], axis=1)
        if rotations:
            self.bt = net.tangential_operator()
            self.gamma0 = net.wall_slip().ravel()
            self.set_stick(np.ones(net.m, dtype=bool), np.zeros((net.m, 3)))

    def set_stick(self, stick: np.ndarray, slip_force: np.ndarray):
        """Tangential springs on ``stick`` contacts; ``slip_force`` (m, 3) on a for the others."""
        kt = np.repeat(self.net.kt * stick, 3)
        self.kt_rows = kt
        self.tt = (self.bt.T @ sp.diags(kt) @ self.bt).tocsr()
        self.extra = -(self.bt.T @ (slip_force * ~stick[:, None]).ravel())

    def _geometry(self, x):
        """Overlaps (m,), the normal operator and, for pairs, branch lengths at x."""
        gap = self.alpha + self.bn @ x
        if not len(self.pair):
            return gap, self.bn, None
        net, n = self.net, self.net.n
        u = x[:3 * n].reshape(n, 3)
        r = net.branch[self.pair] + u[net.b[self.pair]] - u[net.a[self.pair]]
        length = np.linalg.norm(r, axis=1)
        gap[self.pair] = self.reach - length
        normal = net.normal.copy()
        normal[self.pair] = r / length[:, None]
        return gap, net.normal_operator(self.rotations, normal), (normal[self.pair], length)

    def gap(self, x):
        return self._geometry(x)[0]

    def energy(self, x) -> float:
        s = np.maximum(self.gap(x), 0.0)
        e = 0.5 * np.dot(self.net.kn, s ** 2) - np.dot(self.load + self.extra, x)
        if self.rotations:
            g = self.gamma0 + self.bt @ x
            e += 0.5 * np.dot(self.kt_rows, g ** 2)
        return float(e)

    def gradient(self, x) -> np.ndarray:
        gap, bn, _ = self._geometry(x)
        g = bn.T @ (self.net.kn * np.maximum(gap, 0.0)) - self.load - self.extra
        if self.rotations:
            g += self.tt @ x + self.bt.T @ (self.kt_rows * self.gamma0)
        return g

    def hessians(self, x, active) -> tuple[sp.csr_matrix, sp.csr_matrix | None]:
        """(Gauss–Newton Hessian, exact Hessian or None without geometric terms)."""
        gap, bn, pairs = self._geometry(x)
        h = bn.T @ sp.diags(self.net.kn * active) @ bn
        if self.rotations:
            h = h + self.tt
        h = h.tocsr()
        if pairs is None:
            return h, None
        normal, length = pairs
        c = self.pair
        coef = self.net.kn[c] * np.maximum(gap[c], 0.0) / length
        block = coef[:, None, None] * (np.eye(3)[None] - normal[:, :, None] * normal[:, None, :])
        return h, (h - _pair_matrix(self.net.a[c], self.net.b[c], block, h.shape[0])).tocsr()


def _pair_matrix(a: np.ndarray, b: np.ndarray, block: np.ndarray, size: int) -> sp.csr_matrix:
    """Σ_c (e_a − e_b)(e_a − e_b)ᵀ ⊗ block_c over the translational dofs."""
    k = np.arange(3)
    rows, cols, data = [], [], []
    for p, q, sign in ((a, a, 1.0), (b, b, 1.0), (a, b, -1.0), (b, a, -1.0)):
        rows.append((3 * p[:, None, None] + k[None, :, None] + 0 * k[None, None, :]).ravel())
        cols.append((3 * q[:, None, None] + 0 * k[None, :, None] + k[None, None, :]).ravel())
        data.append(sign * block.ravel())
    return sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))), shape=(size, size))


def _diagonal_blocks(h: sp.csr_matrix) -> np.ndarray:
    """The 3 × 3 diagonal blocks of h, shape (dofs/3, 3, 3)."""
    nb = h.shape[0] // 3
    idx = 3 * np.arange(nb)[:, None] + np.arange(3)
    return np.asarray(h[idx.repeat(3, 1).ravel(), np.tile(idx, (1, 3)).ravel()]).reshape(nb, 3, 3)


def _held_dofs(h: sp.csr_matrix, net: Network, active: np.ndarray, rotations: bool) -> np.ndarray:
    """Boolean per dof: dofs the particle's own closed contacts cannot hold.

    A dof with no stiffness of its own is held; a block that is still singular
    (e.g. one oblique contact) is held whole; so are clusters that reach no wall
    through closed contacts (their rigid motion is free)."""
    blocks = _diagonal_blocks(h)
    d = np.einsum("kii->ki", blocks)
    scale = d.max(axis=1)
    held = ~(d > RANK_TOLERANCE * scale[:, None])
    reduced = np.where(held[:, :, None] | held[:, None, :], 0.0, blocks)
    reduced[:, np.arange(3), np.arange(3)] += held * np.where(scale > 0, scale, 1.0)[:, None]
    lam = np.linalg.eigvalsh(reduced)
    held |= (lam[:, 0] <= RANK_TOLERANCE * lam[:, 2])[:, None]
    n = net.n
    held[net.undefined] = True
    if rotations:
        held[n + net.undefined] = True
    fixed = held[:n].all(axis=1)
    pair = active & ~net.is_wall
    ground = np.concatenate([net.a[active & net.is_wall], np.flatnonzero(fixed)])
    graph = sp.coo_matrix((np.ones(pair.sum() + len(ground)),
                           (np.concatenate([net.a[pair], ground]),
                            np.concatenate([net.b[pair], np.full(len(ground), n)]))), shape=(n + 1, n + 1))
    _, label = csgraph.connected_components(graph, directed=False)
    floating = label[:n] != label[n]
    held[:n][floating] = True
    if rotations:
        held[n:][floating] = True
    return held.ravel()


class LinearSolver:
    """H_ff dx = r on the free dofs: a sparse factorisation ("direct": MUMPS LDLᵀ through
    PETSc; "superlu": scipy's SuperLU), or block-Jacobi CG ("cg").

    A factorisation is reused while (active, pinned) repeat. When they change, the last
    factorisation first preconditions CG on the new matrix (a few contacts opened or
    closed are a low-rank change, so this takes a few iterations); only if that fails
    to converge in RECYCLE_ITERATIONS is the new matrix factorised."""

    def __init__(self, kind: str, cg_tolerance: float, pivot: float = 0.0):
        self.kind, self.cg_tolerance, self.pivot = kind, cg_tolerance, pivot
        self.key, self.factor, self.shape = None, None, None
        self.factorisations = self.iterations = 0
        self.factor_time = 0.0        # s spent factorising, summed
        self.memory_mb = 0            # MUMPS' memory for the largest factorisation (INFOG(22), MB)

    def stale(self):
        """The matrices change (a new network): keep the factorisation, as a preconditioner only."""
        self.key = None

    def solve(self, h: sp.csr_matrix, r: np.ndarray, key: bytes) -> np.ndarray:
        """The step; raises :class:`Mechanism` when h is singular for this right-hand side."""
        if self.kind == "cg":
            return self._cg(h, r, self._block_jacobi(h), self.cg_tolerance)
        dx = None
        if key != self.key and self.factor is not None and self.shape == h.shape:
            dx = self._cg(h, r, spla.LinearOperator(h.shape, self.factor), RECYCLE_TOLERANCE, RECYCLE_ITERATIONS)
        if dx is None:
            if key != self.key:
                t = time.perf_counter()
                self.factor = _MumpsFactor(h) if self.kind == "direct" else _superlu(h, self.pivot)
                self.factor_time += time.perf_counter() - t
                self.memory_mb = max(self.memory_mb, getattr(self.factor, "memory_mb", 0))
                self.key, self.shape = key, h.shape
                self.factorisations += 1
            dx = self.factor(r)
        if not np.all(np.isfinite(dx)):
            raise Mechanism("the stiffness matrix is numerically singular")
        return dx

    @staticmethod
    def _block_jacobi(h: sp.csr_matrix) -> spla.LinearOperator:
        nb = h.shape[0] // 3
        inverse = np.linalg.inv(_diagonal_blocks(h))
        return spla.LinearOperator(h.shape, lambda v: np.einsum("kij,kj->ki", inverse, v.reshape(nb, 3)).ravel())

    def _cg(self, h, r, precondition, tolerance, max_iterations=None):
        """Preconditioned CG to ``tolerance``; if it does not converge, None when
        ``max_iterations`` is given, else raises Mechanism."""
        count = [0]

        def tick(_):
            count[0] += 1

        dx, info = spla.cg(h, r, tol=tolerance, atol=0.0, M=precondition,
                           maxiter=max_iterations or min(20 * h.shape[0], CG_MAX_ITERATIONS), callback=tick)
        self.iterations += count[0]
        if info == 0:
            return dx
        if max_iterations:
            return None
        raise Mechanism(f"CG did not converge in {count[0]} iterations")


def _superlu(h: sp.csr_matrix, pivot: float):
    """SuperLU with a symmetric ordering; threshold pivoting keeps an indefinite h (the
    exact Hessian of a compressed network) stable."""
    try:
        lu = spla.splu(h.tocsc(), permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=pivot,
                       options={"SymmetricMode": True})
    except RuntimeError:
        raise Mechanism("the stiffness matrix is exactly singular") from None
    return lu.solve


class _MumpsFactor:
    """MUMPS symmetric LDLᵀ of h (with pivoting, so an indefinite h is fine) on this rank,
    through PETSc; called as ``factor(r)`` for h⁻¹ r.

    Its PETSc objects are destroyed with it: dropping the Python wrappers alone left the
    preconditioner and its factors allocated (petsc4py 3.18: 19 MB per factorisation of a
    60k-dof tridiagonal matrix, 20 MB per solve of the 2k benchmark packing)."""

    def __init__(self, h: sp.csr_matrix):
        from petsc4py import PETSc

        self.error = PETSc.Error
        h = h.tocsr()
        self.matrix = PETSc.Mat().createAIJ(size=h.shape, csr=(h.indptr, h.indices, h.data), comm=PETSc.COMM_SELF)
        self.matrix.setOption(PETSc.Mat.Option.SYMMETRIC, True)
        self.ksp = PETSc.KSP().create(PETSc.COMM_SELF)
        self.ksp.setOperators(self.matrix)
        self.ksp.setType("preonly")
        self.pc = self.ksp.getPC()
        self.pc.setType("cholesky")
        self.pc.setFactorSolverType("mumps")
        self.rhs, self.x = self.matrix.createVecLeft(), self.matrix.createVecRight()
        try:
            self.ksp.setUp()
        except PETSc.Error:
            raise Mechanism("the stiffness matrix is exactly singular") from None
        self.factor = factor = self.pc.getFactorMatrix()
        status = factor.getMumpsInfog(1)
        if status < 0 and status != MUMPS_SINGULAR:
            raise EquilibriumError(f"MUMPS failed on {h.shape[0]} dofs: INFOG(1) = {status}, INFOG(2) = "
                                   f"{factor.getMumpsInfog(2)}" + (" (out of memory)" if status in MUMPS_MEMORY else ""))
        self.memory_mb = factor.getMumpsInfog(22)

    def __call__(self, r: np.ndarray) -> np.ndarray:
        self.rhs.array[:] = r
        try:
            self.ksp.solve(self.rhs, self.x)
        except self.error:
            raise Mechanism("the stiffness matrix is singular (MUMPS solve failed)") from None
        if self.ksp.getConvergedReason() < 0:
            raise Mechanism("the stiffness matrix is singular (MUMPS factorisation failed)")
        return self.x.array.copy()

    def __del__(self):
        for name in ("factor", "pc", "ksp", "matrix", "rhs", "x"):
            if hasattr(self, name):
                getattr(self, name).destroy()


class Mechanism(Exception):
    """The load drives a motion no contact resists (internal to the Newton loop)."""


def _model_ratio(grad: np.ndarray, free: np.ndarray, normal_force: np.ndarray, radius: np.ndarray) -> float:
    """The model's unbalanced ratio: mean over particles of |residual force| (and of
    |residual torque|/R for eq. 3.1, whichever is larger) / mean closed-contact force."""
    n = len(radius)
    g = np.where(free, grad, 0.0).reshape(-1, n, 3)
    size = np.linalg.norm(g, axis=2)
    if len(size) == 2:
        size[1] /= radius
    closed = normal_force[normal_force > 0]
    if len(closed) == 0:
        return 0.0 if not g.any() else float("inf")
    return float(size.mean(axis=1).max() / closed.mean())


def _restrict(h: sp.csr_matrix, free: np.ndarray) -> sp.csr_matrix:
    """h on the free dofs; held dofs get the row and column of the identity, so the size
    and block structure stay and their step is exactly zero."""
    keep = sp.diags(free.astype(float))
    return (keep @ h @ keep + sp.diags((~free).astype(float))).tocsr()


def _excluding(solve_with, rhs: np.ndarray, modes: np.ndarray | None) -> np.ndarray:
    """H⁻¹ rhs with the rigid ``modes`` (k, dofs) excluded: the step minimises the
    quadratic model subject to modesᵀ dx = 0 (a Schur complement on k extra solves)."""
    y = solve_with(rhs)
    if modes is None or not len(modes):
        return y
    z = np.column_stack([solve_with(q) for q in modes])
    return y - z @ np.linalg.solve(modes @ z, modes @ y)


def _trust_step(exact, h, free, rhs, grad, modes, limit, sol) -> np.ndarray | None:
    """Newton step on the exact Hessian, shifted (Levenberg–Marquardt, scaled by the
    Gauss–Newton diagonal) until it descends and moves no ball beyond ``limit``;
    None if no shift up to LM_TRIES decades does."""
    scale = sp.diags(np.where(free, np.maximum(h.diagonal(), 0.0), 0.0))
    shift = 0.0
    for _ in range(LM_TRIES):
        # SuperLU with threshold pivoting: MUMPS' LDLᵀ of these indefinite matrices took
        # 24 GB (delayed pivots) on a 10k frictional packing.
        solver = LinearSolver("superlu", 0.0, pivot=0.1)
        matrix = _restrict(exact + shift * scale, free)
        try:
            dx = _excluding(lambda r: solver.solve(matrix, r, b"exact"), rhs, modes)
        except Mechanism:
            dx = None
        if dx is not None and np.all(np.isfinite(dx)) and np.dot(grad, dx) < 0 and \
                np.all(np.linalg.norm(dx.reshape(-1, 3), axis=1) <= limit):
            sol.shifted_steps += shift > 0
            return dx
        shift = 1e-3 if shift == 0.0 else 10 * shift
    sol.gauss_newton_steps += 1
    return None


def _newton(p: _Problem, x: np.ndarray, settings: Settings, linear: LinearSolver, sol: Solution,
            rigid: np.ndarray | None = None) -> np.ndarray:
    """Semismooth Newton on Ψ. A few balls whose step exceeds max_step·R (a rotation,
    max_step rad) have contact arrangements the model cannot hold (e.g. three nearly
    coplanar contacts: a buckler); they are held from then on and counted as unstable.
    When many balls exceed it, the move is collective and the step is cut to it."""
    net, n = p.net, p.net.n
    limit = settings.max_step * np.concatenate([net.radius, np.ones(n if settings.rotations else 0)])
    unstable = np.zeros(len(limit), dtype=bool)
    previous = None
    for _ in range(settings.max_newton):
        gap = p.gap(x)
        active = gap > 0
        if previous is not None:
            sol.active_set_changes += int(np.count_nonzero(active != previous))
        previous = active
        h, exact = p.hessians(x, active)
        free = ~(_held_dofs(h, net, active, settings.rotations) | np.repeat(unstable, 3))
        grad = p.gradient(x)
        modes = None if rigid is None else rigid * free
        # The excluded modes carry their share of the load to the container: the
        # residual that counts is the rest.
        rest = grad if modes is None else grad - modes.T @ np.linalg.lstsq(modes @ modes.T, modes @ grad, rcond=None)[0]
        sol.model_ratio = _model_ratio(rest, free, net.kn * np.maximum(gap, 0.0), net.radius)
        sol.pinned = np.flatnonzero(~free[:3 * n].reshape(n, 3).any(axis=1))
        sol.held_dofs = int(np.count_nonzero(~free))
        sol.unstable = int(np.count_nonzero(unstable[:n] | (unstable[n:] if settings.rotations else False)))
        if not free.any():
            sol.status = "held"
            return x
        if sol.model_ratio <= settings.tolerance:
            sol.status = "converged"
            return x
        sol.newton_iterations += 1
        rhs = np.where(free, -grad, 0.0)
        dx = None if exact is None else _trust_step(exact, h, free, rhs, grad, modes, limit, sol)
        if dx is None:
            matrix, key = _restrict(h, free), active.tobytes() + free.tobytes()
            try:
                dx = _excluding(lambda r: linear.solve(matrix, r, key), rhs, modes)
            except Mechanism as e:
                sol.status, sol.message = "mechanism", f"{e}: the load drives a motion no contact resists"
                return x
        move = np.linalg.norm(dx.reshape(-1, 3), axis=1)
        too_far = ~(move <= limit)
        if 0 < np.count_nonzero(too_far) <= OUTLIERS * len(limit):
            # A few balls running off: bucklers and the like; hold them.
            unstable |= too_far
            if np.count_nonzero(unstable) > max(10, UNSTABLE_LIMIT * len(limit)):
                sol.status = "mechanism"
                sol.message = (f"{np.count_nonzero(unstable)} balls would move more than {settings.max_step:g} R "
                               "in one step: the load drives a motion no contact resists")
                return x
            continue
        if too_far.any():
            # Many balls at once: a large but collective move; the step is cut to the trust radius.
            dx *= float(np.min(limit / np.maximum(move, 1e-300)))
        e0, slope = p.energy(x), float(np.dot(grad, dx))
        size = np.linalg.norm(grad[free])
        t = 1.0
        # Armijo on Ψ; near the solution Ψ's change sinks below its rounding, and a
        # step that lowers the residual is then taken as descent.
        while p.energy(x + t * dx) > e0 + 1e-4 * t * slope and \
                np.linalg.norm(p.gradient(x + t * dx)[free]) >= (1 - 1e-4 * t) * size:
            t *= 0.5
            if t < 1e-12:
                sol.status = "line_search_failed"
                return x
        x = x + t * dx
    sol.status = "max_iterations"
    return x


def solve(net: Network, force: np.ndarray, torque: np.ndarray | None = None,
          settings: Settings = Settings(), rigid_modes: np.ndarray | None = None,
          linear: LinearSolver | None = None) -> Solution:
    """Minimise Ψ for the network under the unbalanced ``force`` (n, 3) (and ``torque``).

    ``rigid_modes`` (k, dofs), in the layout of ΔU, are motions the container cannot resist (the spin of a frictionless packing in a round tube): they are
    excluded from the increment, not stiffened. ``linear``, the solver of an earlier
    solve on a similar network, lends its factorisation as a preconditioner."""
    t0 = time.perf_counter()
    rot = settings.rotations
    n = net.n
    load = np.asarray(force, dtype=float).reshape(-1).copy()
    if rot:
        load = np.concatenate([load, np.zeros(3 * n) if torque is None else np.asarray(torque, float).ravel()])
    if not np.all(np.isfinite(load)) or not np.all(np.isfinite(net.overlap)):
        raise EquilibriumError("non-finite load or overlap in the network")
    sol = Solution(du=np.zeros((n, 3)), dtheta=np.zeros((n, 3)), status="converged")
    if linear is None or linear.kind != settings.linear_solver:
        linear = LinearSolver(settings.linear_solver, settings.cg_tolerance)
    linear.stale()
    counts = linear.factorisations, linear.iterations, linear.factor_time
    p = _Problem(net, load, rot, settings.geometric)
    x = np.zeros(net.dofs(rot))
    rigid = None if rigid_modes is None or not len(rigid_modes) else np.asarray(rigid_modes, float)
    if n > 0:
        x = _newton(p, x, settings, linear, sol, rigid)
        if rot and net.m:
            x = _coulomb(p, x, settings, linear, sol, rigid)
    sol.factorisations, sol.linear_iterations = linear.factorisations - counts[0], linear.iterations - counts[1]
    sol.factor_time_s = linear.factor_time - counts[2]
    if net.m:
        x[:3 * n] = shorten_freed(net, x[:3 * n].reshape(n, 3)).ravel()
    sol.du = x[:3 * n].reshape(n, 3)
    if rot:
        sol.dtheta = x[3 * n:].reshape(n, 3)
    sol.normal_force = net.kn * np.maximum(p.gap(x), 0.0) if net.m else np.zeros(0)
    sol.open_contacts = int(np.count_nonzero(sol.normal_force == 0))
    sol.solve_time_s = time.perf_counter() - t0
    return sol


def shorten_freed(net: Network, du: np.ndarray) -> np.ndarray:
    """Balls that the solve frees (all their contacts open, no force on them) moved along
    their Newton direction, which the linear model leaves unbounded. Each is moved only
    the fraction of it that opens its last contact; the equilibrium is unchanged."""
    du = du.copy()
    gap = net.shifted_overlap() + net.normal_operator() @ du.ravel()
    touched = np.zeros(net.n, dtype=bool)
    touched[net.a] = True
    touched[net.b[net.b >= 0]] = True
    closed = np.zeros(net.n, dtype=bool)
    closed[net.a[gap > 0]] = True
    closed[net.b[(gap > 0) & (net.b >= 0)]] = True
    freed = touched & ~closed & np.any(du != 0, axis=1)
    freed[net.b[(net.b >= 0) & freed[net.a]]] = False   # pairs of freed balls keep their full move
    freed[net.a[(net.b >= 0) & freed[np.maximum(net.b, 0)]]] = False
    for side, other, sign in ((net.a, net.b, 1.0), (net.b, net.a, -1.0)):
        c = (side >= 0) & freed[np.maximum(side, 0)]
        if not c.any():
            continue
        # α(t) = α − nᵀΔw + sign·nᵀ(t Δu_ball) − sign·nᵀΔu_other ≤ 0  ⇒  t ≥ t_c
        move = sign * np.einsum("ij,ij->i", net.normal[c], du[side[c]])
        rest = gap[c] - move
        need = np.where(move < 0, np.clip(rest / np.maximum(-move, 1e-300), 0.0, 1.0), 0.0)
        t = np.zeros(net.n)
        np.maximum.at(t, side[c], need)
        balls = np.unique(side[c])
        du[balls] *= t[balls, None]
    return du


def trial_tangential_force(p: _Problem, x: np.ndarray) -> np.ndarray:
    """Present tangential force plus kt·Δγ on every contact (m, 3) (N)."""
    net = p.net
    gamma = (p.gamma0 + p.bt @ x).reshape(-1, 3)
    return net.tangential_force + net.kt[:, None] * gamma


def _coulomb(p: _Problem, x: np.ndarray, settings: Settings, linear: LinearSolver, sol: Solution,
             rigid: np.ndarray | None) -> np.ndarray:
    """Outer iteration: contacts beyond |V| ≤ μN slide at μN along their trial force."""
    net = p.net
    stick = np.ones(net.m, dtype=bool)
    for k in range(settings.coulomb_passes + 1):
        normal = net.kn * np.maximum(p.gap(x), 0.0)
        trial = trial_tangential_force(p, x)
        size = np.linalg.norm(trial, axis=1)
        limit = net.friction * normal
        over = stick & (size > limit * (1 + 1e-9) + 1e-300)
        sol.slipping = int(np.count_nonzero(~stick | over))
        if not over.any() or k == settings.coulomb_passes:
            sol.coulomb_passes = k
            return x
        stick &= ~over
        direction = trial / np.maximum(size, 1e-300)[:, None]
        slide = limit[:, None] * direction - net.tangential_force
        p.set_stick(stick, slide)
        linear.stale()
        x = _newton(p, x, settings, linear, sol, rigid)
    return x


__all__ = ["Settings", "Solution", "EquilibriumError", "LinearSolver", "solve", "potential"]
