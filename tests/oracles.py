"""Test oracles in pure numpy, independent of LIGGGHTS. Used only to check it."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def sphere_pairs(x: np.ndarray, r: np.ndarray, ids: np.ndarray) -> dict[tuple[int, int], float]:
    """Touching sphere pairs {(id_a, id_b) with id_a < id_b: overlap} by cKDTree."""
    tree = cKDTree(x)
    out = {}
    for a, b in tree.query_pairs(2 * r.max()):
        overlap = r[a] + r[b] - np.linalg.norm(x[a] - x[b])
        if overlap > 0:
            key = (min(ids[a], ids[b]), max(ids[a], ids[b]))
            out[int(key[0]), int(key[1])] = overlap
    return out


def point_triangle_distance(p: np.ndarray, tri: np.ndarray) -> np.ndarray:
    """Distance from point ``p`` (3,) to each triangle ``tri`` (m, 3, 3), exact (Ericson's regions)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = np.einsum("ij,ij->i", ab, ap), np.einsum("ij,ij->i", ac, ap)
    bp, cp = p - b, p - c
    d3, d4 = np.einsum("ij,ij->i", ab, bp), np.einsum("ij,ij->i", ac, bp)
    d5, d6 = np.einsum("ij,ij->i", ab, cp), np.einsum("ij,ij->i", ac, cp)
    va, vb, vc = d3 * d6 - d5 * d4, d5 * d2 - d1 * d6, d1 * d4 - d3 * d2
    denom = va + vb + vc
    with np.errstate(divide="ignore", invalid="ignore"):
        v, w = vb / denom, vc / denom
        q = a + ab * v[:, None] + ac * w[:, None]
        t_ab = d1 / (d1 - d3)
        t_ac = d2 / (d2 - d6)
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
    cases = [
        ((d1 <= 0) & (d2 <= 0), a),
        ((d3 >= 0) & (d4 <= d3), b),
        ((d6 >= 0) & (d5 <= d6), c),
        ((vc <= 0) & (d1 >= 0) & (d3 <= 0), a + ab * t_ab[:, None]),
        ((vb <= 0) & (d2 >= 0) & (d6 <= 0), a + ac * t_ac[:, None]),
        ((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), b + (c - b) * t_bc[:, None]),
    ]
    done = np.zeros(len(tri), bool)
    for mask, point in cases:
        m = mask & ~done
        q[m] = point[m]
        done |= m
    return np.linalg.norm(p - q, axis=1)
