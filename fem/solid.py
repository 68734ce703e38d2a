"""The deforming solid in dolfinx: P2 displacement on a straight-sided hex8 mesh.

Units: mm, N, MPa. Total Lagrangian: the mesh is the reference configuration and
u the displacement. At every quadrature point the stress update of
:mod:`fem.material` gives the first Piola–Kirchhoff stress P and its exact tangent
A = dP/dF; both live in quadrature spaces, so the weak forms are just

    residual  R(u; v) = ∫ P : ∇v dX − (loads) + (penalty terms, e.g. the die)
    jacobian  J(u; w, v) = ∫ (A : ∇w) : ∇v dX + (their derivatives)

Newton with backtracking on ‖R‖ solves an increment; a failed increment is undone
by :meth:`Solid.restore`. The linear solver is MUMPS (LU), rebuilt after it fails.
A few scalar unknowns besides u may join the solve (``unknown``, e.g. the station of
:class:`fem.plug.LeadingPlug`, or the free pose of :class:`fem.rigid.RigidSection`):
their equations are bordered onto the linear system and eliminated (1 + m solves with
one factorisation per iteration).
Why P2 on hex8 with one layer: it bends a thin wall correctly (P1 locks; see
../shared/notes/dolfinx-0.5-tube-facts.md).
"""
from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass, field

import basix
import numpy as np
import ufl
from dolfinx import fem
from dolfinx.fem import petsc as fpetsc
from mpi4py import MPI
from petsc4py import PETSc

from fem.material import FINITE, State, Steel, stored_energy, tangent, update

QUADRATURE_DEGREE = 4       # 3 × 3 × 3 Gauss points per hex: full integration of Q2
# Named integrations of the element (Solid's quadrature_degree, volumetric_degree): "full", all of
# the stress at 3 × 3 × 3 points; "selective", its pressure part at 2 × 2 × 2 (see Solid).
GMRES_RTOL = 1e-7           # of the preconditioned residual: an inexact Newton step (MUMPS alone is exact to ~1e-9 here)
GMRES_RESTART = 100
GMRES_MAX_ITERATIONS = 400
ELEMENTS = {"full": (QUADRATURE_DEGREE, None), "selective": (QUADRATURE_DEGREE, 2)}


def _destroy(*objects):
    """Free PETSc objects now. With petsc4py 3.18 an object Python merely drops stays
    allocated: 20 Jacobians of 47k dofs, dropped, held 1.77 GB; each replaced as a KSP's
    operator, 194 MB; destroyed, 0.3 MB."""
    for o in objects:
        o.destroy()


@dataclass
class NewtonReport:
    converged: bool
    iterations: int
    residual: float               # N, final ‖R‖ on the free dofs
    reference: float              # N, the scale the relative tolerance applies to
    halvings: int = 0             # line-search step halvings over the increment
    linear_iterations: int = 0    # GMRES iterations over the increment (with operators, Solid.add_operator)
    time_s: float = 0.0
    history: list[float] = field(default_factory=list)
    phases: dict[str, float] = field(default_factory=lambda: dict.fromkeys(PHASES, 0.0))   # s per phase


# Where a Newton's time goes: the stress update and tangent at the quadrature points, the
# assembly of the residual and the tangent matrix, the linear solve (factorisation included).
PHASES = ("material", "assembly", "linear_solve")


@contextlib.contextmanager
def _timed(phases: dict[str, float], phase: str):
    """Add the time the block takes to ``phases[phase]`` (s)."""
    start = time.perf_counter()
    try:
        yield
    finally:
        phases[phase] += time.perf_counter() - start


class Solid:
    """Displacement, stress state and forms of one deformable body."""

    def __init__(self, mesh, facets, steel: Steel, model: str, comm: MPI.Comm | None = None,
                 quadrature_degree: int = QUADRATURE_DEGREE, volumetric_degree: int | None = None):
        """``quadrature_degree``: of the stress (4: 3 × 3 × 3 Gauss points). ``volumetric_degree``
        None: the whole stress there; else selective integration, the pressure part of
        the stress (K/2 (J² − 1) F⁻ᵀ, finite strain; K tr ε I, small) integrated apart at
        that degree (2 or 3: 2 × 2 × 2 points), the material's deviatoric rest at the
        full points."""
        self.mesh, self.facets, self.steel, self.model = mesh, facets, steel, model
        self.comm = comm or mesh.comm
        self.quadrature_degree, self.volumetric_degree = quadrature_degree, volumetric_degree
        self.V = fem.VectorFunctionSpace(mesh, ("Lagrange", 2))
        self.u = fem.Function(self.V, name="displacement")
        cell = mesh.ufl_cell()
        q = dict(quad_scheme="default")
        self.stress = fem.Function(fem.FunctionSpace(
            mesh, ufl.TensorElement("Quadrature", cell, quadrature_degree, shape=(3, 3), **q)))
        self.stiffness = fem.Function(fem.FunctionSpace(
            mesh, ufl.TensorElement("Quadrature", cell, quadrature_degree, shape=(9, 9), **q)))
        points, self.weights = basix.make_quadrature(basix.CellType.hexahedron, quadrature_degree)
        self.nq = len(self.weights)
        imap = mesh.topology.index_map(3)
        self.cells = np.arange(imap.size_local + imap.num_ghosts, dtype=np.int32)
        self.deformation = fem.Expression(ufl.Identity(3) + ufl.grad(self.u), points)
        self._stress_dofs = self.stress.function_space.dofmap.list.array.reshape(len(self.cells), self.nq)
        self._stiffness_dofs = self.stiffness.function_space.dofmap.list.array.reshape(len(self.cells), self.nq)
        self.state = State.initial(len(self.cells) * self.nq, model)
        self.trial = self.state
        self.dx = ufl.Measure("dx", domain=mesh, metadata={"quadrature_degree": quadrature_degree})
        self.ds = ufl.Measure("ds", domain=mesh, subdomain_data=facets)   # facets may be None
        self.v, self.w = ufl.TestFunction(self.V), ufl.TrialFunction(self.V)
        self.extra_residual = []       # UFL terms in (u, v), e.g. pressure or die contact
        self.operators: list = []      # linear terms outside UFL (add_operator)
        self.bcs: list = []
        self.point_forces = np.zeros_like(self.u.x.array)   # nodal external forces (N), Function layout
        self.unknown = None            # a scalar unknown solved with u (value, set, residual, coupling, stiffness)
        self._saved = None
        self._forms = None
        self._solver = None
        self._matrix = None
        self._preconditioner = None    # with operators: the assembled tangent and theirs (add_operator)
        self._whole = None             # with operators: the whole tangent as a shell matrix (_WithOperators)
        self._resultants = {}          # compiled forms of resultant(), by term

    # --- forms ---------------------------------------------------------------------

    def fix(self, component: int, tag: int | None = None, where=None, value: float = 0.0) -> fem.Function:
        """Prescribe u_component = ``value`` on the facets with ``tag``, or at the dofs
        whose reference coordinates x (3, k) satisfy ``where(x)``. Returns the prescribed
        field, to change the value between increments."""
        sub, _ = self.V.sub(component).collapse()
        if where is None:
            dofs = fem.locate_dofs_topological((self.V.sub(component), sub), 2, self.facets.find(tag))
        else:
            dofs = fem.locate_dofs_geometrical((self.V.sub(component), sub), where)
        g = fem.Function(sub)
        g.x.array[:] = value
        bc = fem.dirichletbc(g, dofs, self.V.sub(component))
        self.bcs.append(bc)
        self._forms = None
        return g

    def add_residual(self, term):
        """Add a UFL form in (self.u, self.v) to the residual (its tangent is derived)."""
        self.extra_residual.append(term)
        self._forms = None

    def add_operator(self, op):
        """Add a term outside UFL to the residual: ``op.residual(u)`` and its tangent
        ``op.tangent(x)`` map a Function-layout array (ghosts up to date) to nodal forces
        (N, ghost entries partial), e.g. a non-local stiffness; inactive while ``op.active``
        is false. With one active, the Newton correction is GMRES on the whole tangent,
        preconditioned by MUMPS' LU of the assembled one to which ``op.precondition(P,
        free)`` adds a sparse approximation of the operator (MatSetValuesLocal, ADD) on
        the dofs ``free`` of Dirichlet conditions (local, ghosts too)."""
        self.operators.append(op)

    def _active_operators(self) -> list:
        return [op for op in self.operators if op.active]

    def _compile(self):
        grad_v, grad_w = ufl.grad(self.v), ufl.grad(self.w)
        flat = lambda g: ufl.as_vector([g[i, j] for i in range(3) for j in range(3)])  # noqa: E731
        residual = ufl.inner(self.stress, grad_v) * self.dx
        jacobian = ufl.inner(ufl.dot(self.stiffness, flat(grad_w)), flat(grad_v)) * self.dx
        if self.volumetric_degree is not None:
            pressure = ufl.inner(self._volumetric_stress(), grad_v) * self.dx_volumetric
            residual += pressure
            jacobian += ufl.derivative(pressure, self.u, self.w)
        for term in self.extra_residual:
            residual += term
            jacobian += ufl.derivative(term, self.u, self.w)
        self._forms = fem.form(residual), fem.form(jacobian)
        if self._matrix is not None:
            self._matrix.destroy()
        self._matrix = fpetsc.create_matrix(self._forms[1])   # reassembled in place: MUMPS keeps its analysis
        for name in ("_preconditioner", "_whole"):
            if getattr(self, name) is not None:
                getattr(self, name).destroy()
                setattr(self, name, None)
        n = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
        self._free_local = np.ones(len(self.u.x.array), dtype=bool)    # ghosts too
        for bc in self.bcs:
            self._free_local[bc.dof_indices()[0]] = False
        self._free = self._free_local[:n]

    @property
    def dx_volumetric(self):
        return ufl.Measure("dx", domain=self.mesh, metadata={"quadrature_degree": self.volumetric_degree})

    def _volumetric_stress(self):
        """The pressure part of the first Piola–Kirchhoff stress (MPa) in UFL, for selective
        integration: K/2 (J² − 1) F⁻ᵀ (finite strain) or K tr ε I (small strain)."""
        K, F = self.steel.bulk, ufl.Identity(3) + ufl.grad(self.u)
        if self.model in FINITE:
            J = ufl.det(F)
            return 0.5 * K * (J * J - 1) * ufl.inv(F).T
        return K * ufl.tr(ufl.sym(ufl.grad(self.u))) * ufl.Identity(3)

    def _volumetric_energy(self) -> float:
        """∫ of the volumetric stored energy (N·mm) at its own points (selective integration)."""
        if not hasattr(self, "_volumetric_energy_form"):
            K, F = self.steel.bulk, ufl.Identity(3) + ufl.grad(self.u)
            if self.model in FINITE:
                J = ufl.det(F)
                W = 0.25 * K * (J * J - 1) - 0.5 * K * ufl.ln(J)
            else:
                W = 0.5 * K * ufl.tr(ufl.sym(ufl.grad(self.u))) ** 2
            self._volumetric_energy_form = fem.form(W * self.dx_volumetric)
        return self.scalar(self._volumetric_energy_form)

    # --- material at the quadrature points -----------------------------------------------

    def _deformation_gradients(self) -> np.ndarray:
        return self.deformation.eval(self.cells).reshape(-1, 3, 3)

    def update_stress(self, with_tangent: bool):
        """P (and A) at every quadrature point from the present u and the committed state."""
        F = self._deformation_gradients()
        whole = self.volumetric_degree is None
        if with_tangent:
            P, A, self.trial = tangent(self.steel, self.model, F, self.state, volumetric=whole)
            self.stiffness.x.array.reshape(-1, 81)[self._stiffness_dofs.ravel()] = A.reshape(-1, 81)
        else:
            P, self.trial = update(self.steel, self.model, F, self.state, volumetric=whole)
        self.stress.x.array.reshape(-1, 9)[self._stress_dofs.ravel()] = P.reshape(-1, 9)

    # --- Newton ----------------------------------------------------------------------

    def _residual(self) -> PETSc.Vec:
        residual, jacobian = self._forms
        b = fpetsc.assemble_vector(residual)
        with b.localForm() as local:
            local.array[:] -= self.point_forces
            for op in self._active_operators():
                local.array[:] += op.residual(self.u.x.array)
        fpetsc.apply_lifting(b, [jacobian], [self.bcs], x0=[self.u.vector], scale=-1.0)
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fem.set_bc(b, self.bcs, self.u.vector, -1.0)
        return b

    def _free_norm(self, b: PETSc.Vec) -> float:
        """‖R‖ without the Dirichlet rows (those hold the boundary-value error, not force),
        the scalar unknowns' equations included."""
        r = b.array_r[self._free]
        extra = 0.0 if self.unknown is None else float(np.sum(np.square(self.unknown.residual())))
        return float(np.sqrt(self.comm.allreduce(np.dot(r, r), op=MPI.SUM) + extra))

    def _solve(self, ksp: PETSc.KSP, b: PETSc.Vec, dx: PETSc.Vec):
        """The Newton correction: dx for u and the scalar unknowns' (returned: a float for
        one, an array for several, 0 without). Bordered system [A G; Gᵀ H] [dx; ds] =
        [b; r], G = ∂R/∂s (one column per unknown), by elimination."""
        ksp.solve(b, dx)
        if self.unknown is None:
            return 0.0
        G = self.unknown.coupling(self.bcs)
        scalar = not isinstance(G, (list, tuple))
        G = [G] if scalar else list(G)
        Z = [g.duplicate() for g in G]
        for g, z in zip(G, Z):
            ksp.solve(g, z)
        S = np.atleast_2d(self.unknown.stiffness()) - np.array([[g.dot(z) for z in Z] for g in G])
        ds = np.linalg.solve(S, np.atleast_1d(self.unknown.residual()) - np.array([g.dot(dx) for g in G]))
        for d, z in zip(ds, Z):
            dx.axpy(-d, z)
        _destroy(*G, *Z)
        return float(ds[0]) if scalar else ds

    def _linear_solver(self, A: PETSc.Mat) -> PETSc.KSP:
        if self._solver is None:
            ksp = PETSc.KSP().create(self.comm)
            ksp.getPC().setType("lu")
            ksp.getPC().setFactorSolverType("mumps")
            self._solver = ksp
        ops = self._active_operators()
        if not ops:
            self._solver.setType("preonly")
            self._solver.setOperators(A)
            return self._solver
        self._solver.setType("gmres")
        self._solver.setGMRESRestart(GMRES_RESTART)
        self._solver.setTolerances(rtol=GMRES_RTOL, atol=0.0, max_it=GMRES_MAX_ITERATIONS)
        if self._whole is None:    # A is self._matrix, reassembled in place
            self._whole = PETSc.Mat().createPython(A.getSizes(), context=_WithOperators(self, A), comm=self.comm)
            self._whole.setUp()
            self._preconditioner = A.duplicate()
        P = self._preconditioner
        A.copy(P, structure=PETSc.Mat.Structure.SAME_NONZERO_PATTERN)
        for op in ops:
            op.precondition(P, self._free_local)
        P.assemble()
        self._solver.setOperators(self._whole, P)
        return self._solver

    def newton(self, rtol: float = 1e-9, atol: float = 1e-8, max_iterations: int = 25,
               scale: float = 0.0, halvings: int = 6, stall: int = 6) -> NewtonReport:
        """Solve R(u) = 0 from the present u. Converged when ‖R‖ ≤ max(atol, rtol·ref),
        ref = max(‖R‖ at the first iteration, ``scale``); atol stays above the residual
        floor of the assembly (~1e-8 N, see the facts note). Backtracking halves the
        step while ‖R‖ does not decrease; where no halving decreases it, the full step
        is taken, not twice in a row. Gives up when the last ``stall`` iterations did
        not halve the smallest ‖R‖ reached before them (contacts cycling: a smaller
        load step does better than more iterations)."""
        t0 = time.perf_counter()
        if self._forms is None:
            self._compile()
        _, jacobian = self._forms
        phases = dict.fromkeys(PHASES, 0.0)
        timed = functools.partial(_timed, phases)
        with timed("material"):
            self.update_stress(with_tangent=True)
        with timed("assembly"):
            b = self._residual()
        norm = self._free_norm(b)
        report = NewtonReport(False, 0, norm, max(norm, scale), history=[norm], phases=phases)
        tol = max(atol, rtol * report.reference)
        dx = self.u.vector.duplicate()
        overshot = False
        while norm > tol and report.iterations < max_iterations:
            A = self._matrix
            with timed("assembly"):
                A.zeroEntries()
                fpetsc.assemble_matrix(A, jacobian, self.bcs)
                A.assemble()
            with timed("linear_solve"):
                ksp = self._linear_solver(A)
                ds = self._solve(ksp, b, dx)
            report.linear_iterations += ksp.getIterationNumber() if ksp.getType() == "gmres" else 0
            if ksp.getConvergedReason() < 0 or not np.all(np.isfinite(dx.array_r)) or not np.all(np.isfinite(ds)):
                # A failed factorisation is not reused. Destroyed, not only dropped: a
                # dropped KSP kept its MUMPS factors (130 MB each on the push-bend blank).
                ksp.destroy()
                self._solver = None
                break
            start = self.u.x.array.copy()
            s0 = None if self.unknown is None else self.unknown.value
            # Backtracking; where no halving decreases ‖R‖ the direction is no descent
            # (a penalty contact that the step closes overshoots, and the next full
            # step sets it right where halving would crawl), so the full step is taken.
            steps = [0.5 ** k for k in range(halvings + 1)]
            steps += [1.0] if not overshot else []
            for k, step in enumerate(steps):
                self.u.x.array[:] = start
                self.u.vector.axpy(-step, dx)
                if s0 is not None:
                    self.unknown.set(s0 - step * ds)
                self.u.x.scatter_forward()
                with timed("material"):
                    self.update_stress(with_tangent=False)
                with timed("assembly"):
                    b_new = self._residual()
                new = self._free_norm(b_new)
                if np.isfinite(new) and new < norm:
                    break
                report.halvings += 1
                if k < len(steps) - 1:
                    _destroy(b_new)
            overshot = not (np.isfinite(new) and new < norm)
            report.iterations += 1
            if not np.isfinite(new):
                _destroy(b_new)
                break
            _destroy(b)
            b, norm = b_new, new
            report.history.append(norm)
            h = report.history
            if len(h) > stall + 2 and min(h[-stall:]) > 0.5 * min(h[1:-stall]):
                break
            with timed("material"):
                self.update_stress(with_tangent=True)
        _destroy(b, dx)
        report.residual, report.converged = norm, bool(norm <= tol)
        report.time_s = time.perf_counter() - t0
        return report

    # --- increments ----------------------------------------------------------------------

    def save(self):
        """Remember u, the scalar unknowns and the committed state: the start of an increment."""
        self._saved = (self.u.x.array.copy(), self.state.copy(),
                       None if self.unknown is None else np.copy(self.unknown.value))

    def restore(self):
        """Back to the last :meth:`save` (a failed increment)."""
        u, state, s = self._saved
        self.u.x.array[:] = u
        self.state = state.copy()
        if s is not None:
            self.unknown.set(s)

    def commit(self):
        """Accept the increment: the trial state becomes the committed one."""
        self.state = self.trial

    # --- post-processing -----------------------------------------------------------------

    def virtual_work(self, w: fem.Function) -> float:
        """R(u; w) = ∫ P : ∇w dX + (extra terms) − f_point · w: with w = e on a face's
        dofs and 0 elsewhere, the reaction force that face needs along e (N)."""
        if self._forms is None:
            self._compile()
        b = fpetsc.assemble_vector(self._forms[0])
        with b.localForm() as local:
            local.array[:] -= self.point_forces
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        work = float(b.dot(w.vector))
        _destroy(b)
        return work

    def scalar(self, form) -> float:
        """A compiled scalar form assembled over the whole body (all ranks)."""
        return self.comm.allreduce(fem.assemble_scalar(form), op=MPI.SUM)

    @staticmethod
    def column(form, bcs) -> PETSc.Vec:
        """A compiled linear form in v assembled, zero on the Dirichlet rows ``bcs``: the
        column ∂²E/∂s∂u a scalar unknown s borders onto the Newton system."""
        g = fpetsc.assemble_vector(form)
        g.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        fem.set_bc(g, bcs, scale=0.0)
        return g

    def resultant(self, term) -> np.ndarray:
        """Σ over the nodes of a residual term's nodal values (3,): for a term in (u, v)
        added with :meth:`add_residual`, minus the resultant force it puts on the body (N)."""
        if id(term) not in self._resultants:
            self._resultants[id(term)] = fem.form(term)
        b = fpetsc.assemble_vector(self._resultants[id(term)])
        b.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        n = self.V.dofmap.index_map.size_local * self.V.dofmap.index_map_bs
        local = b.array_r[:n].reshape(-1, 3).sum(axis=0)
        _destroy(b)
        return self.comm.allreduce(local, op=MPI.SUM)

    def integral(self, values: np.ndarray) -> float:
        """∫ f dX over the body of a field given at the quadrature points (cells × nq,
        the layout of :attr:`state`)."""
        if not hasattr(self, "_point_field"):
            q = ufl.FiniteElement("Quadrature", self.mesh.ufl_cell(), self.quadrature_degree, quad_scheme="default")
            self._point_field = fem.Function(fem.FunctionSpace(self.mesh, q))
            self._point_integral = fem.form(self._point_field * self.dx)
            self._point_dofs = self._point_field.function_space.dofmap.list.array
        self._point_field.x.array[self._point_dofs] = values
        return self.scalar(self._point_integral)

    def elastic_energy(self) -> float:
        """Stored elastic energy (N·mm) at the present u and the committed state."""
        whole = self.volumetric_degree is None
        energy = self.integral(stored_energy(self.steel, self.model, self._deformation_gradients(), self.state,
                                             volumetric=whole))
        return energy if whole else energy + self._volumetric_energy()

    def plastic_work(self) -> float:
        """∫ ∫σy dε̄p dX (N·mm): the plastic dissipation of the committed state."""
        return self.integral(self.steel.flow_work(self.state.eps_p))

    def equivalent_plastic_strain(self) -> np.ndarray:
        """ε̄p per quadrature point, shape (cells, nq)."""
        return self.state.eps_p.reshape(len(self.cells), self.nq)


class _WithOperators:
    """The Newton tangent A + Σ op.tangent over the active operators as a PETSc shell
    matrix (its mult), the Dirichlet dofs left to A."""

    def __init__(self, solid: Solid, A: PETSc.Mat):
        self.solid, self.A = solid, A
        self.work, self.out = solid.u.vector.duplicate(), solid.u.vector.duplicate()

    def mult(self, mat, x: PETSc.Vec, y: PETSc.Vec):
        self.A.mult(x, y)
        free = self.solid._free
        self.work.array[:] = np.where(free, x.array_r, 0.0)
        self.work.ghostUpdate(addv=PETSc.InsertMode.INSERT, mode=PETSc.ScatterMode.FORWARD)
        with self.work.localForm() as w, self.out.localForm() as o:
            o.array[:] = sum(op.tangent(w.array_r) for op in self.solid._active_operators())
        self.out.ghostUpdate(addv=PETSc.InsertMode.ADD, mode=PETSc.ScatterMode.REVERSE)
        self.out.array[~free] = 0.0
        y.axpy(1.0, self.out)

    def __del__(self):
        _destroy(self.work, self.out)
