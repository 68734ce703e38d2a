"""The tube of push-bending: the blank in the rigid die, pushed by the punch, loaded by
the particles from inside. The FEM half of the coupling.

Units: mm, N, MPa. Lifecycle: ``Tube(setup)`` → per increment ``set_wall_forces`` (or
``set_particle_forces``), ``advance(stroke)`` (the loads ramped, cutback inside),
``forming_force``/``die_reaction``, ``write_inner_wall`` and ``write_fields``. The punch
drives the rear end face along the entry axis (+x) by displacement control; its
transverse motion is held.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import ufl
from dolfinx import fem, io, la
from mpi4py import MPI
from petsc4py import PETSc
from scipy.spatial import cKDTree

from fem.die import QUADRATURE_DEGREE, Die, DieContact
from fem.material import State, Steel
from fem.plug import LeadingPlug
from fem.solid import ELEMENTS, NewtonReport, Solid
from fem.wall import InnerWall, SharedNodes, nodal_forces, plug_loads
from meshes.blank import FRONT, INNER, OUTER, REAR, SYMMETRY, Blank, build


WORK = ("punch", "punch_force", "loads", "predictor", "die_friction")   # Tube.work: N·mm, the punch force in N


@dataclass(frozen=True)
class TubeSetup:
    blank: Blank
    steel: Steel
    model: str                       # see fem.material.MODELS
    die: Die | None = None
    max_cutbacks: int = 5
    first_step: float = 1 / 16       # the first sub-step of the first stroke, fraction of its increment (see advance)
    foundation: float = 0.0          # N/mm³: filler stiffness predictor on the inner wall (0: none)
    filler_tangent: bool = False     # the predictor a field from the filler's network (Tube.set_filler_tangent)
    front_plug: float = 0.0          # mm: length of the leading plug inside the front end (0: none)
    newton_rtol: float = 1e-8
    resolve_rtol: float = 1e-4       # a re-solve's Newton rtol (see advance), of the earlier solve's reference residual
    newton_atol: float = 1e-6        # N: 100 x the residual floor of the assembly (1.1-1.2e-8 N on the push-bend blank)
    element: str = "full"            # the element's integration, fem.solid.ELEMENTS

    def __post_init__(self):
        if self.element not in ELEMENTS:
            raise ValueError(f"element = {self.element!r}: must be one of {', '.join(ELEMENTS)}")


class FillerNetwork:
    """The filler's whole wall stiffness from its contact network, as a
    non-local term of the Newton residual (fem.solid.Solid.add_operator): with r = B (u −
    û) the wall's motion (mm) along each contact's normal from its prediction û, the
    forces on the tube −Bᵀ S r, S the filler network condensed on its wall contacts
    (``condensed``: r (k,) mm → (k,) N, the whole list on every rank). B:
    :meth:`fem.wall.InnerWall.normal_rows`, each rank's rows summed over the ranks. The
    GMRES of the Newton step is preconditioned with the contacts' local springs
    ``springs`` (k,) N/mm at their points."""

    def __init__(self, comm: MPI.Comm, anchor: fem.Function):
        self.comm, self.anchor = comm, anchor
        self.rows = self.condensed = self.springs = None

    @property
    def active(self) -> bool:
        return self.condensed is not None

    def set(self, rows, condensed, springs: np.ndarray):
        self.rows, self.condensed, self.springs = rows, condensed, springs

    def tangent(self, x: np.ndarray) -> np.ndarray:
        r = self.rows @ x
        self.comm.Allreduce(MPI.IN_PLACE, r, op=MPI.SUM)
        return self.rows.T @ self.condensed(r)

    def precondition(self, P: PETSc.Mat, free: np.ndarray):
        """Bᵀ k B into P on the dofs ``free``: each contact's local spring k (N/mm) at its
        point."""
        rows = self.rows
        for c in np.flatnonzero(np.diff(rows.indptr)):
            span = slice(rows.indptr[c], rows.indptr[c + 1])
            dofs = rows.indices[span]
            b = np.where(free[dofs], rows.data[span], 0.0)
            P.setValuesLocal(dofs, dofs, self.springs[c] * np.outer(b, b), addv=PETSc.InsertMode.ADD_VALUES)

    def residual(self, u: np.ndarray) -> np.ndarray:
        return self.tangent(u - self.anchor.x.array)


@dataclass
class Increment:
    stroke: float                    # mm, punch position reached
    converged: bool
    cutbacks: int
    substeps: int
    newton_iterations: int
    time_s: float
    reports: list[NewtonReport] = field(default_factory=list)
    path: list[Substep] = field(default_factory=list)     # its converged sub-steps, for a re-solve


@dataclass
class Substep:
    """A converged sub-step of an increment: where it ended (fraction of the increment),
    its displacement (mm, Function layout), the plug's station and the Newton's reference
    residual (N)."""
    part: float
    u: np.ndarray
    station: float | None
    reference: float


class Tube:
    def __init__(self, setup: TubeSetup, comm: MPI.Comm = MPI.COMM_WORLD):
        self.setup = setup
        blank = setup.blank
        self.mesh, self.facets = build(blank, comm)
        degree, volumetric = ELEMENTS[setup.element]
        self.solid = Solid(self.mesh, self.facets, setup.steel, setup.model, quadrature_degree=degree,
                           volumetric_degree=volumetric)
        self.ds_inner = self.solid.ds(INNER, metadata={"quadrature_degree": QUADRATURE_DEGREE})
        self.punch = self.solid.fix(0, REAR)
        for c in (1, 2):
            self.solid.fix(c, REAR)
        if blank.half:
            self.solid.fix(2, SYMMETRY)
        self.contact = None if setup.die is None else \
            DieContact(self.solid, setup.die, OUTER, round_radius=blank.outer_radius)
        self.plug = self._plug_support = None
        if setup.front_plug > 0 and setup.die is not None:
            self.plug, self._plug_support = self._leading_plug(setup.die, setup.front_plug)
        self.wall = InnerWall(self.solid.V, self.facets)
        self.loads = np.zeros_like(self.solid.u.x.array)   # N, nodal: the particles' forces for the next advance
        self._predicted = fem.Function(self.solid.V)
        # Predictor: du/dstroke of the last sub-step and the plug's ds/dstroke; before the
        # first, the whole tube fed rigidly along the entry axis.
        self._rate = np.zeros_like(self.solid.u.x.array)
        self._rate.reshape(-1, 3)[:, 0] = 1.0
        self._plug_rate = 1.0
        self._substep = None                                  # mm: the last converged sub-step's stroke
        self.work = dict.fromkeys(WORK, 0.0)
        self._foundation_form = self._springs_form = self._anchor = None
        if setup.filler_tangent:
            Q0 = fem.FunctionSpace(self.mesh, ("DG", 0))
            self._stiffness, self._cap = fem.Function(Q0), fem.Function(Q0)
            self._front_stiffness, self._front_cap = fem.Constant(self.mesh, 0.0), fem.Constant(self.mesh, 0.0)
            self.ds_front = self.solid.ds(FRONT, metadata={"quadrature_degree": QUADRATURE_DEGREE})
            self._front_area = self.mesh.comm.allreduce(fem.assemble_scalar(fem.form(1.0 * self.ds_front)), op=MPI.SUM)
            self._network = FillerNetwork(self.mesh.comm, self._predicted)
            self.solid.add_operator(self._network)
            springs = self._foundation(self._stiffness, self._cap)
            self._springs_form = fem.form(springs)
            term = springs + self._foundation(self._front_stiffness, self._front_cap, self.ds_front, away=1.0)
        elif setup.foundation > 0:
            term = self._foundation(setup.foundation)
        if setup.filler_tangent or setup.foundation > 0:
            self._foundation_form = fem.form(term)
            self.solid.add_residual(term)
        self._foundation_last = np.zeros_like(self.loads)   # N, nodal: its forces at the last converged state
        self.stroke = 0.0
        self.X = x = self.solid.V.tabulate_dof_coordinates()   # reference node positions (mm)
        self._rear = fem.Function(self.solid.V)
        self._rear.x.array.reshape(-1, 3)[np.isclose(x[:, 0], blank.start), 0] = 1.0
        self._outer = fem.locate_dofs_topological(self.solid.V, 2, self.facets.find(OUTER))
        front = fem.locate_dofs_topological(self.solid.V, 2, self.facets.find(FRONT))
        self._front = SharedNodes(self.solid.V, front)
        self._radial_lines = _radial_lines(x, blank)

    @property
    def modelled(self) -> dict:
        """What this tube model includes, for the run's summary."""
        s = self.setup
        return {"fem": f"dolfinx, P2 on hex8 ({s.blank.around} around x {s.blank.through} through x "
                       f"{s.blank.along} along{_graded(s.blank)}), "
                       f"{'half model on the bend plane' if s.blank.half else 'full tube'}"
                       + ("" if s.element == "full" else f", {s.element} integration"),
                "material": s.model, "hardening": "none" if s.steel.yield_stress is None else
                f"Swift, sigma0 {s.steel.yield_stress} MPa, K {s.steel.strength} MPa, n {s.steel.exponent}",
                "die": "none" if s.die is None else
                f"rigid analytic, penalty {s.die.penalty:g} N/mm3, friction {s.die.friction}",
                "leading_plug": "none" if self.plug is None else
                f"{s.front_plug:g} mm inside the front end, rigid, riding the die's centreline (its station "
                f"solved from its balance), the front face tied to it, the wall over its length supported, "
                f"frictionless"}

    def _leading_plug(self, die: Die, length: float):
        """A rigid plug inside the front end, ``length`` mm long, riding the die's
        centreline (:class:`fem.plug.LeadingPlug`): the front face is tied to it, so the
        front section stays centred on and square to the centreline, and its station is
        solved from its own balance. Over its length the inner wall is held at least
        r_i − clearance from the centreline (the die's penalty, frictionless). Without a
        plug the free front end follows the bend by shearing its sections, which stay
        nearly square to the entry axis, instead of turning them.
        Returns the plug and its support of the wall."""
        blank = self.setup.blank
        front = blank.start + blank.length
        if front > die.centreline.straight_length + 1e-9:
            raise ValueError(f"leading plug: the blank's front (x = {front:g} mm) must start in the die's "
                             f"entry straight (x <= {die.centreline.straight_length:g} mm)")
        clearance = die.radius - blank.outer_radius

        def region(X):
            return ufl.conditional(ufl.ge(X[0], front - length), 1.0, 0.0)
        support = DieContact(self.solid, die, INNER, round_radius=blank.inner_radius,
                             inside_radius=blank.inner_radius - clearance, region=region)
        plug = self.solid.unknown = LeadingPlug(self.solid, die.centreline, front, FRONT, die.penalty)
        return plug, support

    def plug_reaction(self) -> np.ndarray:
        """Force (3,) N of the leading plug on the tube (the tie and the wall's support)."""
        if self.plug is None:
            return np.zeros(3)
        return self.plug.reaction() + self._plug_support.reaction()

    def _foundation(self, k, cap=None, ds=None, away: float = -1.0):
        """Residual of the filler stiffness predictor: a Winkler foundation of k N/mm³ on the
        inner wall, against the wall's normal displacement away from the step's predicted
        state (the last step's displacement rate extrapolated, see ``advance``; its wall
        normal), so the sections' motion through the die is not resisted, only a change
        of it. The particle forces of the last DEM state stay dead loads; this term only
        stiffens the FEM step as the filler would, and the next DEM state replaces it.
        With ``cap`` (N/mm², the dead loads' normal pressure) the foundation is compression
        only: moving away from the filler (the sign ``away`` of the normal motion: −1 on
        the inner wall, whose normal points into the filler; +1 on the front face, whose
        normal points away from it) relieves at most that pressure. ``ds``: the surface,
        default the inner wall."""
        s = self.solid
        F0 = ufl.Identity(3) + ufl.grad(self._predicted)
        n = ufl.dot(ufl.inv(F0).T, ufl.FacetNormal(self.mesh))
        n = n / ufl.sqrt(ufl.dot(n, n))
        pressure = ufl.dot(s.u - self._predicted, n) * k
        if cap is not None:
            pressure = away * ufl.min_value(away * pressure, cap)
        return ufl.dot(pressure * n, s.v) * (self.ds_inner if ds is None else ds)

    def set_filler_tangent(self, triangle: np.ndarray, stiffness: np.ndarray, force: np.ndarray, anchored: bool,
                           front: tuple[float, float] = (0.0, 0.0), network=None):
        """The foundation of ``setup.filler_tangent`` from the filler's wall contacts on the
        whole wall's triangles ``triangle`` (k,): their stiffnesses (k,) N/mm and normal
        forces (k,) N, per mm² of their facets (the stiffness k and the cap); on the front
        face the filler column's stiffness (N/mm) and force (N) along the tube, ``front``,
        per mm² of the face. ``anchored``: at the present displacement (the state the
        filler was relaxed against; the next ``advance`` ramps the anchor there from where
        it starts), else at the extrapolated motion (see ``_foundation``) and without the
        front face's term: the extrapolation moves the front end along the entry axis
        while it follows the bend, and the column's stiffness would hold it to that.
        ``network``: (barycentric (k, 3), normal (k, 3), condensed) of :class:`FillerNetwork`,
        the contacts' points and unit normals and the filler's condensed stiffness on
        them: the whole network's stiffness in place of the local springs, which then
        only precondition its Newton steps (None: the local springs, compression only).
        The network's is linear: where the wall leaves the filler, it pulls."""
        cells = len(self._stiffness.x.array)
        for f, values in ((self._stiffness, stiffness if network is None else 0 * stiffness), (self._cap, force)):
            f.x.array[:] = self.wall.per_area(triangle, values, cells)
            f.x.scatter_forward()
        self._front_stiffness.value, self._front_cap.value = (v / self._front_area if anchored else 0.0
                                                              for v in front)
        self._anchor = self.solid.u.x.array.copy() if anchored else None
        if network is None:
            self._network.set(None, None, None)
        else:
            barycentric, normal, condensed = network
            self._network.set(self.wall.normal_rows(triangle, barycentric, normal), condensed, stiffness)

    def filler_forces(self) -> np.ndarray:
        """The nodal filler forces the tube carries now (N, the loads' layout): the dead
        loads of the last advance and the foundation's forces."""
        carried = self.solid.point_forces.copy()
        if self._foundation_form is not None:
            carried += self._foundation_forces()
        return carried

    def spring_answer(self) -> float:
        """The filler's measured answer to the last advance against its local springs'
        prediction of it: (ΔL · P)/(P · P), ΔL the change (N, nodal) of the loads set from
        the dead loads the advance carried, P the inner wall's springs' forces at the
        present displacement (their predicted change). 1: the springs as stiff as the
        filler answered; nan where they predict nothing (no springs, or the network's)."""
        if self._springs_form is None:
            return math.nan
        P = self._summed(-fem.assemble_vector(self._springs_form).array)
        pp = self.owned_dot(P, P)
        return self.owned_dot(self._summed(self.loads - self.solid.point_forces), P) / pp if pp > 0 else math.nan

    def owned_dot(self, a: np.ndarray, b: np.ndarray) -> float:
        """a · b over the tube's owned dofs, all ranks (arrays of the Function layout whose
        owned entries are whole: displacements, or nodal forces :meth:`_summed`)."""
        owned = 3 * self.solid.V.dofmap.index_map.size_local
        return float(self.mesh.comm.allreduce(float(a[:owned] @ b[:owned]), op=MPI.SUM))

    def nodal_norm(self, f: np.ndarray) -> float:
        """The Euclidean norm (N) of a nodal force array over the whole tube."""
        summed = self._summed(f)
        return math.sqrt(self.owned_dot(summed, summed))

    def _foundation_forces(self) -> np.ndarray:
        """The foundation's nodal forces on the tube now (N, Function layout, ghost entries
        partial, as the loads), at the present displacement and prediction."""
        forces = -fem.assemble_vector(self._foundation_form).array
        if self.setup.filler_tangent and self._network.active:
            forces -= self._network.residual(self.solid.u.x.array)
        return forces

    def foundation_force(self) -> np.ndarray:
        """Resultant (3,) N of the foundation on the wall at the last converged state (the
        nodal forces :meth:`_account` keeps; each element's part on one rank)."""
        return self.mesh.comm.allreduce(self._foundation_last.reshape(-1, 3).sum(axis=0), op=MPI.SUM)

    # --- loads ---------------------------------------------------------------------------

    def set_particle_forces(self, points: np.ndarray, forces: np.ndarray):
        """Particle contact forces (k, 3) N at reference points (k, 3) mm: the loads the
        next ``advance`` ramps to."""
        self.loads = nodal_forces(self.solid.V, points, forces)

    def set_wall_forces(self, triangle: np.ndarray, barycentric: np.ndarray, forces: np.ndarray):
        """Forces (k, 3) N on inner-wall triangles at barycentric points: the loads the
        next ``advance`` ramps to."""
        self.loads = self.wall.to_nodes(triangle, barycentric, forces)

    def add_front_forces(self, centre: np.ndarray, force: np.ndarray, moment: np.ndarray):
        """A rigid plug's load on the front face: resultant ``force`` (3,) N and ``moment``
        (3,) N·mm about ``centre`` (3,) mm (deformed), spread over the face's nodes
        (fem.wall.plug_loads), added to the loads of the next ``advance``; under MPI
        the whole face is gathered and each rank loads the nodes it owns."""
        front = self._front
        x = front.gather(self.X[front.local] + self.solid.u.x.array.reshape(-1, 3)[front.local])
        f = plug_loads(x, centre, force, moment)
        mine = front.owned
        self.loads.reshape(-1, 3)[front.local[mine]] += f[front.index[mine]]

    def advance(self, stroke: float, path: list[Substep] | None = None) -> Increment:
        """Push the punch to ``stroke`` (mm) and bring the nodal loads from those the tube
        carries to ``loads``, both in proportion over the sub-steps (a cutback also cuts
        the change of the particles' forces; ``stroke`` may be the present one). Each
        sub-step starts from the last sub-step's displacement rate du/dstroke
        extrapolated (a tube flowing through the die moves alike from step to step). The
        first sub-step is 1.5 × the last converged one (from the last advance, as in
        ABAQUS), at most the whole increment. A sub-step that fails is undone and
        halved, up to max_cutbacks times in a row; after a success the step grows back
        (×1.5, up to the whole remainder). The tube's first stroke starts with the
        sub-step first_step: the punch force rises from 0 to its plastic plateau over a
        few hundredths of a mm, which one sub-step of a whole increment would take as a
        single elastic-plastic step and its work as a single trapezoid.

        ``path``: the sub-steps of an earlier solve of this increment from the same state
        (Increment.path), when only the loads changed since (a strongly coupled
        increment's re-solve): each sub-step goes to the same fraction, begins where this
        solve's last sub-step ended plus that solve's displacement (and plug travel) over
        the sub-step, and converges to resolve_rtol of that sub-step's reference residual;
        a cutback leaves the path. The elbow's re-solves took 16-35 Newton iterations from
        the rate extrapolation; at resolve_rtol (1e-4, about 0.1 N there) in place of
        newton_rtol they took 25-45 % fewer, the punch force and the wall within 4e-6 and
        6 nm of the tight answer (docs/model.md; the coupling asks 1 % and 0.3 µm). The
        sub-steps matter more: one in place of three moved the punch force by 1.5 %."""
        t0 = time.perf_counter()
        s = self.setup
        inc = Increment(self.stroke, False, 0, 0, 0, 0.0)
        s0, f0, f1 = self.stroke, self.solid.point_forces.copy(), self.loads.copy()
        u0 = self.solid.u.x.array.copy()
        span = abs(stroke - s0)
        step = 1.0 if span == 0 else s.first_step if self._substep is None else min(1.0, 1.5 * self._substep / span)
        done, cuts = 0.0, 0                      # fraction of the increment reached, cutbacks in a row
        path = list(path or [])
        prior = (u0, None if self.plug is None else self.plug.value)   # where the earlier solve's sub-step began
        while done < 1.0:
            part = 1.0 if done + step > 1.0 - 1e-12 else done + step
            guess = path.pop(0) if path else None
            if guess is not None:
                part = guess.part
            target = s0 + part * (stroke - s0)
            self.solid.save()
            for contact in (self.contact, self._plug_support):
                if contact is not None:
                    contact.begin_increment()
            start = self.solid.u.x.array.copy()
            if guess is None:
                self.solid.u.x.array[:] += self._rate * (target - self.stroke)
            else:
                self.solid.u.x.array[:] += guess.u - prior[0]
            if self.plug is not None:
                station = self.plug.value
                self.plug.set(station + (self._plug_rate * (target - self.stroke) if guess is None
                                         else guess.station - prior[1]))
            if guess is not None:
                prior = (guess.u, guess.station)
            self._predicted.x.array[:] = self.solid.u.x.array if self._anchor is None else \
                u0 + part * (self._anchor - u0)
            self.punch.x.array[:] = target
            self.solid.point_forces = f0 + part * (f1 - f0)
            rtol, scale = (s.newton_rtol, 0.0) if guess is None else (s.resolve_rtol, guess.reference)
            report = self.solid.newton(rtol=rtol, atol=s.newton_atol, scale=scale)
            inc.reports.append(report)
            inc.newton_iterations += report.iterations
            if report.converged:
                inc.path.append(Substep(part, self.solid.u.x.array.copy(),
                                        None if self.plug is None else self.plug.value, report.reference))
                self.solid.commit()
                self._account(target, f0 + done * (f1 - f0), start)
                if target != self.stroke:
                    self._substep = abs(target - self.stroke)
                    self._rate = (self.solid.u.x.array - start) / (target - self.stroke)
                    if self.plug is not None:
                        self._plug_rate = (self.plug.value - station) / (target - self.stroke)
                self.stroke, done = target, part
                inc.substeps += 1
                step = min(1.5 * step, 1.0 - done)
                cuts = 0
                continue
            path = []
            self.solid.restore()
            self.punch.x.array[:] = self.stroke
            self.solid.point_forces = f0 + done * (f1 - f0)
            cuts += 1
            inc.cutbacks += 1
            if cuts > s.max_cutbacks:
                break
            step *= 0.5
        inc.stroke, inc.converged = self.stroke, done == 1.0
        inc.time_s = time.perf_counter() - t0
        return inc

    def _account(self, target: float, loads_before: np.ndarray, u_before: np.ndarray):
        """Add a converged sub-step from stroke self.stroke to ``target`` to :attr:`work`:
        the punch's, the nodal loads' and the stiffness predictor's work by the trapezoid
        rule on the forces of the last and this converged state, the die friction's
        dissipation (its slip since the sub-step began). The predictor's forces at the
        sub-step's start are those of the last state's own prediction: its new prediction
        moves its anchor, not the tube, so the work of that move is in no state."""
        punch = self.forming_force()
        w = self.work
        w["punch"] += 0.5 * (w["punch_force"] + punch) * (target - self.stroke)
        w["punch_force"] = punch
        w["loads"] += 0.5 * self.nodal_work(loads_before + self.solid.point_forces, self.solid.u.x.array - u_before)
        if self._foundation_form is not None:
            forces = self._foundation_forces()
            w["predictor"] += 0.5 * self.nodal_work(self._foundation_last + forces, self.solid.u.x.array - u_before)
            self._foundation_last = forces
        if self.contact is not None:
            w["die_friction"] += self.contact.slip_dissipation()

    def nodal_work(self, f: np.ndarray, u: np.ndarray) -> float:
        """f · u (N·mm) over the tube for a nodal force array f (N, Function layout, ghost
        entries partial, as the loads) and a displacement array u (mm, ghosts current)."""
        return self.mesh.comm.allreduce(float(np.dot(f, u)), op=MPI.SUM)

    def energy(self) -> dict:
        """The tube's energy account since stroke 0 (N·mm): the work done on it (punch,
        nodal loads, stiffness predictor), what it stores (elastic energy; the penalty
        springs of the die, the plug's support and its tie) and dissipates (plastic work
        ∫σy dε̄p, die friction), and ``residual``: work in − stored − dissipated, the
        error of the FEM's increments (trapezoid work against exact state energies)."""
        w = self.work
        penalty = sum(c.penalty_energy() for c in (self.contact, self._plug_support) if c is not None)
        if self.plug is not None:
            penalty += self.plug.tie_energy()
        out = {"punch_work": w["punch"], "load_work": w["loads"], "predictor_work": w["predictor"],
               "elastic": self.solid.elastic_energy(), "penalty": penalty,
               "plastic": self.solid.plastic_work(), "die_friction": w["die_friction"]}
        out["residual"] = (out["punch_work"] + out["load_work"] + out["predictor_work"] - out["elastic"]
                           - out["penalty"] - out["plastic"] - out["die_friction"])
        return out

    # --- checkpoint ----------------------------------------------------------------------

    def _functions(self) -> dict[str, fem.Function]:
        functions = {"u": self.solid.u, "predicted": self._predicted}
        for name, contact in (("die_start", self.contact), ("support_start", self._plug_support)):
            if contact is not None:
                functions[name] = contact.start
        return functions

    def checkpoint(self) -> dict[str, np.ndarray]:
        """Everything the next ``advance`` depends on (mm, N): displacement, internal
        variables at the quadrature points, loads, the predictor's rates and last
        sub-step, the plug's station, the contacts' slip origins. Independent of how the
        mesh is partitioned (dolfinx's partition differs from process to process): nodal
        arrays (n, 3) per node beside the nodes' reference positions ``X``, quadrature
        arrays per cell in the input's cell order. Collective; the arrays are rank 0's,
        the other ranks get {}."""
        comm, owned = self.mesh.comm, self.solid.V.dofmap.index_map.size_local
        cells, nq = self.mesh.topology.index_map(3).size_local, self.solid.nq
        nodal = {k: f.x.array for k, f in self._functions().items()}
        nodal.update(rate=self._rate, point_forces=self._summed(self.solid.point_forces),
                     loads=self._summed(self.loads))
        points = {"plastic": self.solid.state.plastic, "eps_p": self.solid.state.eps_p}
        local = {"X": self.X[:owned], "cell": self.mesh.topology.original_cell_index[:cells],
                 **{k: v.reshape(-1, 3)[:owned] for k, v in nodal.items()},
                 **{k: v[:cells * nq].reshape(cells, nq, *v.shape[1:]) for k, v in points.items()}}
        every = comm.gather(local, root=0)
        if comm.rank != 0:
            return {}
        arrays = {k: np.concatenate([part[k] for part in every]) for k in local}
        order = np.argsort(arrays.pop("cell"))
        arrays.update({k: arrays[k][order] for k in points})
        arrays["scalars"] = np.array([self.stroke, np.nan if self._substep is None else self._substep,
                                      self._plug_rate, np.nan if self.plug is None else self.plug.value])
        arrays["work"] = np.array([self.work[k] for k in WORK])
        return arrays

    def restart(self, arrays: dict[str, np.ndarray]):
        """Back to the state of :meth:`checkpoint`'s ``arrays`` (every rank is given all of
        them and takes its part: its nodes matched by reference position, its cells by
        input index)."""
        distance, node = cKDTree(arrays["X"]).query(self.X)
        if len(distance) and distance.max() > 1e-9 * self.setup.blank.outer_radius:
            raise ValueError(f"checkpoint: its nodes are not this tube's ({distance.max():.3g} mm apart)")
        owned = self.solid.V.dofmap.index_map.size_local
        for k, f in self._functions().items():
            f.x.array[:] = arrays[k][node].ravel()
        self._rate = arrays["rate"][node].ravel()
        forces = {}
        for k in ("point_forces", "loads"):
            forces[k] = arrays[k][node]
            forces[k][owned:] = 0.0              # held by their owners
        self.solid.point_forces, self.loads = forces["point_forces"].ravel(), forces["loads"].ravel()
        cell = self.mesh.topology.original_cell_index
        plastic, eps_p = arrays["plastic"][cell], arrays["eps_p"][cell]
        self.solid.state = self.solid.trial = State(plastic.reshape(-1, *plastic.shape[2:]), eps_p.ravel())
        stroke, substep, self._plug_rate, station = (float(v) for v in arrays["scalars"])
        self.stroke, self._substep = stroke, None if np.isnan(substep) else substep
        self.work = dict(zip(WORK, (float(v) for v in arrays["work"])))
        if self.plug is not None:
            self.plug.set(station)
        if self._foundation_form is not None:
            self._foundation_last = self._foundation_forces()

    def _summed(self, values: np.ndarray, forward: bool = False) -> np.ndarray:
        """A nodal force array (Function layout) with its ghost contributions added to
        their owners; the ghosts then updated from them if ``forward``."""
        f = fem.Function(self.solid.V)
        f.x.array[:] = values
        f.x.scatter_reverse(la.ScatterMode.add)
        if forward:
            f.x.scatter_forward()
        return f.x.array

    # --- results -------------------------------------------------------------------------

    def forming_force(self) -> float:
        """Punch force along +x (N), by virtual work on the rear face's x dofs."""
        return self.solid.virtual_work(self._rear)

    def die_reaction(self) -> np.ndarray:
        """Force of the die on the tube (N), (3,)."""
        return np.zeros(3) if self.contact is None else self.contact.reaction()

    def max_penetration(self) -> float:
        """Largest die penetration (mm) of the outer wall's nodes."""
        if self.contact is None:
            return 0.0
        x = self.X[self._outer]
        r = self.setup.blank.outer_radius
        x[:, 1:] *= r / np.linalg.norm(x[:, 1:], axis=1, keepdims=True)
        return self.contact.max_penetration(x + self.solid.u.x.array.reshape(-1, 3)[self._outer])

    def write_inner_wall(self, path: Path):
        """The deformed inner wall as STL, normals into the bore (for LIGGGHTS)."""
        self.wall.write_stl(path, self.solid.u)

    def wall_thickness(self) -> tuple[np.ndarray, np.ndarray]:
        """Deformed wall thickness (mm) on the radial lines of the blank through its
        vertex nodes: (dof pairs (k, 2) inner–outer, thickness (k,))."""
        pairs = self._radial_lines
        x = self.X + self.solid.u.x.array.reshape(-1, 3)
        return pairs, np.linalg.norm(x[pairs[:, 1]] - x[pairs[:, 0]], axis=1)

    def wall_thickness_at_wall(self) -> np.ndarray:
        """Deformed wall thickness (mm) at each inner-wall node (the whole wall's order)."""
        pairs, thickness = self.wall_thickness()
        at = np.full(len(self.X), np.nan)
        at[pairs[:, 0]] = thickness
        return self.wall.gather(at)

    def nodal_loads(self) -> np.ndarray:
        """The particles' nodal forces the tube carries now (N, Function layout), ghost
        contributions added to their owners and the ghosts updated."""
        return self._summed(self.solid.point_forces, forward=True)

    def write_fields(self, xdmf: io.XDMFFile, t: float):
        """Displacement and wall thickness at the mesh's nodes, equivalent plastic strain
        as cell means (XDMF needs the mesh's own degree)."""
        if not hasattr(self, "_out"):
            V1 = fem.VectorFunctionSpace(self.mesh, ("Lagrange", 1))
            S1, S2 = (fem.FunctionSpace(self.mesh, ("Lagrange", k)) for k in (1, 2))
            Q0 = fem.FunctionSpace(self.mesh, ("DG", 0))
            self._out = (fem.Function(V1, name="displacement"), fem.Function(S1, name="wall_thickness"),
                         fem.Function(S2), fem.Function(Q0, name="equivalent_plastic_strain"))
        u1, t1, t2, ep = self._out
        u1.interpolate(self.solid.u)
        pairs, thickness = self.wall_thickness()
        t2.x.array[pairs[:, 0]] = thickness
        t2.x.array[pairs[:, 1]] = thickness
        t1.interpolate(t2)
        ep.x.array[:] = self.solid.equivalent_plastic_strain().mean(axis=1)[: len(ep.x.array)]
        for f in (u1, t1, ep):
            xdmf.write_function(f, t)


def _graded(blank: Blank) -> str:
    """The element lengths along of a graded blank for its summary (mm), or nothing."""
    if blank.bounds is None:
        return ""
    h = blank.element_lengths
    return f", graded {h.min():.3g}-{h.max():.3g} mm"


def _radial_lines(x: np.ndarray, blank: Blank) -> np.ndarray:
    """Dof pairs (k, 2), inner and outer node on the same radial line of the blank (same
    axial position and angle), from the reference node positions x (n, 3)."""
    r = np.hypot(x[:, 1], x[:, 2])
    key = np.round(np.c_[x[:, 0], np.arctan2(x[:, 2], x[:, 1])] * 1e6).astype(np.int64)
    inner = np.flatnonzero(np.isclose(r, blank.inner_radius))
    outer = np.flatnonzero(np.isclose(r, blank.outer_radius))
    lookup = {tuple(k): i for i, k in zip(outer, key[outer])}
    return np.array([(i, lookup[tuple(k)]) for i, k in zip(inner, key[inner]) if tuple(k) in lookup])
