"""FEM adapter: the dolfinx tube (:mod:`fem.tube`) as the orchestrator sees it, in SI.

A few verbs, as :mod:`adapters.dem` has for LIGGGHTS: build the tube from the case,
read its inner wall (:class:`WallShape`), write the filler's wall and plug loads,
advance the punch, read reactions, energies and shape measures, write fields and
checkpoints. The FEM works in mm, N and MPa; this module is where m, Pa and J become
mm, MPa and N·mm and back, and nowhere else.

The wall STL LIGGGHTS reads is :class:`fem.wall.InnerWall`'s triangles in their own
order, so LIGGGHTS' triangle id of a wall contact is the FEM triangle, and each force
goes to that triangle's FEM nodes (:meth:`fem.wall.InnerWall.to_nodes`) with the
barycentric weights of its contact point: Σ F and Σ X × F are kept.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from dolfinx import io
from mpi4py import MPI
from scipy.spatial import cKDTree

from adapters.dem import WallContacts
from fem.die import Die
from fem.material import Steel, choose_model
from fem.sections import Sections
from fem.tube import Increment, Tube, TubeSetup
from meshes.blank import Blank
from meshes.tube import Centreline, TriMesh

MM = 1e-3                # m per mm
PA_PER_MPA = 1e6
PER_MM3 = MM ** 3        # (N/m³) → (N/mm³)
JOULE_PER_NMM = 1e-3


def barycentric(points: np.ndarray, corners: np.ndarray) -> np.ndarray:
    """Barycentric weights (k, 3) of points (k, 3) projected onto the planes of their
    triangles, corners (k, 3, 3)."""
    a, b, c = corners[:, 0], corners[:, 1], corners[:, 2]
    e1, e2, d = b - a, c - a, points - a
    g11, g12, g22 = (np.einsum("ij,ij->i", p, q) for p, q in ((e1, e1), (e1, e2), (e2, e2)))
    r1, r2 = np.einsum("ij,ij->i", d, e1), np.einsum("ij,ij->i", d, e2)
    det = g11 * g22 - g12 ** 2
    w1 = (g22 * r1 - g12 * r2) / det
    w2 = (g11 * r2 - g12 * r1) / det
    return np.stack([1 - w1 - w2, w1, w2], axis=1)


def wall_loads(walls: WallContacts, mesh_index: int, points_mm: np.ndarray, triangles: np.ndarray,
               force: np.ndarray | None = None):
    """The contacts on wall ``mesh_index`` as (triangle (k,), barycentric (k, 3), force
    on the wall (k, 3) N), the contact points located in the deformed FEM triangles;
    ``force``: which of the contacts' forces on their particles (default ``walls.force``)."""
    on = walls.mesh == mesh_index
    tri = walls.triangle[on]
    if len(tri) and (tri.min() < 0 or tri.max() >= len(triangles)):
        raise ValueError(f"wall contact on triangle {tri.max()} of a wall of {len(triangles)} triangles")
    corners = points_mm[triangles[tri]]
    return tri, barycentric(walls.point[on] / MM, corners), -(walls.force if force is None else force)[on]


def carry(x: np.ndarray, before: tuple, after: tuple) -> np.ndarray:
    """Points x (k, 3) carried with the tube's sections from frames ``before`` to
    ``after`` (each (centres (s, 3), frames (s, 3, 3)) of :meth:`WallShape.frames`): each
    point's coordinates in the two rings around it, moved with those rings and blended
    by its axial position between them; beyond the end rings, with the end ring. Exact
    for a rigid motion of the whole tube."""
    ca, Ra = before
    cb, Rb = after
    s = len(ca)
    k = cKDTree(ca).query(x)[1]
    dk = np.einsum("kd,kd->k", x - ca[k], Ra[k][:, :, 0])
    j = np.clip(np.where(dk >= 0, k + 1, k - 1), 0, s - 1)
    dj = np.einsum("kd,kd->k", x - ca[j], Ra[j][:, :, 0])
    between = (j != k) & (np.sign(dj) != np.sign(dk))
    wk = np.where(between, np.abs(dj) / np.maximum(np.abs(dj) + np.abs(dk), 1e-300), 1.0)

    def carried(i):
        local = np.einsum("kdc,kd->kc", Ra[i], x - ca[i])
        return cb[i] + np.einsum("kdc,kc->kd", Rb[i], local)
    return wk[:, None] * carried(k) + (1 - wk)[:, None] * carried(j)


@dataclass(frozen=True)
class WallShape:
    """The FEM inner wall in one configuration (its nodes kept in the FEM's mm)."""
    points: np.ndarray          # (n, 3) mm, the whole wall's nodes
    triangles: np.ndarray       # (m, 3) the FEM's triangles, in LIGGGHTS' order
    sections: Sections

    def towards(self, other: "WallShape", fraction: float) -> "WallShape":
        """The wall ``fraction`` of the way to ``other``, node by node."""
        return WallShape(self.points + (other.points - self.points) * fraction, self.triangles, self.sections)

    def mesh(self) -> TriMesh:
        """The wall as the DEM's mesh (m), triangles in FEM order, normals into the bore."""
        return TriMesh(self.points * MM, self.triangles)

    def frames(self) -> tuple[np.ndarray, np.ndarray]:
        """Section centres (s, 3) m and frames (s, 3, 3) (see :class:`fem.sections.Sections`)."""
        c, R = self.sections.frames(self.points)
        return c * MM, R


def tube_setup(case) -> TubeSetup:
    """The FEM tube of a coupled case (:mod:`orchestrator.case`): the blank and the steel;
    for the elbow also the die along its centreline, the filler stiffness predictor and
    the leading plug, with large rotations."""
    f, tube = case.fem, case.tube
    stations = case.fem_stations
    blank = Blank(tube.outer_diameter / 2 / MM, tube.wall_thickness / MM, tube.straight_length / MM,
                  around=f.around, through=f.through, along=case.fem_along, half=case.half,
                  bounds=None if stations is None else tuple(stations / MM))
    steel = Steel(young=f.young_modulus / PA_PER_MPA, poisson=f.poisson_ratio,
                  yield_stress=None if f.yield_stress is None else f.yield_stress / PA_PER_MPA,
                  strength=f.swift_strength / PA_PER_MPA, exponent=f.swift_exponent)
    if case.scene != "elbow":
        return TubeSetup(blank, steel, choose_model(steel, large_rotations=False), element=f.element)
    die = case.die
    line = Centreline(tube.straight_length / MM, tube.bend_radius / MM, tube.bend_angle, die.exit_length / MM)
    return TubeSetup(blank, steel, choose_model(steel, large_rotations=True),
                     die=Die(line, radius=(tube.outer_diameter / 2 + die.clearance) / MM,
                             friction=die.friction, penalty=die.penalty * PER_MM3),
                     foundation=f.filler_stiffness * PER_MM3, filler_tangent=case.coupling.scheme == "strong",
                     front_plug=die.leading_plug / MM, element=f.element)


class Fem:
    """The tube of a coupled case. Forces in N (the FEM's own unit), lengths in m,
    energies in J; values named ``*_mm`` are in mm, as the run's history has them."""

    def __init__(self, case, comm: MPI.Comm = MPI.COMM_WORLD):
        self.comm = comm
        self.tube = Tube(tube_setup(case), comm)
        self.sections = Sections(self.tube.wall.points(), half=case.half)
        self.xdmf = None
        self.barycentric = np.zeros((0, 3))      # where the wall loads last set sit in their triangles
        self.path = []                           # the last advance's sub-steps (fem.tube.Substep)

    @property
    def setup(self) -> TubeSetup:
        return self.tube.setup

    @property
    def modelled(self) -> dict:
        """What the tube model includes, for the run's summary."""
        return self.tube.modelled

    @property
    def dofs(self) -> int:
        return self.tube.solid.V.dofmap.index_map.size_global * 3

    @property
    def thickness_mm(self) -> float:
        return self.setup.blank.thickness

    @property
    def stroke(self) -> float:
        """The punch stroke the tube has reached (m)."""
        return self.tube.stroke * MM

    def axis(self, s: np.ndarray) -> np.ndarray:
        """Points (k, 3) m of the die's centreline at arc lengths ``s`` (k,) m."""
        return self.setup.die.centreline.at(s / MM) * MM

    # --- the wall --------------------------------------------------------------------

    def wall(self) -> WallShape:
        """The inner wall now."""
        return WallShape(self.tube.wall.points(self.tube.solid.u), self.tube.wall.triangles, self.sections)

    def set_wall_loads(self, walls: WallContacts, mesh_index: int, friction: WallContacts | None = None) -> np.ndarray:
        """The contacts on wall ``mesh_index`` onto the FEM wall's nodes: the dead loads of
        the next :meth:`advance`; with ``friction``, the normal forces of ``walls`` and the
        tangential ones of the contacts ``friction`` (another DEM state's). Returns the
        forces on the wall (k, 3) N."""
        wall = self.tube.wall
        points = wall.points(self.tube.solid.u)
        if friction is None:
            tri, bary, force = wall_loads(walls, mesh_index, points, wall.triangles)
        else:
            tri, bary, normal = wall_loads(walls, mesh_index, points, wall.triangles, walls.force_normal)
            tri_t, bary_t, tangential = wall_loads(friction, mesh_index, points, wall.triangles,
                                                   friction.force_tangential)
            tri, bary, force = np.r_[tri, tri_t], np.r_[bary, bary_t], np.r_[normal, tangential]
        self.tube.set_wall_forces(tri, bary, force)
        self.barycentric = bary
        return force

    def set_filler_tangent(self, walls: WallContacts, mesh_index: int, stiffness: np.ndarray, anchored: bool,
                           front: tuple[float, float] = (0.0, 0.0), network=None):
        """The filler's stiffness on the wall for the next :meth:`advance` (a strongly
        coupled increment): the contacts on wall ``mesh_index`` with their stiffnesses
        ``stiffness`` (len(walls),) N/m, and on the front face the filler column's
        stiffness (N/m) and force (N) along the tube, ``front``; compression only,
        ``anchored`` at the present wall (fem.tube.Tube.set_filler_tangent). ``network``:
        (normal (len(walls), 3), condensed), the contacts' unit normals and the filler's
        stiffness condensed on their motions along them (r (len(walls),) m → N), for the
        whole network's stiffness (fem.tube.FillerNetwork) in place of the local one."""
        on = walls.mesh == mesh_index
        coupled = None
        if network is not None:
            normal, condensed = network
            wall = self.tube.wall
            tri, bary, _ = wall_loads(walls, mesh_index, wall.points(self.tube.solid.u), wall.triangles)
            whole = np.zeros(len(walls))

            def on_wall(r_mm: np.ndarray) -> np.ndarray:
                whole[on] = r_mm * MM
                return condensed(whole)[on]
            coupled = (bary, normal[on], on_wall)
        self.tube.set_filler_tangent(walls.triangle[on], stiffness[on] * MM,
                                     np.linalg.norm(walls.force_normal[on], axis=1), anchored,
                                     front=(front[0] * MM, front[1]), network=coupled)

    def snapshot(self) -> dict[str, np.ndarray]:
        """The tube's state now, for :meth:`restore` (on every rank)."""
        return self.comm.bcast(self.tube.checkpoint(), root=0)

    def restore(self, snapshot: dict[str, np.ndarray]):
        """Back to ``snapshot``'s state, the loads set since it kept."""
        loads = self.tube.loads.copy()
        self.tube.restart(snapshot)
        self.tube.loads = loads

    def filler_mismatch(self) -> float:
        """The loads set against the filler forces the tube carries (its dead loads and
        stiffness predictor): the norm of the difference over the norm of the loads."""
        tube = self.tube
        return tube.nodal_norm(tube.loads - tube.filler_forces()) / max(tube.nodal_norm(tube.loads), 1e-300)

    def spring_answer(self) -> float:
        """The filler's answer to the last advance over its local springs' prediction
        (fem.tube.Tube.spring_answer, dimensionless)."""
        return self.tube.spring_answer()

    def add_plug_load(self, walls: WallContacts, mesh_index: int, centre: np.ndarray):
        """The filler's force on a rigid plug (the contacts on wall ``mesh_index``) onto
        the front face's nodes, as the plug carries it: the resultant and its moment
        about the front section's centre ``centre`` (3,) m."""
        on = walls.mesh == mesh_index
        force = -walls.force[on]
        moment = np.cross((walls.point[on] - centre) / MM, force).sum(axis=0)
        self.tube.add_front_forces(centre / MM, force.sum(axis=0), moment)

    def poison_loads(self):
        """NaN in the nodal loads (fault injection: the next advance must fail)."""
        self.tube.loads[:] = np.nan

    # --- the increment ---------------------------------------------------------------

    def advance(self, stroke: float | None = None, again: bool = False) -> Increment:
        """Push the punch to ``stroke`` (m; None: where it is) under the loads set
        (fem.tube.Tube.advance); ``again``: the last advance's increment once more, from
        the state it began in (restored) under changed loads, its sub-steps begun where
        the last advance's ended."""
        inc = self.tube.advance(self.tube.stroke if stroke is None else stroke / MM, self.path if again else None)
        self.path = inc.path
        return inc

    def finite(self) -> bool:
        return bool(np.isfinite(self.tube.solid.u.x.array).all())

    def displacement(self) -> np.ndarray:
        """A copy of the nodal displacement (FEM layout), for :meth:`filler_work`."""
        return self.tube.solid.u.x.array.copy()

    def set_displacement(self, u: np.ndarray):
        """The nodal displacement (FEM layout, as :meth:`displacement` gives it) set to
        ``u``: a wall to relax the filler against; the tube's state is not updated."""
        self.tube.solid.u.x.array[:] = u

    def dot(self, a: np.ndarray, b: np.ndarray) -> float:
        """a · b over the tube's owned dofs (mm², arrays of :meth:`displacement`'s layout)."""
        return self.tube.owned_dot(a, b)

    def loads(self) -> np.ndarray:
        """A copy of the nodal loads set for the next advance (N, FEM layout): the last
        relaxed DEM state's forces, for :meth:`filler_work`."""
        return self.tube.loads.copy()

    def filler_work(self, before: np.ndarray, loads: np.ndarray) -> float:
        """Work (J) of the filler's nodal forces on the wall since the displacement
        ``before``, the trapezoid between two relaxed DEM states: the mean of the loads
        ``loads`` set then (:meth:`loads`) and those set now. Not the loads the FEM
        carried: in a strongly coupled increment its last solve carried the previous
        iteration's."""
        tube = self.tube
        return JOULE_PER_NMM * tube.nodal_work(0.5 * (loads + tube.loads), tube.solid.u.x.array - before)

    # --- results -----------------------------------------------------------------------

    def forming_force(self) -> float:
        """Punch force on the tube along +x (N)."""
        return self.tube.forming_force()

    def die_reaction(self) -> np.ndarray:
        return self.tube.die_reaction()

    def plug_reaction(self) -> np.ndarray:
        return self.tube.plug_reaction()

    def foundation_force(self) -> np.ndarray:
        return self.tube.foundation_force()

    def max_penetration_mm(self) -> float:
        return self.tube.max_penetration()

    def energy(self) -> dict:
        """The tube's account (:meth:`fem.tube.Tube.energy`) in J."""
        return {k: JOULE_PER_NMM * v for k, v in self.tube.energy().items()}

    def shape(self) -> dict:
        """Ovality, thickness ratio, inner-arc distance, wrinkle and asymmetry of the wall
        now (:meth:`fem.sections.Sections.shape`; lengths in mm)."""
        tube = self.tube
        ratio = tube.wall_thickness_at_wall() / tube.setup.blank.thickness
        return self.sections.shape(tube.wall.points(tube.solid.u), ratio, tube.setup.die.distance_numpy,
                                   tube.setup.die.centreline.straight_length)

    def bend_angle(self) -> float:
        """Rotation of the front section from the entry axis (deg)."""
        return self.sections.bend_angle(self.tube.wall.points(self.tube.solid.u))

    def radial_displacement(self, lo: float, hi: float) -> float:
        """Mean radial displacement (m) of the nodes with lo < x < hi (reference, m)."""
        tube = self.tube
        owned = tube.solid.V.dofmap.index_map.size_local     # the nodes this rank owns
        x = tube.X[:owned] * MM
        u = tube.solid.u.x.array.reshape(-1, 3)[:owned] * MM
        r = np.hypot(x[:, 1], x[:, 2])
        nodes = (x[:, 0] > lo) & (x[:, 0] < hi)
        local = np.sum((u[nodes, 1] * x[nodes, 1] + u[nodes, 2] * x[nodes, 2]) / r[nodes])
        return self.comm.allreduce(local) / self.comm.allreduce(int(nodes.sum()))

    def nodal_wall_loads(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The wall's reference node positions (m), the filler's nodal forces the tube
        carries there (N) and each node's share of the wall area (m²). Collective."""
        wall = self.tube.wall
        f = wall.gather(self.tube.nodal_loads().reshape(-1, 3))
        return wall.points() * MM, f, wall.node_areas() * MM ** 2

    # --- output and checkpoint -----------------------------------------------------------

    def open_output(self, path: Path, append: bool):
        """The tube's fields file (XDMF), new with the mesh or appended to."""
        self.xdmf = io.XDMFFile(self.comm, path, "a" if append else "w")
        if not append:
            self.xdmf.write_mesh(self.tube.mesh)

    def write_output(self, t: float):
        self.tube.write_fields(self.xdmf, t)

    def close_output(self):
        if self.xdmf is not None:
            self.xdmf.close()
            self.xdmf = None

    def checkpoint(self) -> dict[str, np.ndarray]:
        """The tube's state (:meth:`fem.tube.Tube.checkpoint`). Collective; rank 0's."""
        return self.tube.checkpoint()

    def restart(self, arrays: dict[str, np.ndarray]):
        self.tube.restart(arrays)
