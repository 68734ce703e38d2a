"""The interface accelerations (orchestrator.quasi_newton) on fixed points whose answer is
known. No solver is involved."""
from __future__ import annotations

import numpy as np
import pytest

from orchestrator.quasi_newton import InterfaceAitken, InterfaceQuasiNewton


def test_iqn_ils_solves_a_linear_fixed_point_that_plain_iteration_diverges_on():
    """x = A x + b in 6 dimensions with A's spectral radius 1.8 (the plain iteration
    grows): IQN-ILS is exact after at most n + 1 = 7 map evaluations for a linear map;
    its residual is then below 1e-9 of the start's."""
    rng = np.random.default_rng(4)
    q, _ = np.linalg.qr(rng.standard_normal((6, 6)))
    a = q @ np.diag([1.8, -1.5, 0.9, 0.5, -0.3, 0.1]) @ q.T
    b = rng.standard_normal(6)
    exact = np.linalg.solve(np.eye(6) - a, b)
    x, iqn = np.zeros(6), InterfaceQuasiNewton()
    first = np.linalg.norm(a @ x + b - x)
    for _ in range(7):
        x = iqn.next_input(x, a @ x + b)
    assert np.linalg.norm(a @ x + b - x) < 1e-9 * first
    np.testing.assert_allclose(x, exact, rtol=1e-8, atol=1e-10)


def test_aitken_is_exact_on_a_uniform_contraction_and_beats_the_plain_iteration_on_two():
    """x = a x + b: where every mode contracts by 0.85 (a tangent uniformly too stiff) the
    third input is the answer; with modes at 0.9 and 0.6 ten Aitken steps leave less than
    a thousandth of the plain iteration's residual."""
    rng = np.random.default_rng(5)
    b = rng.standard_normal(5)
    for diag, steps, bound in (([0.85] * 5, 2, 1e-12), ([0.9, 0.9, 0.6, 0.6, 0.6], 10, None)):
        q, _ = np.linalg.qr(rng.standard_normal((5, 5)))
        a = q @ np.diag(diag) @ q.T
        x, plain, aitken = np.zeros(5), np.zeros(5), InterfaceAitken()
        for _ in range(steps):
            x = aitken.next_input(x, a @ x + b)
            plain = a @ plain + b
        residual, reference = (np.linalg.norm(a @ v + b - v) for v in (x, plain))
        assert residual < (bound * np.linalg.norm(b) if bound else 1e-3 * reference), (residual, reference)


def test_aitken_restarts_where_its_secant_overshot():
    """A residual that grew more than RESTART_GROWTH times the last one's gives the plain
    step (ω = 1): the secant of the last step no longer describes the map."""
    aitken = InterfaceAitken()
    x = np.zeros(3)
    x = aitken.next_input(x, x + np.array([1.0, 0, 0]))
    x = aitken.next_input(x, x + np.array([0.5, 0, 0]))
    assert aitken.omega == pytest.approx(2.0)          # exact for the contraction 0.5
    big = np.array([0.0, 3.0, 0.0])
    assert np.array_equal(aitken.next_input(x, x + big), x + big) and aitken.omega == 1.0
