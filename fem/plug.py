"""The leading plug: a rigid body in the front end of the tube that rides the die's
centreline, with one unknown, its station s (the arc length of its centre).

Units: mm, N. A tight die leaves a rigid plug one motion: along the centreline, its
axis on the centreline's tangent. Its pose at station s is the centreline point c(s)
and the rotation Q(s) of the entry axis onto the tangent (about the bend axis z), so a
point X of the plug (reference, plug centre X0 at station s0) is at

    x_t(X; s) = c(s) + Q(s) (X − X0).

The tube's front face is tied to the plug by the penalty energy ½ k |x − x_t|² per unit
reference area, x = X + u, and the plug's station is a further unknown of the Newton
solve (:meth:`fem.solid.Solid.newton`): its equation ∂E/∂s = 0 is the plug's balance
along the only motion the frictionless die leaves it. The die does no work along it, so
the plug puts no force on the tube along its path beyond what the loads on the front
face (the filler's, through the face) and the tube's own resistance to turning demand.
"""
from __future__ import annotations

import math

import numpy as np
import ufl
from dolfinx import fem
from petsc4py import PETSc

from meshes.tube import Centreline


def pose(line: Centreline, s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Centre c (3,), rotation Q (3, 3) and their derivatives dc/ds, dQ/ds of a rigid body
    riding ``line`` (mm) at station ``s`` (mm)."""
    L, R, a = line.straight_length, line.bend_radius, line.bend_angle
    turning = R > 0 and L <= s < L + R * a      # the derivative ahead: the plug moves forward
    phi = float(np.clip((s - L) / R, 0.0, a)) if R > 0 else 0.0
    c, sn = math.cos(phi), math.sin(phi)
    Q = np.array([[c, -sn, 0.0], [sn, c, 0.0], [0.0, 0.0, 1.0]])
    dQ = np.array([[-sn, -c, 0.0], [c, -sn, 0.0], [0.0, 0.0, 0.0]]) / R if turning else np.zeros((3, 3))
    return line.at([s])[0], Q, Q[:, 0].copy(), dQ


class LeadingPlug:
    """The plug's tie to the tube's front face (facets ``tag`` of ``solid``) and its station.

    Verbs for the Newton solve: ``value``/``set`` (the station s), ``residual`` (∂E/∂s, N),
    ``coupling`` (∂²E/∂s∂u, the vector), ``stiffness`` (∂²E/∂s² without the gap's
    curvature term, N/mm). ``reaction`` is the tie's force on the tube."""

    def __init__(self, solid, line: Centreline, station: float, tag: int, penalty: float):
        mesh = solid.mesh
        self.solid, self.line = solid, line
        self._constants = [fem.Constant(mesh, np.zeros(3)), fem.Constant(mesh, np.eye(3)),
                           fem.Constant(mesh, np.zeros(3)), fem.Constant(mesh, np.zeros((3, 3)))]
        c, Q, dc, dQ = self._constants
        X = ufl.SpatialCoordinate(mesh)
        arm = X - ufl.as_vector([station, 0.0, 0.0])
        gap = X + solid.u - (c + ufl.dot(Q, arm))
        along = dc + ufl.dot(dQ, arm)                     # ∂x_t/∂s
        ds = solid.ds(tag)
        self.term = penalty * ufl.dot(gap, solid.v) * ds
        solid.add_residual(self.term)
        self._forms = (fem.form(-penalty * ufl.dot(gap, along) * ds), fem.form(-penalty * ufl.dot(along, solid.v) * ds),
                       fem.form(penalty * ufl.dot(along, along) * ds))
        self._energy = fem.form(0.5 * penalty * ufl.dot(gap, gap) * ds)
        self.set(station)

    @property
    def value(self) -> float:
        """The station s (mm)."""
        return self.s

    def set(self, s: float):
        self.s = float(s)
        for constant, value in zip(self._constants, pose(self.line, self.s)):
            constant.value[...] = value

    def residual(self) -> float:
        return self.solid.scalar(self._forms[0])

    def stiffness(self) -> float:
        return self.solid.scalar(self._forms[2])

    def coupling(self, bcs) -> PETSc.Vec:
        """∂²E/∂s∂u assembled, zero on the Dirichlet rows ``bcs``."""
        return self.solid.column(self._forms[1], bcs)

    def tie_energy(self) -> float:
        """½ ∫ k |x − x_t|² dA (N·mm): the energy stored in the tie now."""
        return self.solid.scalar(self._energy)

    def reaction(self) -> np.ndarray:
        """Force (3,) N of the plug on the tube through the front face."""
        return -self.solid.resultant(self.term)
