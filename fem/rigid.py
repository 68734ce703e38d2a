"""A face of the solid tied to a rigid body moving in the x–y plane (the bend plane of
the half model): translation (a_x, a_y) and rotation φ about the z axis through its
reference point X0, some of the three prescribed, the others unknowns of the Newton
solve (:class:`fem.solid.Solid` ``unknown``).

Units: mm, N. A point X of the face is tied to its rigid image

    x_t(X; q) = X0 + (a_x, a_y, 0) + Q(φ) (X − X0),   Q(φ) the rotation about z,

by the penalty energy E = ½ k ∫ |X + u − x_t|² dA (k in N/mm³), as
:class:`fem.plug.LeadingPlug` ties the front face. Each free coordinate's equation is
∂E/∂q_i = 0: no external force or moment acts on the body along it (a rigid end
section whose axial motion and rotation are free). The Newton stiffness of the free
coordinates is k ∫ ∂x_t/∂q_i · ∂x_t/∂q_j dA, without the term of the gap's curvature
(relative size gap/arm, ~1e-6 here).
"""
from __future__ import annotations

import math

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

COORDINATES = ("ax", "ay", "phi")


def _rotation(phi: float) -> tuple[np.ndarray, np.ndarray]:
    c, s = math.cos(phi), math.sin(phi)
    return (np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]),
            np.array([[-s, -c, 0.0], [c, -s, 0.0], [0.0, 0.0, 0.0]]))


class RigidSection:
    """Facets ``tag`` of ``solid`` tied to a rigid body about ``centre`` (3,) mm, with
    penalty ``penalty`` N/mm³; ``free``: the coordinates (of "ax", "ay", "phi") solved
    with u, the others prescribed by :meth:`prescribe` (0 until then)."""

    def __init__(self, solid, tag: int, centre, penalty: float, free=("ax", "phi")):
        mesh = solid.mesh
        self.solid, self.free = solid, [COORDINATES.index(c) for c in free]
        self.q = np.zeros(3)
        self._c, self._Q, self._dQ = (fem.Constant(mesh, np.zeros(3)), fem.Constant(mesh, np.eye(3)),
                                      fem.Constant(mesh, np.zeros((3, 3))))
        self.centre = np.asarray(centre, dtype=float)
        X = ufl.SpatialCoordinate(mesh)
        arm = X - ufl.as_vector(self.centre)
        gap = X + solid.u - (self._c + ufl.dot(self._Q, arm))
        rates = [ufl.as_vector([1.0, 0.0, 0.0]), ufl.as_vector([0.0, 1.0, 0.0]), ufl.dot(self._dQ, arm)]
        rates = [rates[i] for i in self.free]
        ds = solid.ds(tag)
        self.term = penalty * ufl.dot(gap, solid.v) * ds
        solid.add_residual(self.term)
        self._residual = [fem.form(-penalty * ufl.dot(gap, t) * ds) for t in rates]
        self._coupling = [fem.form(-penalty * ufl.dot(t, solid.v) * ds) for t in rates]
        self._stiffness = [[fem.form(penalty * ufl.dot(t, s) * ds) for s in rates] for t in rates]
        self._pose()
        solid.unknown = self

    def _pose(self):
        Q, dQ = _rotation(self.q[2])
        self._c.value[...] = self.centre + [self.q[0], self.q[1], 0.0]
        self._Q.value[...] = Q
        self._dQ.value[...] = dQ

    def prescribe(self, coordinate: str, value: float):
        """Set a prescribed coordinate ("ax", "ay" in mm, "phi" in rad)."""
        self.q[COORDINATES.index(coordinate)] = value
        self._pose()

    @property
    def pose(self) -> np.ndarray:
        """(a_x, a_y, φ): mm, mm, rad."""
        return self.q.copy()

    # --- the unknowns' verbs for Solid.newton ------------------------------------------

    @property
    def value(self) -> np.ndarray:
        return self.q[self.free].copy()

    def set(self, values):
        self.q[self.free] = values
        self._pose()

    def residual(self) -> np.ndarray:
        return np.array([self.solid.scalar(f) for f in self._residual])

    def stiffness(self) -> np.ndarray:
        return np.array([[self.solid.scalar(f) for f in row] for row in self._stiffness])

    def coupling(self, bcs) -> list[PETSc.Vec]:
        """∂²E/∂q_i∂u assembled, one vector per free coordinate, zero on the Dirichlet rows."""
        return [self.solid.column(form, bcs) for form in self._coupling]

    def reaction(self) -> np.ndarray:
        """Force (3,) N of the rigid body on the solid through the face."""
        return -self.solid.resultant(self.term)
