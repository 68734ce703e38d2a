"""The interface quasi-Newton (orchestrator.quasi_newton) on fixed points whose answer is
known. No solver is involved."""
from __future__ import annotations

import numpy as np

from orchestrator.quasi_newton import InterfaceQuasiNewton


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
