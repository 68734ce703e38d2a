"""The equilibrium kernel (orchestrator.accelerator.equilibrium) against hand-computed answers.

No solver is involved: networks are built from arrays. Units SI."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import scipy.sparse as sp
import scipy.sparse.linalg as spla
from scipy.optimize import minimize

from orchestrator.accelerator.equilibrium import EquilibriumError, Settings, potential, solve
from orchestrator.accelerator.network import Network, network_from_contacts
from orchestrator.accelerator.stiffness import Pattern

KN, R, D0 = 1e5, 1e-3, 1e-6


def chain(load_on_middle: float, kn: float = KN):
    """wall | 0 | 1 | 2 | wall along x, every overlap D0, a force on sphere 1 (+x)."""
    s = 2 * R - D0
    x = np.array([[R - D0, 0, 0], [R - D0 + s, 0, 0], [R - D0 + 2 * s, 0, 0]])
    top = x[2, 0] + R - D0
    net = network_from_contacts(np.full(3, R), x, [[0, 1], [1, 2]], [D0, D0], [0, 2],
                                [[0, 0, 0], [top, 0, 0]], [D0, D0], kn, kn)
    force = np.zeros((3, 3))
    force[1, 0] = load_on_middle
    return net, force


def residual(net, force, du):
    """Net force after the increment, from the springs directly (test oracle)."""
    alpha = net.overlap + np.einsum("ij,ij->i", net.normal, du[net.a] - np.where(net.b[:, None] >= 0, du[net.b], 0))
    change = -(net.kn * (np.maximum(alpha, 0) - np.maximum(net.overlap, 0)))[:, None] * net.normal
    out = force.copy()
    np.add.at(out, net.a, change)
    pair = net.b >= 0
    np.add.at(out, net.b[pair], -change[pair])
    return out


def test_chain_matches_hand_solution():
    p = 0.3 * KN * D0
    net, force = chain(p)
    sol = solve(net, force)
    assert sol.status == "converged"
    # K = kn·tridiag(-1, 2, -1): u = K⁻¹ [0, P, 0] = P/kn · [1/2, 1, 1/2]
    np.testing.assert_allclose(sol.du[:, 0], p / KN * np.array([0.5, 1.0, 0.5]), rtol=1e-12)
    np.testing.assert_array_equal(sol.du[:, 1:], 0.0)
    np.testing.assert_allclose(residual(net, force, sol.du), 0.0, atol=1e-12 * p)


def test_chain_opens_contacts_without_tension():
    """P = 3 kn δ0 opens wall–0 and 0–1; then f12 = f2w = P: u2 = P/kn − δ0, u1 = 2P/kn − 2δ0,
    and ball 0 floats with no force between the wall and ball 1."""
    p = 3 * KN * D0
    net, force = chain(p)
    sol = solve(net, force)
    assert sol.status == "converged"
    np.testing.assert_allclose(sol.du[1:, 0], [2 * p / KN - 2 * D0, p / KN - D0], rtol=1e-12)
    np.testing.assert_allclose(sol.du[0, 0], D0, rtol=1e-12)   # moved just far enough to be free
    np.testing.assert_allclose(sol.normal_force, [0, p, 0, p], atol=1e-12 * p)
    np.testing.assert_allclose(residual(net, force, sol.du), 0.0, atol=1e-12 * p)


def test_printed_functional_leaves_half_the_load():
    """The paper's −½ΔTᵀΔU: its minimiser leaves ½T unbalanced; the consistent one leaves 0.
    Both minimised by scipy's BFGS on the energy alone, independently of the Newton solver."""
    p = 0.3 * KN * D0
    net, force = chain(p)
    scale = p / KN
    for factor, left in ((1.0, 0.0), (0.5, 0.5)):
        result = minimize(lambda y: potential(net, force.ravel(), y * scale, load_factor=factor) / (p * scale),
                          np.zeros(9), method="BFGS", options={"gtol": 1e-12})
        du = result.x.reshape(3, 3) * scale
        np.testing.assert_allclose(residual(net, force, du)[1, 0], left * p, atol=1e-6 * p)
    np.testing.assert_allclose(solve(net, force).du.ravel() / scale, minimize(
        lambda y: potential(net, force.ravel(), y * scale) / (p * scale), np.zeros(9), method="BFGS",
        options={"gtol": 1e-12}).x, atol=1e-6)


def lattice(nx: int, ny: int, nz: int, kn: float = KN):
    """Spheres on a cubic lattice in a box of six walls, every overlap D0."""
    s = 2 * R - D0
    grid = np.stack(np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij"), -1).reshape(-1, 3)
    x = (R - D0) + s * grid
    index = {tuple(g): k for k, g in enumerate(grid.tolist())}
    pairs, walls, points = [], [], []
    for k, g in enumerate(grid.tolist()):
        for axis, size in enumerate((nx, ny, nz)):
            up = list(g)
            up[axis] += 1
            if up[axis] < size:
                pairs.append([k, index[tuple(up)]])
            for side, touching in ((0.0, g[axis] == 0), (x[k, axis] + R - D0, g[axis] == size - 1)):
                if touching:
                    point = x[k].copy()
                    point[axis] = side
                    walls.append(k)
                    points.append(point)
    net = network_from_contacts(np.full(len(x), R), x, pairs, np.full(len(pairs), D0), walls, points,
                                np.full(len(walls), D0), kn, kn)
    return net, grid


def test_cubic_lattice_under_uniform_load():
    """Each column is n springs-plus-one in series under a uniform load F per ball:
    u_k = −F/kn · (k + 1)(n − k)/2 along x; nothing moves sideways."""
    nx = 5
    net, grid = lattice(nx, 3, 4)
    f = 0.1 * KN * D0
    force = np.zeros((net.n, 3))
    force[:, 0] = -f
    for solver in ("cholmod", "mumps", "cg"):
        sol = solve(net, force, settings=Settings(linear_solver=solver))
        k = grid[:, 0]
        expected = -f / KN * (k + 1) * (nx - k) / 2
        np.testing.assert_allclose(sol.du[:, 0], expected, rtol=1e-9)
        np.testing.assert_allclose(sol.du[:, 1:], 0.0, atol=1e-12 * f / KN)
        assert sol.model_ratio <= 1e-11


def test_wall_motion_is_a_prescribed_displacement():
    """Moving the right wall by −w into the chain is the same as loading: u = w·[1/4, 1/2, 3/4]."""
    net, force = chain(0.0)
    w = 0.2 * D0
    net.wall_motion = np.zeros((net.m, 3))
    net.wall_motion[3] = [-w, 0, 0]
    sol = solve(net, force)
    np.testing.assert_allclose(sol.du[:, 0], -w * np.array([0.25, 0.5, 0.75]), rtol=1e-10)
    np.testing.assert_allclose(sol.normal_force, KN * (D0 + w / 4), rtol=1e-12)


def pressed_ball(kt: float, friction: float = 0.5):
    """One ball pressed between a bottom wall (x = 0) and a top wall (x = 2R − 2δ0)."""
    x = np.array([[R - D0, 0.0, 0.0]])
    return network_from_contacts(np.array([R]), x, np.zeros((0, 2)), [], [0, 0],
                                 [[0, 0, 0], [2 * R - 2 * D0, 0, 0]], [D0, D0], KN, kt,
                                 friction=friction, wall_friction=friction)


def test_eq31_sheared_ball_translates_and_twisted_ball_rotates():
    """Force F_y: both contact points stick, u_y = F/(2 kt), no rotation.
    Torque M_z: u = 0, θ_z = M/(2 kt a²), a = R − δ0/2 the lever arm."""
    kt = 0.4 * KN
    net = pressed_ball(kt)
    f = 0.01 * KN * D0
    sol = solve(net, [[0, f, 0]], [[0, 0, 0]], Settings(rotations=True))
    np.testing.assert_allclose(sol.du[0], [0, f / (2 * kt), 0], atol=1e-12 * f / kt)
    np.testing.assert_allclose(sol.dtheta[0], 0.0, atol=1e-12 * f / (kt * R))
    m = f * R
    sol = solve(net, [[0, 0, 0]], [[0, 0, m]], Settings(rotations=True))
    np.testing.assert_allclose(sol.du[0], 0.0, atol=1e-12 * f / kt)
    np.testing.assert_allclose(sol.dtheta[0], [0, 0, m / (2 * kt * (R - D0 / 2) ** 2)], rtol=1e-12)
    assert sol.slipping == 0


def test_eq31_detects_coulomb_sliding():
    """F_y above μ·(N_bottom + N_top): both contacts slide, the ball cannot be held sideways."""
    net = pressed_ball(0.4 * KN, friction=0.1)
    f = 0.5 * KN * D0
    sol = solve(net, [[0, f, 0]], [[0, 0, 0]], Settings(rotations=True))
    assert sol.slipping == 2
    assert np.all(np.isfinite(sol.du)) and np.all(np.isfinite(sol.dtheta))


@pytest.mark.parametrize("kn", [1e3, 1e5, 1e7, 1e9])
@pytest.mark.parametrize("rotations", [False, True])
def test_stiffness_range(kn, rotations):
    """kn from 1e3 to 1e9 N/m, loads a fixed fraction of kn·δ0: converges to the same shape."""
    net, grid = lattice(4, 3, 3, kn=kn)
    force = np.zeros((net.n, 3))
    force[:, 0] = -0.05 * kn * D0
    force[:, 1] = 0.01 * kn * D0 * np.sin(np.arange(net.n))
    sol = solve(net, force, np.zeros((net.n, 3)), Settings(rotations=rotations))
    assert sol.status == "converged", sol.message
    assert sol.model_ratio <= 1e-11
    reference = solve(lattice(4, 3, 3, kn=1e5)[0], force * 1e5 / kn, np.zeros((net.n, 3)),
                      Settings(rotations=rotations))
    np.testing.assert_allclose(sol.du, reference.du, atol=1e-9 * D0)


@pytest.mark.parametrize("kn", [1e3, 1e9])
def test_load_on_a_mechanism_stops_with_a_message(kn):
    """A soft lattice under a load far beyond kn·δ0: contacts open and balls slide sideways
    with nothing to stop them; the solver stops with a message, finite, moves bounded."""
    net, _ = lattice(4, 3, 3, kn=kn)
    force = np.zeros((net.n, 3))
    force[:, 0] = -0.05
    force[:, 1] = 0.01 * np.sin(np.arange(net.n))
    sol = solve(net, force)
    assert sol.status in ("converged", "mechanism")
    assert sol.status == "converged" or "no contact resists" in sol.message
    assert np.all(np.isfinite(sol.du))
    assert np.abs(sol.du).max() <= Settings().max_step * R * Settings().max_newton


@pytest.mark.parametrize("ratio", [0.1, 10.0])
def test_kn_over_kt_extremes(ratio):
    net, _ = lattice(4, 3, 3)
    net.kt = net.kn / ratio
    force = np.random.default_rng(1).normal(scale=0.02 * KN * D0, size=(net.n, 3))
    torque = np.random.default_rng(2).normal(scale=0.02 * KN * D0 * R, size=(net.n, 3))
    net.friction[:] = 10.0
    sol = solve(net, force, torque, Settings(rotations=True))
    assert sol.status == "converged"
    assert sol.model_ratio <= 1e-11 and sol.slipping == 0


def test_one_ball_and_two_balls():
    net = pressed_ball(KN)
    sol = solve(net, [[-0.1 * KN * D0, 0, 0]])
    np.testing.assert_allclose(sol.du[0, 0], -0.1 * D0 / 2, rtol=1e-12)
    two = network_from_contacts(np.full(2, R), np.array([[R - D0, 0, 0], [3 * R - 2 * D0, 0, 0]]),
                                [[0, 1]], [D0], [0], [[0, 0, 0]], [D0], KN, KN)
    sol = solve(two, [[0, 0, 0], [-0.1 * KN * D0, 0, 0]])
    np.testing.assert_allclose(sol.du[:, 0], [-0.1 * D0, -0.2 * D0], rtol=1e-12)


def test_all_rattlers_and_zero_contacts():
    """Balls touching nothing cannot be held: all are pinned, nothing moves, no NaN."""
    x = np.array([[0, 0, 0], [5 * R, 0, 0], [0, 5 * R, 0]], dtype=float)
    net = network_from_contacts(np.full(3, R), x, np.zeros((0, 2)), [], [], np.zeros((0, 3)), [], KN, KN)
    gravity = np.tile([-1e-4, 0, 0], (3, 1))
    for rotations in (False, True):
        sol = solve(net, gravity, np.zeros((3, 3)), Settings(rotations=rotations))
        assert sol.status == "held" and len(sol.pinned) == 3
        np.testing.assert_array_equal(sol.du, 0.0)
    empty = network_from_contacts(np.zeros(0), np.zeros((0, 3)), np.zeros((0, 2)), [], [], np.zeros((0, 3)),
                                  [], KN, KN)
    assert solve(empty, np.zeros((0, 3))).status == "converged"


def test_coincident_centres_are_held_not_nan():
    x = np.array([[R - D0, 0, 0], [R - D0, 0, 0], [3 * R - 2 * D0, 0, 0]])
    net = network_from_contacts(np.full(3, R), x, [[0, 1], [1, 2]], [2 * R, D0], [0], [[0, 0, 0]], [D0], KN, KN)
    assert list(net.undefined) == [0, 1]
    sol = solve(net, np.tile([-0.01 * KN * D0, 0, 0], (3, 1)))
    assert np.all(np.isfinite(sol.du))
    assert {0, 1} <= set(sol.pinned.tolist())


def test_large_overlap_forty_percent_of_radius():
    global D0
    saved, D0 = D0, 0.4 * R
    try:
        p = 0.3 * KN * D0
        net, force = chain(p)
        sol = solve(net, force)
        np.testing.assert_allclose(sol.du[:, 0], p / KN * np.array([0.5, 1.0, 0.5]), rtol=1e-12)
    finally:
        D0 = saved


def test_bad_input_is_refused():
    net, force = chain(1.0)
    force[0, 0] = np.nan
    with pytest.raises(EquilibriumError, match="non-finite"):
        solve(net, force)


def test_a_push_on_a_known_network_is_the_direct_solution():
    """One Newton step of the paper's linear network solve (every contact closed, none
    opening) is the linear system K Δu = F: the same as scipy's sparse LU of Bᵀ diag(kn) B."""
    net, grid = lattice(4, 3, 3)
    rng = np.random.default_rng(7)
    force = 0.01 * KN * D0 * rng.standard_normal((net.n, 3))
    sol = solve(net, force, settings=Settings(geometric=False))
    b = net.normal_operator()
    k = (b.T @ sp.diags(net.kn) @ b).tocsc()
    np.testing.assert_allclose(sol.du.ravel(), spla.spsolve(k, force.ravel()), rtol=1e-9, atol=1e-15)
    assert sol.newton_iterations == 1 and sol.factorisations == 1 and sol.symbolic == 1


def test_normal_load_is_the_transposed_operator():
    """B_nᵀ f scattered contact by contact (the Newton's gradient) equals the CSR
    operator's transpose product, walls and pairs, with and without spins."""
    net, _ = elbow_bed()
    f = np.random.default_rng(3).standard_normal(net.m)
    for rotations in (False, True):
        np.testing.assert_allclose(net.normal_load(f, rotations), net.normal_operator(rotations).T @ f,
                                   rtol=1e-12, atol=1e-12 * np.abs(f).max())


def test_split_leaves_no_edge_between_parts():
    """METIS' split of the elbow bed's node graph among 2, 3 and 4 ranks: no pattern
    entry joins two parts' interiors, every part holds nodes, a power of 2 is balanced
    within 10 % and the separator is a small share; the nested-dissection order is a
    permutation."""
    from orchestrator.accelerator.ordering import nested_dissection, split
    from orchestrator.accelerator.stiffness import Pattern

    net, _ = elbow_bed()
    start, col = Pattern(net, False).graph
    row = np.repeat(np.arange(len(start) - 1), np.diff(start))
    for parts in (2, 3, 4):
        part = split(start, col, parts)
        inner = (part[row] >= 0) & (part[col] >= 0)
        assert not np.any(inner & (part[row] != part[col]))
        sizes = np.bincount(part[part >= 0], minlength=parts)
        assert len(sizes) == parts and sizes.min() > 0
        if parts in (2, 4):
            assert sizes.max() < 1.1 * sizes.min()
        assert np.count_nonzero(part < 0) < 0.15 * net.n
    order = nested_dissection(start, col)
    assert np.array_equal(np.sort(order), np.arange(net.n))


def elbow_bed() -> tuple[Network, np.ndarray]:
    """The frictional filler of the coupled elbow (cases/elbow-small.toml at the Hertz
    stiffness, 1,945 balls, μ 0.05) as the accelerator pulled it after a wall change: its
    contacts and near contacts, and LIGGGHTS' unbalanced forces (n, 3) N."""
    d = np.load(Path(__file__).parent / "data" / "elbow_bed.npz")
    fields = {k: d[k] for k in d.files if k != "force"}
    fields.update(a=fields["a"].astype(np.int64), b=fields["b"].astype(np.int64))
    return Network(**fields), d["force"]


def test_a_newton_step_on_a_bed_with_floppy_modes_descends():
    """At coordination 5.3 (< 6) the bed's normal springs alone have floppy modes that no
    hold catches, and the sparse Cholesky told the matrix is SPD meets a near-zero pivot
    without an error. The step must still solve its (regularised) system, so that the
    potential falls: a step that solved nothing left the line search stuck at zero
    (status "line_search_failed", no ball moved)."""
    net, force = elbow_bed()
    sol = solve(net, force, settings=Settings(geometric=False, max_newton=1))
    assert sol.status != "line_search_failed"
    assert np.abs(sol.du).max() > 0
    assert potential(net, force.ravel(), sol.du.ravel()) < potential(net, force.ravel(), np.zeros(3 * net.n))


def test_one_symbolic_analysis_per_pattern():
    """A load that opens contacts over several Newton steps (the chain under 3 kn δ0):
    every step refactorises numerically on the network's one pattern; MUMPS ran one
    symbolic analysis for the whole solve and one numeric factorisation per step."""
    from orchestrator.accelerator.stiffness import LinearSolver, Pattern

    net, force = chain(3 * KN * D0)
    sol = solve(net, force, settings=Settings(geometric=False))
    assert sol.status == "converged" and sol.active_set_changes >= 2 and sol.factorisations >= 2
    assert sol.symbolic == 1
    linear = LinearSolver(Pattern(net, False))
    data = linear.pattern.values(net.kn)
    for scale in (1.0, 2.0, 2.0, 3.0):
        linear.step(scale * data, np.ones(linear.pattern.size), singular=True)
    assert linear.direct.mumps.jobs == {1: 1, 2: 3, 3: 4}
    linear.close()


def test_the_wall_stiffness_is_each_wall_spring_in_series_with_its_balls_other_contacts():
    """wall | 0 | 1 | wall along x, then a ball 2 on the first wall touching ball 3 at 60°
    to the wall normal, and ball 4 on the wall alone: kn in series with kn (1/2), with kn
    cos² 60° (1/5), with nothing (0). The chain's exact condensed stiffness, three springs
    in series (kn/3), lies below the estimate, which holds the neighbours."""
    from orchestrator.accelerator.stiffness import wall_stiffness

    x, c60 = np.array([1.0, 0, 0]), np.array([0.5, np.sqrt(0.75), 0])
    pairs = np.array([[0, 1], [2, 3]])
    walls = np.array([0, 1, 2, 4])
    s = wall_stiffness(5, pairs, np.array([x, c60]), np.full(2, KN), walls, np.array([x, -x, x, x]),
                       np.full(4, KN))
    np.testing.assert_allclose(s, [KN / 2, KN / 2, KN / 5, 0.0], rtol=1e-12)
    assert s[0] > KN / 3


def test_the_condensed_stiffness_of_a_chain_is_its_springs_in_series():
    """wall | 0 | 1 | 2 | wall: moving the first wall, the balls free, meets four springs in
    series, kn/4; moving both walls in by one unit squeezes the chain by two, S = kn/4 · 2²
    = kn (to the regularisation of the floppy transverse modes, 1e-9)."""
    from orchestrator.accelerator.stiffness import condensed_stiffness

    net, _ = chain(0.0)
    motion = np.zeros((net.m, 3))
    first = np.flatnonzero(net.is_wall)[0]
    motion[first] = [1.0, 0, 0]
    assert condensed_stiffness(net, motion) == pytest.approx(KN / 4, rel=1e-7)
    walls = np.flatnonzero(net.is_wall)
    motion[walls[1]] = [-1.0, 0, 0]
    assert condensed_stiffness(net, motion) == pytest.approx(KN, rel=1e-7)


def test_a_ball_between_two_walls_rolls_with_a_sliding_wall():
    """One ball pressed between walls at x = ±R, the far wall slid along y: with normal
    springs only nothing resists (the motion is tangential); with sticking tangential
    springs and the ball's spin it rolls, S = 0 to the regularisation of the free spin
    about x (2e-4 kn: it is scaled by the mean diagonal, the translations'), against kt/2
    had the spin been held; the near wall pushed in meets kn/2."""
    from orchestrator.accelerator.stiffness import condensed_stiffness

    x = np.zeros((1, 3))
    net = network_from_contacts(np.array([R]), x, np.zeros((0, 2)), np.zeros(0), [0, 0],
                                [[R - D0, 0, 0], [-(R - D0), 0, 0]], [D0, D0], KN, 0.8 * KN)
    slide = np.array([[0, 1.0, 0], [0, 0, 0]])
    assert abs(condensed_stiffness(net, slide, rotations=True)) < 1e-3 * KN
    assert abs(condensed_stiffness(net, slide)) < 1e-6 * KN
    push = np.array([[-1.0, 0, 0], [0, 0, 0]])
    assert condensed_stiffness(net, push, rotations=True) == pytest.approx(KN / 2, rel=1e-3)


def test_the_wall_condensation_of_a_chain_is_its_springs_in_series():
    """wall | 0 | 1 | 2 | wall, each wall moved towards its ball: four springs in series,
    so S = kn/4 [[1, 1], [1, 1]] on the two wall contacts (the squeeze is r1 + r2), to
    the regularisation of the floppy transverse modes; with the tangential springs and
    spins in the balls' block the same (the motion is normal)."""
    from orchestrator.accelerator.stiffness import WallCondensation

    net, _ = chain(0.0)
    walls = np.flatnonzero(net.is_wall)
    for rotations in (False, True):
        condensation = WallCondensation(net, walls, rotations=rotations)
        S = np.column_stack([condensation(e) for e in np.eye(2)])
        np.testing.assert_allclose(S, KN / 4 * np.ones((2, 2)), rtol=1e-6)


@pytest.mark.parametrize("rotations", [False, True])
def test_the_pattern_holds_the_network_stiffness_assembled_from_its_operators(rotations):
    """On the elbow's bed: the pattern's matrix of the springs equals Bₙᵀ Kₙ Bₙ (+ Bₜᵀ Kₜ Bₜ)
    assembled by scipy from the network's operators; its columns are sorted in each row,
    and its diagonal entries lie on the diagonal."""
    net, _ = elbow_bed()
    rng = np.random.default_rng(3)
    kn, kt = rng.uniform(0.5, 2.0, net.m) * KN, rng.uniform(0.5, 2.0, net.m) * KN
    pattern = Pattern(net, rotations)
    h = pattern.matrix(pattern.values(kn, kt if rotations else None))
    bn = net.normal_operator(rotations)
    expected = bn.T @ sp.diags(kn) @ bn
    if rotations:
        bt = net.tangential_operator()
        expected = expected + bt.T @ sp.diags(np.repeat(kt, 3)) @ bt
    assert abs(h - expected).max() <= 1e-12 * abs(expected).max()
    assert all(np.all(np.diff(pattern.indices[a:b]) > 0) for a, b in zip(pattern.indptr[:-1], pattern.indptr[1:]))
    np.testing.assert_array_equal(pattern.rows[pattern.diagonal], np.arange(pattern.size))
    np.testing.assert_array_equal(pattern.indices[pattern.diagonal], np.arange(pattern.size))
