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

On the paper's linearised network Ψ is convex and piecewise quadratic. With
``geometric`` the pairs' overlaps follow the exact geometry, α = R_a + R_b − |r| with
r = x_b − x_a (walls are planar facets, exact as they are). Ψ is minimised by semismooth
Newton (Gauss–Newton for the exact geometry) on the active set (closed contacts) with a
backtracking line search on Ψ, so every step descends. The Newton matrix is the
network's stiffness on a fixed pattern
(:mod:`orchestrator.accelerator.stiffness`), factorised by a sparse Cholesky: a change of
the active set is a numeric refactorisation only. Particles whose own active contacts
cannot hold them (rattlers, one or two contacts, coplanar normals) and clusters touching
no wall are held fixed (pinned) for the step; nothing is added to the stiffness (but
1e-9 of its mean diagonal where the factorisation still finds it singular). The
container's rigid modes (the spin of a frictionless packing in a round tube) are projected
out of each step's load. eq. 3.1 keeps tangential springs elastic (stick); contacts whose trial force exceeds Coulomb
(|V| > μN) slide at the Coulomb force of the present normal force, and stick again where
their trial force falls back within it, in an outer iteration (``coulomb_passes``).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.csgraph as csgraph

from orchestrator.accelerator.network import Network
from orchestrator.accelerator.stiffness import LinearSolver, Mechanism, Pattern, diagonal_blocks

RANK_TOLERANCE = 1e-8   # a particle's own stiffness block with λmin < this·λmax is singular
OUTLIERS = 0.02         # at most this fraction of balls beyond the trust radius are held, not followed
UNSTABLE_LIMIT = 0.3    # more than this fraction of balls unstable: the whole network is a mechanism


class EquilibriumError(RuntimeError):
    """The network has no equilibrium reachable by the solver, with the reason."""


@dataclass
class Settings:
    rotations: bool = False           # eq. 3.1 (True) or eq. 3.2 (False)
    linear_solver: str = "mumps"      # "mumps", "cholmod" (sparse Cholesky) or "cg" (block-Jacobi CG)
    tolerance: float = 1e-11          # model ratio: mean |residual| / mean contact force
    max_newton: int = 60
    max_step: float = 0.1             # trust radius: largest centre move per Newton step, fraction of R
    coulomb_passes: int = 5
    cg_tolerance: float = 1e-12
    geometric: bool = True            # exact pair geometry (False: the paper's linearised network)
    comm: object = None               # mpi4py communicator whose ranks share MUMPS' work (None: this process)


@dataclass
class Solution:
    du: np.ndarray                    # (n, 3) centre displacements (m)
    dtheta: np.ndarray                # (n, 3) rotations (rad), zeros for eq. 3.2
    status: str                       # "converged", "held", "mechanism", "max_iterations", "line_search_failed"
    message: str = ""
    newton_iterations: int = 0
    active_set_changes: int = 0       # contacts opened or closed, summed over Newton steps
    factorisations: int = 0
    linear_iterations: int = 0        # CG iterations (linear_solver "cg")
    factor_time_s: float = 0.0        # of solve_time_s: the numeric factorisations
    symbolic: int = 0                 # symbolic analyses (one per pattern: one per solve)
    memory_mb: int = 0                # MUMPS' memory for its factorisation (MB; 0 for CHOLMOD and CG)
    factor_gflop: float = 0.0         # MUMPS' operations of one factorisation on this rank, its part's (1e9)
    regularised: int = 0              # factorisations that found the matrix singular and were regularised
    model_ratio: float = 0.0          # the model's own unbalanced ratio at the solution
    initial_model_ratio: float = float("nan")   # and before the first step
    pinned: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))  # fully held particles
    held_dofs: int = 0                # dofs held fixed (no stiffness of their own)
    unstable: int = 0                 # balls held because the linear model lets them run away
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
    """Ψ, its gradient and Gauss–Newton Hessian for fixed stick/slip states, the pairs'
    overlaps linearised or (``geometric``) exact."""

    def __init__(self, net: Network, load: np.ndarray, rotations: bool, geometric: bool):
        self.net, self.rotations = net, rotations
        self.bn = net.normal_operator(rotations)
        self.alpha = net.shifted_overlap()
        self.load = load + net.normal_load(net.kn * np.maximum(net.overlap, 0.0), rotations)
        self.extra = np.zeros_like(load)
        self.pair = np.flatnonzero(~net.is_wall) if geometric and net.branch is not None else np.zeros(0, int)
        if len(self.pair):
            self.reach = net.overlap[self.pair] + np.linalg.norm(net.branch[self.pair], axis=1)
        self.pattern = Pattern(net, rotations)
        self.kt = None
        self._at = None
        if rotations:
            self.bt = net.tangential_operator()
            self.gamma0 = net.wall_slip().ravel()
            self.set_stick(np.ones(net.m, dtype=bool), np.zeros((net.m, 3)))

    def set_stick(self, stick: np.ndarray, slip_force: np.ndarray):
        """Tangential springs on ``stick`` contacts; ``slip_force`` (m, 3) on a for the others."""
        self.kt = self.net.kt * stick
        self.kt_rows = np.repeat(self.kt, 3)
        self.extra = -(self.bt.T @ (slip_force * ~stick[:, None]).ravel())

    def _geometry(self, x):
        """Overlaps (m,) and normals (m, 3) at x (the stored normals but for the pairs of
        the exact geometry, along their present branches), the last x's kept."""
        if self._at is not None and np.array_equal(self._at[0], x):
            return self._at[1]
        gap, normal = self.alpha + self.bn @ x, self.net.normal
        if len(self.pair):
            net, n = self.net, self.net.n
            u = x[:3 * n].reshape(n, 3)
            r = net.branch[self.pair] + u[net.b[self.pair]] - u[net.a[self.pair]]
            length = np.linalg.norm(r, axis=1)
            gap[self.pair] = self.reach - length
            normal = net.normal.copy()
            normal[self.pair] = r / length[:, None]
        self._at = (x.copy(), (gap, normal))
        return gap, normal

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
        gap, normal = self._geometry(x)
        g = self.net.normal_load(self.net.kn * np.maximum(gap, 0.0), self.rotations, normal) - self.load - self.extra
        if self.rotations:
            g += self.bt.T @ (self.kt_rows * (self.gamma0 + self.bt @ x))
        return g

    def hessian(self, x, active) -> np.ndarray:
        """The Gauss–Newton Hessian's values in :attr:`pattern`: the springs of the active
        contacts along the normals at x (the stored ones for the linear network; with the
        exact geometry, the pairs' present branches). It leaves out the geometric
        stiffness −kn α/|r| (I − n nᵀ) of a compressed pair (about 1e-3 kn here), so it
        stays positive definite and the Newton steps converge at that rate."""
        return self.pattern.values(self.net.kn * active, self.kt, self._geometry(x)[1])


def _held_dofs(h: sp.csr_matrix, net: Network, active: np.ndarray, rotations: bool) -> np.ndarray:
    """Boolean per dof: dofs the particle's own closed contacts cannot hold.

    A dof with no stiffness of its own is held; a block that is still singular
    (e.g. one oblique contact) is held whole; so are clusters that reach no wall
    through closed contacts (their rigid motion is free)."""
    blocks = diagonal_blocks(h)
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


def _project(rhs: np.ndarray, modes: np.ndarray | None) -> np.ndarray:
    """``rhs`` without its components along the rigid ``modes`` (k, dofs): their share of
    the load goes to the container, which no step can take up."""
    if modes is None or not len(modes):
        return rhs
    return rhs - modes.T @ np.linalg.lstsq(modes @ modes.T, modes @ rhs, rcond=None)[0]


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
    for iteration in range(settings.max_newton + 1):      # the last pass only measures the last step
        gap = p.gap(x)
        active = gap > 0
        if previous is not None:
            sol.active_set_changes += int(np.count_nonzero(active != previous))
        previous = active
        h = p.hessian(x, active)
        free = ~(_held_dofs(p.pattern.matrix(h), net, active, settings.rotations) | np.repeat(unstable, 3))
        grad = p.gradient(x)
        modes = None if rigid is None else rigid * free
        # The excluded modes carry their share of the load to the container: the
        # residual that counts is the rest.
        rest = grad if modes is None else grad - modes.T @ np.linalg.lstsq(modes @ modes.T, modes @ grad, rcond=None)[0]
        sol.model_ratio = _model_ratio(rest, free, net.kn * np.maximum(gap, 0.0), net.radius)
        if np.isnan(sol.initial_model_ratio):
            sol.initial_model_ratio = sol.model_ratio
        sol.pinned = np.flatnonzero(~free[:3 * n].reshape(n, 3).any(axis=1))
        sol.held_dofs = int(np.count_nonzero(~free))
        sol.unstable = int(np.count_nonzero(unstable[:n] | (unstable[n:] if settings.rotations else False)))
        if not free.any():
            sol.status = "held"
            return x
        if sol.model_ratio <= settings.tolerance:
            sol.status = "converged"
            return x
        if iteration == settings.max_newton:
            sol.status = "max_iterations"
            return x
        sol.newton_iterations += 1
        rhs = np.where(free, -grad, 0.0)
        try:
            dx = linear.step(p.pattern.hold(h, free), _project(rhs, modes), singular=modes is not None)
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
    return x


def solve(net: Network, force: np.ndarray, torque: np.ndarray | None = None,
          settings: Settings = Settings(), rigid_modes: np.ndarray | None = None) -> Solution:
    """Minimise Ψ for the network under the unbalanced ``force`` (n, 3) (and ``torque``).

    ``rigid_modes`` (k, dofs), in the layout of ΔU, are motions the container cannot
    resist (the spin of a frictionless packing in a round tube): they are projected out
    of the load, not stiffened."""
    t0 = time.perf_counter()
    rot = settings.rotations
    n = net.n
    load = np.asarray(force, dtype=float).reshape(-1).copy()
    if rot:
        load = np.concatenate([load, np.zeros(3 * n) if torque is None else np.asarray(torque, float).ravel()])
    if not np.all(np.isfinite(load)) or not np.all(np.isfinite(net.overlap)):
        raise EquilibriumError("non-finite load or overlap in the network")
    sol = Solution(du=np.zeros((n, 3)), dtheta=np.zeros((n, 3)), status="converged")
    p = _Problem(net, load, rot, settings.geometric)
    linear = LinearSolver(p.pattern, settings.linear_solver, settings.cg_tolerance, settings.comm)
    x = np.zeros(net.dofs(rot))
    rigid = None if rigid_modes is None or not len(rigid_modes) else np.asarray(rigid_modes, float)
    try:
        if n > 0:
            x = _newton(p, x, settings, linear, sol, rigid)
            if rot and net.m:
                x = _coulomb(p, x, settings, linear, sol, rigid)
    finally:
        linear.close()
    sol.factorisations, sol.linear_iterations = linear.factorisations, linear.iterations
    sol.factor_time_s, sol.symbolic = linear.factor_time, linear.symbolic
    sol.memory_mb, sol.regularised = linear.memory_mb, linear.regularised
    sol.factor_gflop = linear.flops / 1e9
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
    """Present tangential force plus kt·Δγ on every contact (m, 3) (N): the elastic
    trial force, sliding contacts' too."""
    net = p.net
    gamma = (p.gamma0 + p.bt @ x).reshape(-1, 3)
    return net.tangential_force + net.kt[:, None] * gamma


def _coulomb(p: _Problem, x: np.ndarray, settings: Settings, linear: LinearSolver, sol: Solution,
             rigid: np.ndarray | None) -> np.ndarray:
    """Outer iteration: each pass, a contact whose trial force exceeds |V| ≤ μN (N of the
    present state) slides at μN along its trial force, one whose trial force is within it
    sticks; until the stick states repeat."""
    net = p.net
    stick = np.ones(net.m, dtype=bool)
    for k in range(settings.coulomb_passes + 1):
        normal = net.kn * np.maximum(p.gap(x), 0.0)
        trial = trial_tangential_force(p, x)
        size = np.linalg.norm(trial, axis=1)
        limit = net.friction * normal
        slides = size > limit * (1 + 1e-9) + 1e-300
        sol.slipping = int(np.count_nonzero(slides))
        if np.array_equal(~slides, stick) or k == settings.coulomb_passes:
            sol.coulomb_passes = k
            return x
        stick = ~slides
        direction = trial / np.maximum(size, 1e-300)[:, None]
        p.set_stick(stick, limit[:, None] * direction - net.tangential_force)
        x = _newton(p, x, settings, linear, sol, rigid)
    return x


__all__ = ["Settings", "Solution", "EquilibriumError", "solve", "potential"]
