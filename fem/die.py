"""The rigid die: an analytic bore around the centreline, with penalty contact and
regularised Coulomb friction on the tube's outer wall.

Units: mm, N, MPa. The centreline is :class:`meshes.tube.Centreline` (entry straight
along +x up to x = L, torus arc of radius R about (L, R, z), exit straight); the bore
radius is ``radius``. For a point x of the deformed outer wall, d(x) is its exact
distance to the centreline and g = d − radius its penetration (> 0: inside the die
wall). The normal contact is the penalty energy ½ k ⟨g⟩₊² per unit reference area, so
its force k⟨g⟩₊ acts along −∇d and UFL derives the tangent. Friction opposes the slip
s = (I − ∇d ∇dᵀ)(u − u_start) of the increment with magnitude μ k⟨g⟩₊, regularised as
s/√(|s|² + ε²) (ε = ``slip_regularisation``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import ufl
from dolfinx import fem
from mpi4py import MPI

from meshes.tube import Centreline

QUADRATURE_DEGREE = 4   # on the outer facets (Q2 traces); the estimated degree of these terms is far higher


@dataclass(frozen=True)
class Die:
    centreline: Centreline
    radius: float                       # mm, bore radius
    friction: float = 0.05
    penalty: float = 1e6                # N/mm³, contact pressure per mm of penetration
    slip_regularisation: float = 1e-4   # mm

    def __post_init__(self):
        for name, ok, allowed in [("radius", self.radius > 0, "> 0"), ("friction", 0 <= self.friction <= 1, "in [0, 1]"),
                                  ("penalty", self.penalty > 0, "> 0"),
                                  ("slip_regularisation", self.slip_regularisation > 0, "> 0")]:
            if not ok:
                raise ValueError(f"die.{name} = {getattr(self, name)!r}: must be {allowed}")

    def distance(self, x):
        """UFL: distance of x to the centreline (entry straight, arc, exit straight)."""
        line = self.centreline
        L, R, a = line.straight_length, line.bend_radius, line.bend_angle
        entry = ufl.sqrt(x[1] ** 2 + x[2] ** 2)
        if a == 0:
            return entry
        rho = ufl.sqrt((x[0] - L) ** 2 + (R - x[1]) ** 2)
        arc = ufl.sqrt((R - rho) ** 2 + x[2] ** 2)
        p0, t = line.arc_end()
        rel = x - ufl.as_vector(p0.tolist())
        along = ufl.dot(rel, ufl.as_vector(t.tolist()))
        side = rel - along * ufl.as_vector(t.tolist())
        exit_ = ufl.sqrt(ufl.dot(side, side))
        return ufl.conditional(ufl.le(x[0], L), entry, ufl.conditional(ufl.gt(along, 0.0), exit_, arc))

    def distance_numpy(self, x: np.ndarray) -> np.ndarray:
        """The same distance for points (k, 3) (reporting, tests)."""
        line = self.centreline
        L, R, a = line.straight_length, line.bend_radius, line.bend_angle
        entry = np.hypot(x[:, 1], x[:, 2])
        if a == 0:
            return entry
        rho = np.hypot(x[:, 0] - L, R - x[:, 1])
        arc = np.hypot(R - rho, x[:, 2])
        p0, t = line.arc_end()
        rel = x - p0
        along = rel @ t
        exit_ = np.linalg.norm(rel - along[:, None] * t, axis=1)
        return np.where(x[:, 0] <= L, entry, np.where(along > 0, exit_, arc))


class DieContact:
    """The die's terms in a :class:`fem.solid.Solid`'s residual, on the facets ``tag``.

    The straight-sided hex mesh makes the outer wall a polygon: a facet's middle lies
    R(1 − cos(π/n)) inside the round tube (0.018 mm for R = 15, n = 64, far more than
    the clearances that matter). With ``round_radius`` (the tube's outer radius; the
    blank straight along x), each reference point is first projected radially onto
    the round tube, so the die meets the tube the mesh stands for."""

    def __init__(self, solid, die: Die, tag: int, round_radius: float | None = None,
                 inside_radius: float | None = None, region=None):
        """``inside_radius``: instead of the die's bore, a support from inside that keeps
        the facets at least this far from the centreline (frictionless), only where the
        UFL indicator ``region(X)`` of the reference coordinates is 1."""
        self.solid, self.die, self.tag = solid, die, tag
        X0 = X = ufl.SpatialCoordinate(solid.mesh)
        if round_radius is not None:
            scale = round_radius / ufl.sqrt(X[1] ** 2 + X[2] ** 2)
            X = ufl.as_vector([X[0], scale * X[1], scale * X[2]])
        u, v = solid.u, solid.v
        self.start = fem.Function(solid.V)           # u at the start of the increment
        x = ufl.variable(X + u)
        d = die.distance(x)
        inside = inside_radius is not None
        self.gap = inside_radius - d if inside else d - die.radius   # penetration where > 0
        pressure = die.penalty * ufl.max_value(self.gap, 0.0)
        if region is not None:
            pressure = pressure * region(X0)
        # The pushing direction reversed: the die pushes towards the centreline, the
        # support away from it.
        self.normal = -ufl.diff(d, x) if inside else ufl.diff(d, x)
        slip = u - self.start
        slip_t = slip - ufl.dot(slip, self.normal) * self.normal
        eps = die.slip_regularisation
        friction = 0.0 if inside else die.friction
        self.pressure = pressure
        self.friction_traction = -friction * pressure * slip_t / ufl.sqrt(ufl.dot(slip_t, slip_t) + eps ** 2)
        ds = self.ds = solid.ds(tag, metadata={"quadrature_degree": QUADRATURE_DEGREE})
        self.term = pressure * ufl.dot(self.normal, v) * ds
        if friction > 0:
            self.term -= ufl.dot(self.friction_traction, v) * ds
        solid.add_residual(self.term)
        self._energy = fem.form(0.5 * pressure * ufl.max_value(self.gap, 0.0) * ds)
        self._slip_work = None if friction == 0 else fem.form(-ufl.dot(self.friction_traction, slip_t) * ds)

    def begin_increment(self):
        self.start.x.array[:] = self.solid.u.x.array

    def reaction(self) -> np.ndarray:
        """Total force of the die on the tube (N), normal and friction parts summed."""
        return -self.solid.resultant(self.term)

    def normal_force(self) -> float:
        """∫ k⟨g⟩₊ dA (N): the die's total normal force magnitude."""
        local = fem.assemble_scalar(fem.form(self.pressure * self.ds))
        return self.solid.comm.allreduce(local, op=MPI.SUM)

    def penalty_energy(self) -> float:
        """½ ∫ k⟨g⟩₊² dA (N·mm): the energy stored in the penalty now."""
        return self.solid.comm.allreduce(fem.assemble_scalar(self._energy), op=MPI.SUM)

    def slip_dissipation(self) -> float:
        """∫ μ k⟨g⟩₊ |s|² / √(|s|² + ε²) dA (N·mm): the friction's work against the slip s
        since :meth:`begin_increment` (0 without friction)."""
        if self._slip_work is None:
            return 0.0
        return self.solid.comm.allreduce(fem.assemble_scalar(self._slip_work), op=MPI.SUM)

    def max_penetration(self, points: np.ndarray) -> float:
        """Largest penetration (mm) over deformed points (k, 3) of the outer wall."""
        local = float(np.max(self.die.distance_numpy(points) - self.die.radius, initial=-np.inf))
        return self.solid.comm.allreduce(local, op=MPI.MAX)
