"""The interface accelerations of a strongly coupled increment, on a fixed point x = H(x)
whose map is a chain of solvers (here: the DEM relaxed against the wall x, then the FEM
under its forces): Aitken's dynamic relaxation and IQN-ILS (Degroote, Bathe and
Vierendeels 2009), both as in preCICE.

Aitken: x_k+1 = x_k + ω_k r_k, r = H(x) − x, with ω_k = −ω_k−1 (r_k−1 · Δr)/|Δr|²,
Δr = r_k − r_k−1: the secant of the residual along the last step, exact for a map that
contracts every mode by the same factor (a tangent uniformly too stiff or too soft).

From the pairs (x_k, x̃_k = H(x_k)) of the iterations so far, the differences of the
residuals r = x̃ − x and of the outputs x̃ build a least-squares Jacobian of the inverse
residual map; the next input is x̃_k + W c with c minimising |V c + r_k|. The first step
is the plain iteration x̃_0. Vectors are a rank's part of a distributed array; ``dot``
sums a product over the ranks."""
from __future__ import annotations

from typing import Callable

import numpy as np

FILTER = 1e-10      # a difference column whose Gram pivot falls below this share of its norm² is dropped


OMEGA_LIMIT = 20.0  # Aitken: |ω| at most this (a secant across a contact change can blow up)
RESTART_GROWTH = 2.0  # Aitken: a residual this many times the last one's restarts it (the short elbow: 2.4 → 43 %)


class InterfaceAitken:
    def __init__(self, dot: Callable[[np.ndarray, np.ndarray], float] = lambda a, b: float(a @ b)):
        self.dot = dot
        self.last = None                 # the previous iteration's residual
        self.omega = 1.0

    def next_input(self, x: np.ndarray, output: np.ndarray) -> np.ndarray:
        """The input for the next iteration from this one's input ``x`` and ``output`` = H(x);
        where the residual grew more than RESTART_GROWTH times (the secant overshot, e.g.
        across a change of the filler's contacts), the plain step, ω back to 1."""
        r = output - x
        if self.last is not None and self.dot(r, r) > RESTART_GROWTH ** 2 * self.dot(self.last, self.last):
            self.omega = 1.0
        elif self.last is not None:
            dr = r - self.last
            norm = self.dot(dr, dr)
            if norm > 0:
                self.omega = float(np.clip(-self.omega * self.dot(self.last, dr) / norm, -OMEGA_LIMIT, OMEGA_LIMIT))
        self.last = r
        return x + self.omega * r


class InterfaceQuasiNewton:
    def __init__(self, dot: Callable[[np.ndarray, np.ndarray], float] = lambda a, b: float(a @ b)):
        self.dot = dot
        self.last = None                 # (r, x̃) of the previous iteration
        self.V: list[np.ndarray] = []    # residual differences, newest first
        self.W: list[np.ndarray] = []    # output differences, newest first

    def next_input(self, x: np.ndarray, output: np.ndarray) -> np.ndarray:
        """The input for the next iteration, given this iteration's input ``x`` and the
        map's output ``output`` = H(x)."""
        r = output - x
        if self.last is not None:
            self.V.insert(0, r - self.last[0])
            self.W.insert(0, output - self.last[1])
        self.last = (r, output)
        if not self.V:
            return output.copy()
        gram = np.array([[self.dot(a, b) for b in self.V] for a in self.V])
        keep = [i for i in range(len(self.V)) if gram[i, i] > 0]
        # drop near-dependent columns, newest kept first (a QR filter on the normal equations)
        chosen: list[int] = []
        for i in keep:
            trial = chosen + [i]
            g = gram[np.ix_(trial, trial)]
            if np.linalg.eigvalsh(g).min() > FILTER * gram[i, i]:
                chosen = trial
        self.V = [self.V[i] for i in chosen]
        self.W = [self.W[i] for i in chosen]
        g = gram[np.ix_(chosen, chosen)]
        rhs = -np.array([self.dot(v, r) for v in self.V])
        c = np.linalg.solve(g, rhs)
        return output + sum(ci * w for ci, w in zip(c, self.W))
