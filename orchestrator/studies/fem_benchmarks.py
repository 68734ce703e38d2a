"""Validation benchmarks of the tube model against analytic solutions.

Units: mm, N, MPa. The tube is the paper's: D = 30, t = 0.3 (t/D = 0.01), E = 200 GPa,
ν = 0.3. Each function returns a record {"name", "error", "tolerance", "dofs",
"time_s", ...}; ``fine`` picks the mesh of ``make validate-fem``, else a coarser
one for ``make test`` (tolerances stated per record).
"""
from __future__ import annotations

import json
import math
import time

import numpy as np
import ufl
from dolfinx import fem

from fem.material import Steel
from fem.solid import Solid
from meshes.blank import FRONT, INNER, REAR, SYMMETRY, Blank, build, stations
from orchestrator.case import SOFTENING_ELEMENT, SOFTENING_THROUGH
from orchestrator.studies.limit_point_reference import LENGTH, TWO_THROUGH, YIELD, summarise

D, T, E, NU = 30.0, 0.3, 200e3, 0.3
ELASTIC = Steel(young=E, poisson=NU)


def _record(name: str, error: float, tolerance: float, solid: Solid, t0: float, **extra) -> dict:
    dofs = solid.V.dofmap.index_map.size_global * solid.V.dofmap.index_map_bs
    return {"name": name, "error": float(error), "tolerance": tolerance, "dofs": int(dofs),
            "time_s": time.perf_counter() - t0, "passed": bool(abs(error) <= tolerance), **extra}


def _dof_points(solid: Solid) -> np.ndarray:
    return solid.V.tabulate_dof_coordinates()


def _values(solid: Solid) -> np.ndarray:
    return solid.u.x.array.reshape(-1, 3)


def _hold_open_tube(solid: Solid, half: bool):
    """An open-ended tube held without restraining its expansion: u_x = 0 on the rear
    face, and on it u_y = 0 where y = 0 and (full tube) u_z = 0 where z = 0; the half
    model has u_z = 0 on its cut."""
    solid.fix(0, REAR)
    solid.fix(1, where=lambda x: np.isclose(x[1], 0.0) & np.isclose(x[0], 0.0))
    if half:
        solid.fix(2, SYMMETRY)
    else:
        solid.fix(2, where=lambda x: np.isclose(x[2], 0.0) & np.isclose(x[0], 0.0))


def half_model(fine: bool = True) -> dict:
    """The half model on the bend plane against the full tube: cantilever deflection
    and die force (error: the larger relative difference)."""
    t0 = time.perf_counter()
    records = {(name, half): fn(fine, half) for name, fn in (("cantilever", cantilever_tube), ("die", die_contact))
               for half in (True, False)}
    cantilever = records["cantilever", True]["deflection_mm"] / records["cantilever", False]["deflection_mm"] - 1
    die = records["die", True]["die_force_N"] / records["die", False]["die_force_N"] - 1
    worst = max(cantilever, die, key=abs)
    return {"name": "half_model", "error": float(worst), "tolerance": 0.01,
            "dofs": records["cantilever", True]["dofs"], "dofs_full": records["cantilever", False]["dofs"],
            "time_s": time.perf_counter() - t0, "passed": bool(abs(worst) <= 0.01),
            "cantilever_difference": float(cantilever), "die_force_difference": float(die)}


def pressurised_cylinder(fine: bool = True) -> dict:
    """Open-ended tube under internal pressure p: radial displacement at the wall's
    vertex nodes against Lamé (plane stress in the axial direction). Half model (z ≥ 0)."""
    t0 = time.perf_counter()
    p, length = 1.0, 60.0
    blank = Blank(D / 2, T, length, around=64, along=20 if fine else 6, half=True)
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, ELASTIC, "linear_elastic")
    _hold_open_tube(solid, True)
    n = ufl.FacetNormal(mesh)
    solid.add_residual(p * ufl.dot(n, solid.v) * solid.ds(INNER))
    report = solid.newton()
    ri, ro = blank.inner_radius, blank.outer_radius
    x, u = _dof_points(solid), _values(solid)
    r = np.hypot(x[:, 1], x[:, 2])
    on_circle = np.isclose(r, ri, rtol=1e-9) | np.isclose(r, ro, rtol=1e-9)
    ur = (u[:, 1] * x[:, 1] + u[:, 2] * x[:, 2]) / r
    lame = p * ri ** 2 / (E * (ro ** 2 - ri ** 2)) * ((1 - NU) * r + (1 + NU) * ro ** 2 / r)
    err = np.abs(ur[on_circle] / lame[on_circle] - 1).max()
    return _record("pressurised_cylinder", err, 0.005, solid, t0, newton_iterations=report.iterations)


def cantilever_tube(fine: bool = True, half: bool = True) -> dict:
    """Tube clamped at the rear, shear force Q at the free end, applied as the shear
    flow of beam theory (τ = Q sin θ/(π R t) along the wall, θ from the bending
    plane's top fibre): tip deflection against Timoshenko, δ = QL³/3EI + QL/(κGA),
    κ = 0.531 for a thin tube. A uniform end traction would also ovalise the end
    section, which beam theory does not know. Half model on the bending plane (Q/2)."""
    t0 = time.perf_counter()
    length, Q = 150.0, 0.5 if half else 1.0
    blank = Blank(D / 2, T, length, around=64, along=50 if fine else 16, half=half)
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, ELASTIC, "linear_elastic")
    for c in range(3):
        solid.fix(c, REAR)
    if half:
        solid.fix(2, SYMMETRY)
    ro, ri = blank.outer_radius, blank.inner_radius
    X = ufl.SpatialCoordinate(mesh)
    r = ufl.sqrt(X[1] ** 2 + X[2] ** 2)
    sin, cos = X[2] / r, X[1] / r
    traction = (1.0 / (math.pi * (ro + ri) / 2 * T)) * sin * ufl.as_vector([0.0, -sin, cos])
    solid.add_residual(-ufl.dot(traction, solid.v) * solid.ds(FRONT))
    report = solid.newton()
    x, u = _dof_points(solid), _values(solid)
    tip = np.isclose(x[:, 0], length)
    deflection = -u[tip, 1].mean()
    inertia = math.pi * (ro ** 4 - ri ** 4) / 4
    shear = E / (2 * (1 + NU))
    area = math.pi * (ro ** 2 - ri ** 2)
    expected = length ** 3 / (3 * E * inertia) + length / (0.531 * shear * area)
    return _record("cantilever_tube", deflection / expected - 1, 0.01, solid, t0,
                   newton_iterations=report.iterations, deflection_mm=deflection, half_model=half)


def line_load(solid: Solid, on_line: np.ndarray, along: np.ndarray, force_per_length: np.ndarray):
    """Consistent nodal forces of a uniform line load on the P2 nodes ``on_line`` (dof
    indices, sorted by the coordinate ``along``): ⅙, ⅔, ⅙ of q·h per quadratic edge."""
    order = np.argsort(along)
    nodes, s = on_line[order], along[order]
    f = solid.point_forces.reshape(-1, 3)
    for k in range(0, len(nodes) - 2, 2):
        h = s[k + 2] - s[k]
        for node, share in zip(nodes[k:k + 3], (1 / 6, 2 / 3, 1 / 6)):
            f[node] += share * h * force_per_length


def pinched_ring(fine: bool = True) -> dict:
    """A ring pinched by two opposite line loads q (plane strain: both ends held
    axially): the diameter change along the load, against the thin-ring solution
    Δ = (π/4 − 2/π) q R³ / (E' I), E' = E/(1 − ν²), I = t³/12, R the mean radius.
    This is the local wall bending particle forces cause. Half model."""
    t0 = time.perf_counter()
    q, width = 0.01, 4.0
    blank = Blank(D / 2, T, width, around=128 if fine else 64, along=2, half=True)
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, ELASTIC, "linear_elastic")
    solid.fix(0, REAR)
    solid.fix(0, FRONT)
    solid.fix(2, SYMMETRY)
    solid.fix(1, where=lambda x: np.isclose(x[1], 0.0))
    ro = blank.outer_radius
    x = _dof_points(solid)
    for sign in (1.0, -1.0):
        line = np.flatnonzero(np.isclose(x[:, 1], sign * ro) & np.isclose(x[:, 2], 0.0))
        line_load(solid, line, x[line, 0], np.array([0.0, -sign * q / 2, 0.0]))
    report = solid.newton()
    u = _values(solid)
    top = np.isclose(x[:, 1], ro) & np.isclose(x[:, 2], 0.0)
    bottom = np.isclose(x[:, 1], -ro) & np.isclose(x[:, 2], 0.0)
    change = u[top, 1].mean() - u[bottom, 1].mean()
    radius = D / 2 - T / 2
    expected = -(math.pi / 4 - 2 / math.pi) * q * radius ** 3 / (E / (1 - NU ** 2) * T ** 3 / 12)
    return _record("pinched_ring", change / expected - 1, 0.01, solid, t0, newton_iterations=report.iterations)


def one_d_return_map(steel: Steel, strains: np.ndarray) -> np.ndarray:
    """Test oracle: the 1D elastic-plastic bar σ = E(ε − εp), |σ| ≤ σy(α), Swift hardening."""
    E, ep, alpha, out = steel.young, 0.0, 0.0, []
    for eps in strains:
        trial = E * (eps - ep)
        f = abs(trial) - steel.flow_stress(alpha)
        dg = 0.0
        while f > 1e-12 * steel.yield_stress:
            dg += f / (E + steel.hardening(alpha + dg))
            f = abs(trial) - E * dg - steel.flow_stress(alpha + dg)
        ep += dg * np.sign(trial)
        alpha += dg
        out.append(trial - E * dg * np.sign(trial))
    return np.array(out)


def strain_cycle(peak: float, steps: int) -> np.ndarray:
    """Load to ``peak``, unload and reverse to −peak, back to 0."""
    return np.concatenate([np.linspace(0, peak, steps), np.linspace(peak, -peak, 2 * steps)[1:],
                           np.linspace(-peak, 0, steps)[1:]])


STAINLESS = Steel(young=E, poisson=NU, yield_stress=230.0, strength=1200.0, exponent=0.4)


def uniaxial_hardening(fine: bool = True, volumetric_degree: int | None = None) -> dict:
    """A unit cube (2 × 2 × 2 P2 hexes), symmetry on three faces, the fourth pulled,
    pushed back and reversed, small-strain J2 with Swift hardening: the axial stress
    from the reaction (virtual work) against the 1D return map, through load, unload
    and reverse. ``volumetric_degree``: selective integration (fem.solid.Solid)."""
    from dolfinx import mesh as dmesh
    from mpi4py import MPI

    t0 = time.perf_counter()
    cube = dmesh.create_box(MPI.COMM_WORLD, [np.zeros(3), np.ones(3)], [2, 2, 2], dmesh.CellType.hexahedron)
    solid = Solid(cube, None, STAINLESS, "small_strain_j2", volumetric_degree=volumetric_degree)
    for c in range(3):
        solid.fix(c, where=lambda x, c=c: np.isclose(x[c], 0.0))
    pulled = solid.fix(0, where=lambda x: np.isclose(x[0], 1.0))
    w = fem.Function(solid.V)
    w.x.array.reshape(-1, 3)[np.isclose(_dof_points(solid)[:, 0], 1.0), 0] = 1.0
    strains = strain_cycle(0.01, 25 if fine else 8)
    stress, iterations = [], []
    for eps in strains:
        pulled.x.array[:] = eps
        report = solid.newton(rtol=1e-12, atol=1e-10, scale=STAINLESS.yield_stress)
        solid.commit()
        stress.append(solid.virtual_work(w))
        iterations.append(report.iterations)
    err = np.abs(np.array(stress) - one_d_return_map(STAINLESS, strains)).max() / STAINLESS.yield_stress
    return _record("uniaxial_hardening", err, 1e-8, solid, t0, increments=len(strains),
                   newton_iterations=int(sum(iterations)))


def die_contact(fine: bool = True, half: bool = True) -> dict:
    """An open-ended tube expanded by internal pressure into a rigid straight bore with
    a radial gap (half the free expansion; frictionless, so the axial Poisson slide is
    free). Against Lamé with u(ro) = gap: the die's normal force, and the outer wall
    held at the gap within the penalty's penetration. Forces of the half model doubled."""
    from fem.die import Die, DieContact
    from meshes.blank import OUTER
    from meshes.tube import Centreline

    t0 = time.perf_counter()
    p, length = 1.0, 30.0
    blank = Blank(D / 2, T, length, around=64, along=10 if fine else 4, half=half)
    ri, ro = blank.inner_radius, blank.outer_radius
    c = E / (1 - NU ** 2)
    free = p * ri ** 2 / (E * (ro ** 2 - ri ** 2)) * 2 * ro
    gap = 0.5 * free
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, ELASTIC, "linear_elastic")
    _hold_open_tube(solid, half)
    solid.add_residual(p * ufl.dot(ufl.FacetNormal(mesh), solid.v) * solid.ds(INNER))
    contact = DieContact(solid, Die(Centreline(2 * length), ro + gap, friction=0.0), OUTER, round_radius=ro)
    report = solid.newton()
    # Lamé, u = A r + B/r: σr(ri) = −p and u(ro) = gap
    A, B = np.linalg.solve([[c * (1 + NU), -c * (1 - NU) / ri ** 2], [ro, 1 / ro]], [-p, gap])
    contact_pressure = -(c * (1 + NU) * A - c * (1 - NU) * B / ro ** 2)
    expected = contact_pressure * 2 * math.pi * ro * length
    outer = fem.locate_dofs_topological(solid.V, 2, facets.find(OUTER))
    vertex = outer[np.isclose(np.hypot(*_dof_points(solid)[outer, 1:].T), ro)]
    penetration = contact.max_penetration(_dof_points(solid)[vertex] + _values(solid)[vertex])
    force = contact.normal_force() * (2 if half else 1)
    return _record("die_contact", force / expected - 1, 0.02, solid, t0, die_force_N=force, half_model=half,
                   newton_iterations=report.iterations, max_penetration_mm=penetration,
                   penetration_over_gap=penetration / gap, gap_mm=gap)


def force_transfer(fine: bool = True) -> dict:
    """Random point forces on and just off (0.05 mm into the bore) the inner wall:
    the assembled nodal forces carry the same Σ F and Σ X × F (relative error)."""
    from fem.wall import InnerWall, nodal_forces

    t0 = time.perf_counter()
    blank = Blank(D / 2, T, 60.0, around=64, along=60 if fine else 10)
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, ELASTIC, "linear_elastic")
    wall = InnerWall(solid.V, facets)
    rng = np.random.default_rng(7)
    k = 2000
    corners = wall.points()[wall.triangles[rng.integers(len(wall.triangles), size=k)]]
    w = rng.dirichlet(np.ones(3), size=k)
    points = np.einsum("kj,kjc->kc", w, corners)
    off = rng.random(k) < 0.25
    radial = points[:, 1:] / np.linalg.norm(points[:, 1:], axis=1, keepdims=True)
    points[off, 1:] -= 0.05 * radial[off]
    forces = rng.standard_normal((k, 3))
    f = nodal_forces(solid.V, points, forces).reshape(-1, 3)
    x = _dof_points(solid)
    total, moment = forces.sum(axis=0), np.cross(points, forces).sum(axis=0)
    err_f = np.linalg.norm(f.sum(axis=0) - total) / np.linalg.norm(total)
    err_m = np.linalg.norm(np.cross(x, f).sum(axis=0) - moment) / np.linalg.norm(moment)
    return _record("force_transfer", max(err_f, err_m), 1e-12, solid, t0, points=k,
                   force_error=err_f, moment_error=err_m)


def plastic_moment(fine: bool = True) -> dict:
    """A tube of elastic–perfectly plastic steel (σy = 230 MPa) bent by rotating its
    rigid end faces to an outer-fibre strain of 2 % (17 × the yield strain), finite-
    strain J2: the end moment (virtual work) against the fully plastic moment
    σy (Do³ − Di³)/6. A thick wall (t/D = 0.1) so that ovalisation (Brazier), which
    would lower the moment of a t/D = 0.01 tube long before, stays small. Half model."""
    t0 = time.perf_counter()
    thickness, length, strain = 3.0, 30.0, 0.02
    steel = Steel(young=E, poisson=NU, yield_stress=230.0)
    blank = Blank(D / 2, thickness, length, around=32 if fine else 16, through=2, along=8 if fine else 4,
                  half=True)
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, steel, "finite_strain_j2")
    solid.fix(2, SYMMETRY)
    ends = {(face, c): solid.fix(c, face) for face in (REAR, FRONT) for c in (0, 1)}
    theta = strain / blank.outer_radius * length        # total end-to-end rotation (rad)
    x = _dof_points(solid)
    front = np.isclose(x[:, 0], length)
    w = fem.Function(solid.V)
    steps = 10 if fine else 5
    moments = []
    for k in range(1, steps + 1):
        phi = 0.5 * theta * k / steps
        for (face, c), g in ends.items():
            sign, x0 = (-1.0, 0.0) if face == REAR else (1.0, length)
            g.interpolate(lambda p, c=c, a=sign * phi, x0=x0: _rotation(p, a, x0)[c])
        report = solid.newton(rtol=1e-8)
        if not report.converged:
            break
        solid.commit()
        rate = w.x.array.reshape(-1, 3)
        rate[:] = 0.0
        rel = x[front] - [length, 0.0, 0.0]
        rate[front, 0] = -np.sin(phi) * rel[:, 0] - np.cos(phi) * rel[:, 1]
        rate[front, 1] = np.cos(phi) * rel[:, 0] - np.sin(phi) * rel[:, 1]
        moments.append(solid.virtual_work(w))
    do, di = D, D - 2 * thickness
    mp_half = 230.0 * (do ** 3 - di ** 3) / 6 / 2
    return _record("plastic_moment", moments[-1] / mp_half - 1 if len(moments) == steps else float("nan"), 0.03,
                   solid, t0, moment_over_mp=[m / mp_half for m in moments], increments=steps)


def _rotation(p: np.ndarray, angle: float, x0: float) -> np.ndarray:
    """Displacement (3, k) of a rotation by ``angle`` about the z axis through (x0, 0, 0)."""
    dx, y = p[0] - x0, p[1]
    return np.array([np.cos(angle) * dx - np.sin(angle) * y - dx, np.sin(angle) * dx + np.cos(angle) * y - y,
                     np.zeros_like(y)])


# --- the tube past its limit point ---------------------------------------------------------

LIMIT_STEEL = Steel(young=E, poisson=NU, yield_stress=YIELD)    # elastic–perfectly plastic
TIE_PENALTY = 1e6          # N/mm³, the tip section's tie to its rigid body (gap ~1e-5 mm at 10 MPa)


def tip_driven_cantilever(around: int = 32, along: int = 50, through: int = 1, travel: float = 25.0,
                          max_step: float = 0.25, first_step: float = 0.05, quadrature_degree: int = 4,
                          volumetric_degree: int | None = None, grading: tuple | None = None,
                          dimple: tuple | None = None, verbose: bool = False) -> dict:
    """The limit-point problem of orchestrator/studies/limit_point_reference.py on the project's
    tube: D 30, t 0.3, L 150, σy 250 MPa perfectly plastic, finite-strain J2, half model;
    the base clamped, the tip section tied (penalty) to a rigid body driven along −y to
    ``travel`` mm, its axial motion and rotation about z free (:class:`fem.rigid.RigidSection`).
    ``grading`` (size, fine_length) mm: elements ``size`` long from the base to
    ``fine_length``, then ×1.2 each up to 5 mm, the reference's grading
    (:func:`meshes.blank.stations`; ``along`` is then ignored). ``dimple`` (depth, at,
    width) mm: the blank's seeded imperfection (:func:`meshes.blank.dimple`). Steps grow ×1.5 up to
    ``max_step`` mm, halved on failure.
    Returns {"travel_mm", "force_N" (whole tube), "peak_N", "F10_N", "F25_N",
    "newton_iterations", "time_per_iteration_s", "dofs", "tip_pose" (a_x, a_y mm, φ rad), ...}."""
    from fem.rigid import RigidSection

    t0 = time.perf_counter()
    bounds = None if grading is None else tuple(stations(LENGTH, *grading))
    blank = Blank(D / 2, T, LENGTH, around=around, through=through, along=along, half=True, bounds=bounds,
                  dimple=dimple)
    along = blank.along
    mesh, facets = build(blank)
    solid = Solid(mesh, facets, LIMIT_STEEL, "finite_strain_j2", quadrature_degree=quadrature_degree,
                  volumetric_degree=volumetric_degree)
    for c in range(3):
        solid.fix(c, REAR)
    solid.fix(2, SYMMETRY)
    tip = RigidSection(solid, FRONT, (LENGTH, 0.0, 0.0), TIE_PENALTY, free=("ax", "phi"))
    d, step, rate, q_rate = 0.0, first_step, None, None
    travels, forces, iterations, newton_time, failures = [], [], 0, 0.0, 0
    while d < travel - 1e-9 and step > 1e-4:
        target = min(d + step, travel)
        solid.save()
        start, q0 = solid.u.x.array.copy(), tip.value
        if rate is not None:
            solid.u.x.array[:] += rate * (target - d)
            tip.set(q0 + q_rate * (target - d))
        tip.prescribe("ay", -target)
        report = solid.newton(rtol=1e-8, atol=1e-6, scale=100.0)
        iterations += report.iterations
        newton_time += report.time_s
        if not report.converged:
            solid.restore()
            tip.prescribe("ay", -d)
            failures += 1
            step *= 0.5
            continue
        solid.commit()
        rate, q_rate = (solid.u.x.array - start) / (target - d), (tip.value - q0) / (target - d)
        d = target
        travels.append(d)
        forces.append(-2.0 * tip.reaction()[1])
        if verbose:
            print(f"  {d:7.3f} mm  {forces[-1]:9.3f} N  {report.iterations} it  {report.time_s:.1f} s", flush=True)
        if report.iterations <= 6:
            step = min(1.5 * step, max_step)
    curve = {"travel_mm": np.array(travels), "force_N": np.array(forces)}
    dofs = solid.V.dofmap.index_map.size_global * solid.V.dofmap.index_map_bs
    return {**summarise(curve), "travel_mm": travels, "force_N": forces, "dofs": int(dofs), "around": around,
            "along": along, "through": through, "element_along_mm": LENGTH / along if grading is None else grading[0],
            "quadrature_degree": quadrature_degree, "volumetric_degree": volumetric_degree,
            "grading": None if grading is None else list(grading), "dimple": None if dimple is None else list(dimple),
            "newton_iterations": iterations, "failed_steps": failures, "tip_pose": tip.pose.tolist(),
            "time_per_iteration_s": newton_time / max(iterations, 1), "time_s": time.perf_counter() - t0}


def limit_point_reference() -> dict:
    """The CalculiX study of the limit point, two elements through the wall
    (orchestrator/studies/data/limit_point_two_through.json)."""
    return json.loads(TWO_THROUGH.read_text())


# cases/elbow-fine.toml's element: 32 around, SOFTENING_THROUGH through the wall, selective integration,
# SOFTENING_ELEMENT along over the 20 mm from the base where the kink forms (graded beyond, as the reference).
LIMIT_POINT_ELEMENT = dict(around=32, through=SOFTENING_THROUGH, grading=(SOFTENING_ELEMENT[0] * 1e3, 20.0),
                           volumetric_degree=2)


def limit_point(fine: bool = True, **options) -> dict:
    """The tube past its limit point (:func:`tip_driven_cantilever` with
    LIMIT_POINT_ELEMENT, cases/elbow-fine.toml's element, unless ``options`` say otherwise)
    against the CalculiX reference (orchestrator/studies/data/limit_point_two_through.json): the peak
    load and the loads at 10 and 25 mm of tip travel (error: the largest relative
    one; tolerance 3 %; whether the reference met its own convergence criterion is
    carried along). ``fine`` False: to 10 mm only (peak and F10)."""
    t0 = time.perf_counter()
    data = limit_point_reference()
    ref = data["reference"]
    travel = 25.0 if fine else 10.0
    r = tip_driven_cantilever(travel=travel, **(LIMIT_POINT_ELEMENT | options))
    errors = {"peak": r["peak_N"] / ref["peak_N"] - 1, "F10": r["F10_N"] / ref["F10_N"] - 1}
    if fine:
        errors["F25"] = r["F25_N"] / ref["F25_N"] - 1
    worst = max(errors.values(), key=lambda e: abs(e) if np.isfinite(e) else np.inf)
    return {"name": "limit_point", "error": float(worst), "tolerance": 0.03, "dofs": r["dofs"],
            "time_s": time.perf_counter() - t0, "passed": bool(np.isfinite(worst) and abs(worst) <= 0.03),
            "errors": errors, "peak_N": r["peak_N"], "F10_N": r["F10_N"], "F25_N": r["F25_N"],
            "reference": {k: ref[k] for k in ("peak_N", "F10_N", "F25_N")},
            "reference_converged": data["convergence"]["converged"],
            "element": {k: r[k] for k in ("quadrature_degree", "volumetric_degree", "through", "along", "around")},
            "newton_iterations": r["newton_iterations"], "time_per_iteration_s": r["time_per_iteration_s"]}
