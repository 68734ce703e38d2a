"""Initial ball positions: random sequential addition in a cylinder (m).

Deterministic for a seed, so serial and MPI runs start from the same packing.
"""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def random_cylinder_packing(count: int, radius: float, bore: float, x_lo: float, x_hi: float,
                            seed: int, half: bool = False, max_batches: int = 2000) -> np.ndarray:
    """``count`` non-overlapping centres of balls of ``radius`` inside the cylinder
    {x_lo + r <= x <= x_hi - r, |(y, z)| <= bore - r}, with ``half`` only its part
    z >= r (behind the symmetry plane z = 0); raises ValueError if they do not fit."""
    rng = np.random.default_rng(seed)
    accepted = np.zeros((0, 3))
    batch = max(64, count)
    for _ in range(max_batches):
        x = rng.uniform(x_lo + radius, x_hi - radius, batch)
        rho = (bore - radius) * np.sqrt(rng.uniform(0, 1, batch))
        phi = rng.uniform(0, np.pi if half else 2 * np.pi, batch)
        cand = np.stack([x, rho * np.cos(phi), rho * np.sin(phi)], axis=1)
        if half:
            cand = cand[cand[:, 2] >= radius]
        if len(accepted):
            d, _ = cKDTree(accepted).query(cand, k=1)
            cand = cand[d >= 2 * radius]
        keep = []
        tree = cKDTree(cand)
        taken = np.zeros(len(cand), bool)
        for k in range(len(cand)):
            if len(keep) + len(accepted) == count:
                break
            near = tree.query_ball_point(cand[k], 2 * radius)
            if not any(taken[j] for j in near if j != k):
                taken[k] = True
                keep.append(k)
        accepted = np.concatenate([accepted, cand[keep]])
        if len(accepted) == count:
            return accepted
    raise ValueError(f"only {len(accepted)} of {count} balls fit without overlap")
