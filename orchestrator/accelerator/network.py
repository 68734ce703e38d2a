"""The linearised contact network: the matrices of the paper's eqs. 2.3–2.15.

Units: SI (m, N, N/m, rad). Particles are numbered 0 … n−1 in LIGGGHTS id order.
The unknowns are ΔU = [Δu] (3n, eq. 3.2) or ΔU = [Δu, Δθ] (6n, eq. 3.1), where Δu
are centre displacements and Δθ small rotation vectors, each stored particle-major
(Δu of particle i at 3i … 3i+2).

Every contact c joins a first body ``a`` (a particle) and a second body ``b`` (a
particle, or a wall when ``b = -1``) with the unit normal n from a to b. Then

* overlap increment (eq. 2.7):        Δα = nᵀ(Δu_a − Δu_b),   grows as they approach;
* tangential relative displacement of b's contact point seen from a's (eq. 2.8):
                                        Δγ = P(Δu_b − Δu_a) + n × (R_a Δθ_a + R_b Δθ_b),
  with P = I − n nᵀ, R the lever arm R − α/2 (LIGGGHTS') and R_b = 0 for a wall.

A wall has no unknowns. It carries a prescribed displacement Δw (the FEM-given wall
motion of a coupling increment): Δα gains −nᵀΔw and Δγ gains PΔw. This is how the
paper's boundary constraint K A_Bᵀ ΔU = ΔF_B enters: the wall contact forces follow
from the wall motion, so they are not unknowns of their own.

A normal spring pushes a away from b with kn·max(α, 0); a tangential spring pulls a
along with b with kt·Δγ (and b back), with torques R_a n × f and R_b n × f.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

UNDEFINED_NORMAL = 1e-9   # a branch shorter than this fraction of R has no normal
ARM_SHARE = 0.5           # LIGGGHTS' lever arm: R − α/2 (measured: a ball twisted between two walls)


@dataclass
class Network:
    """Contacts of one state. Arrays are (m,) or (m, 3); see the module docstring."""
    radius: np.ndarray                 # (n,) particle radii
    a: np.ndarray                      # (m,) first particle of each contact
    b: np.ndarray                      # (m,) second particle, −1 for a wall
    normal: np.ndarray                 # (m, 3) unit normal a → b
    overlap: np.ndarray                # (m,) α (m), negative for a gap
    kn: np.ndarray                     # (m,) normal stiffness (N/m)
    kt: np.ndarray                     # (m,) tangential stiffness (N/m)
    wall_motion: np.ndarray | None = None       # (m, 3) Δw of wall contacts, 0 elsewhere
    tangential_force: np.ndarray | None = None  # (m, 3) present tangential force on a (N)
    friction: np.ndarray | None = None          # (m,) Coulomb coefficient μ
    undefined: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    branch: np.ndarray | None = None            # (m, 3) x_b − x_a for pairs (m), for the exact geometry
    rows: np.ndarray | None = None              # (m,) each contact's row in the lists it was built from

    @property
    def n(self) -> int:
        return len(self.radius)

    @property
    def m(self) -> int:
        return len(self.a)

    @property
    def is_wall(self) -> np.ndarray:
        return self.b < 0

    def dofs(self, rotations: bool) -> int:
        return 6 * self.n if rotations else 3 * self.n

    def shifted_overlap(self) -> np.ndarray:
        """α − nᵀΔw: the overlaps once the walls have moved."""
        if self.wall_motion is None:
            return self.overlap
        return self.overlap - np.einsum("ij,ij->i", self.normal, self.wall_motion)

    def wall_slip(self) -> np.ndarray:
        """PΔw (m, 3): the tangential displacement the wall motion imposes."""
        if self.wall_motion is None:
            return np.zeros((self.m, 3))
        w = self.wall_motion
        return w - self.normal * np.einsum("ij,ij->i", self.normal, w)[:, None]

    def arms(self) -> tuple[np.ndarray, np.ndarray]:
        """Lever arms (m,) from each centre to the contact point, R − α/2 as in LIGGGHTS."""
        rb = np.where(self.b >= 0, self.radius[np.maximum(self.b, 0)], 0.0)
        share = ARM_SHARE * np.maximum(self.overlap, 0.0)
        return self.radius[self.a] - share, np.where(self.b >= 0, rb - share, 0.0)

    def normal_operator(self, rotations: bool = False) -> sp.csr_matrix:
        """B_n (m × dofs): Δα = B_n ΔU (the normal rows of the paper's Aᵀ, eq. 2.12).
        Built as CSR directly, a row per contact: n on its first ball's dofs and −n on its
        second's, the lower-numbered ball first."""
        pair = ~self.is_wall
        first, second = np.where(pair, np.minimum(self.a, self.b), self.a), np.maximum(self.a, self.b)
        sign = np.where(pair & (self.b < self.a), -1.0, 1.0)[:, None]      # the second ball first: −n
        k = np.arange(3)
        cols = np.concatenate([3 * first[:, None] + k, 3 * second[:, None] + k], axis=1)       # (m, 6)
        data = np.concatenate([sign * self.normal, -sign * self.normal], axis=1)
        keep = np.concatenate([np.ones((self.m, 3), bool), np.repeat(pair[:, None], 3, axis=1)], axis=1)
        indptr = np.r_[0, np.cumsum(np.where(pair, 6, 3))]
        return sp.csr_matrix((data[keep], cols[keep], indptr), shape=(self.m, self.dofs(rotations)))

    def normal_load(self, f: np.ndarray, rotations: bool = False, normal: np.ndarray | None = None) -> np.ndarray:
        """B_nᵀ f (dofs,): each contact's normal value f (m,) along n on its first ball and
        against it on its second (for the stored normals or for ``normal`` (m, 3))."""
        v = (self.normal if normal is None else normal) * f[:, None]
        nodes, pair = self.dofs(rotations) // 3, self.b >= 0
        return np.stack([np.bincount(self.a, v[:, k], minlength=nodes)
                         - np.bincount(self.b[pair], v[pair, k], minlength=nodes) for k in range(3)], axis=1).ravel()

    def tangential_operator(self) -> sp.csr_matrix:
        """B_t (3m × 6n): Δγ = B_t ΔU (the tangential rows of the paper's Aᵀ, eq. 2.12)."""
        m, n = self.m, self.n
        nrm = self.normal
        proj = np.eye(3)[None] - nrm[:, :, None] * nrm[:, None, :]
        cross = skew(nrm)
        row = 3 * np.arange(m)[:, None, None] + np.arange(3)[None, :, None]
        rows, cols, data = [], [], []

        def put(body, block, offset):
            keep = body >= 0
            shape = (int(keep.sum()), 3, 3)
            c = offset + 3 * body[keep][:, None, None] + np.arange(3)[None, None, :]
            rows.append(np.broadcast_to(row[keep], shape).ravel())
            cols.append(np.broadcast_to(c, shape).ravel())
            data.append(block[keep].ravel())

        put(self.a, -proj, 0)
        put(self.b, proj, 0)
        arm_a, arm_b = self.arms()
        put(self.a, arm_a[:, None, None] * cross, 3 * n)
        put(self.b, arm_b[:, None, None] * cross, 3 * n)
        return sp.csr_matrix((np.concatenate(data), (np.concatenate(rows), np.concatenate(cols))),
                             shape=(3 * m, 6 * n))


def skew(v: np.ndarray) -> np.ndarray:
    """[v]× for each row of v (k, 3) → (k, 3, 3), so that [v]× w = v × w."""
    z = np.zeros(len(v))
    return np.stack([np.stack([z, -v[:, 2], v[:, 1]], -1),
                     np.stack([v[:, 2], z, -v[:, 0]], -1),
                     np.stack([-v[:, 1], v[:, 0], z], -1)], 1)


def network_from_contacts(radius: np.ndarray, x: np.ndarray, pair_ab: np.ndarray, pair_overlap: np.ndarray,
                          wall_particle: np.ndarray, wall_point: np.ndarray, wall_overlap: np.ndarray,
                          kn: float, kt: float, friction: float = 0.0, wall_friction=0.0,
                          pair_tangential: np.ndarray | None = None,
                          wall_tangential: np.ndarray | None = None, wall_stiffness=1.0) -> Network:
    """A :class:`Network` from contact lists (indices 0 … n−1, positions x (n, 3)).
    ``wall_friction`` and ``wall_stiffness`` (the factor on kn and kt) are one value or
    one per wall contact.

    Pair normals are the centre-to-centre directions (eq. 2.5), wall normals point from
    the centre to the wall contact point (eq. 2.6). A contact whose branch is shorter
    than ``UNDEFINED_NORMAL``·R has no normal: it is left out and its particles are
    listed in ``Network.undefined``, to be held fixed by the solver (``Network.rows``:
    the rows kept, pairs first, then walls).
    """
    pair_ab = np.asarray(pair_ab, dtype=np.int64).reshape(-1, 2)
    wall_particle = np.asarray(wall_particle, dtype=np.int64)
    branch = np.concatenate([x[pair_ab[:, 1]] - x[pair_ab[:, 0]],
                             np.asarray(wall_point).reshape(-1, 3) - x[wall_particle]])
    a = np.concatenate([pair_ab[:, 0], wall_particle])
    b = np.concatenate([pair_ab[:, 1], np.full(len(wall_particle), -1)])
    length = np.linalg.norm(branch, axis=1)
    ok = length > UNDEFINED_NORMAL * radius[a]
    undefined = np.unique(np.concatenate([a[~ok], b[~ok][b[~ok] >= 0]]))
    m = len(a)
    tangential = np.concatenate([np.zeros((len(pair_ab), 3)) if pair_tangential is None else pair_tangential,
                                 np.zeros((len(wall_particle), 3)) if wall_tangential is None else wall_tangential])
    walls = len(wall_particle)
    mu = np.concatenate([np.full(len(pair_ab), friction), np.broadcast_to(wall_friction, walls)])
    scale = np.concatenate([np.ones(len(pair_ab)), np.broadcast_to(wall_stiffness, walls)])
    normal = branch[ok] / length[ok, None]
    return Network(radius=np.asarray(radius, dtype=float), a=a[ok], b=b[ok], normal=normal,
                   overlap=np.concatenate([pair_overlap, wall_overlap])[ok],
                   kn=(float(kn) * scale)[ok], kt=(float(kt) * scale)[ok],
                   tangential_force=tangential[ok], friction=mu[ok], undefined=undefined, branch=branch[ok],
                   rows=np.flatnonzero(ok))
