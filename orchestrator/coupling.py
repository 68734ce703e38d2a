"""Coupled FEM–DEM scenes: the filler in LIGGGHTS, the tube in dolfinx.

``bulge``: a straight elastic tube segment, filled, the filler compressed axially by the
piston; the tube's rear end (at the bottom cap, x = 0) is held.

Lifecycle (as :class:`orchestrator.scenes.DemScene`): initialise → increments → finalise.
One increment is the staggered scheme of the paper's section 4:

1. the piston advances and LIGGGHTS relaxes the filler inside the tube's inner wall
   of the previous increment (with the accelerator if the case asks for it);
2. the wall contact forces go to the FEM wall's nodes (``adapters.transfer``);
3. dolfinx solves the tube under them;
4. its deformed inner wall becomes LIGGGHTS' tube mesh for the next increment.

No sub-iterations (a weak, explicit coupling): the FEM always sees the forces of the
DEM state relaxed inside the previous wall. Units: SI here and in LIGGGHTS; the FEM
works in mm (converted at the adapters).
"""
from __future__ import annotations

import math
import time

import numpy as np
from dolfinx import io

from adapters.transfer import MM, wall_loads, wall_mesh
from fem.material import Steel, choose_model
from fem.tube import Tube, TubeSetup
from meshes.blank import Blank
from meshes.tube import TriMesh
from orchestrator.scenes import DemScene, SceneError, model_block

PA_PER_MPA = 1e6


class BulgeScene(DemScene):
    """The ``bulge`` case: an elastic dolfinx tube, the filler compressed by the piston."""

    def open(self, piston_at: float | None = None):
        if self.comm.size > 1:
            raise SceneError("the coupled bulge scene runs on one MPI rank for now (mpirun -np 1)")
        case, f = self.case, self.case.fem
        tube = case.tube
        along = f.along or max(1, round(tube.straight_length / (math.pi * tube.outer_diameter / f.around)))
        blank = Blank(tube.outer_diameter / 2 / MM, tube.wall_thickness / MM, tube.straight_length / MM,
                      around=f.around, along=along)
        steel = Steel(young=f.young_modulus / PA_PER_MPA, poisson=f.poisson_ratio,
                      yield_stress=None if f.yield_stress is None else f.yield_stress / PA_PER_MPA,
                      strength=f.swift_strength / PA_PER_MPA, exponent=f.swift_exponent)
        self.tube = Tube(TubeSetup(blank, steel, choose_model(steel, large_rotations=False)))
        self.out.mkdir(parents=True, exist_ok=True)
        self.xdmf = io.XDMFFile(self.comm, self.out / "tube.xdmf", "w")
        self.xdmf.write_mesh(self.tube.mesh)
        self.fem_time = 0.0
        self.fem_iterations = 0
        super().open(piston_at)

    def bore_mesh(self) -> TriMesh:
        """The tube's deformed inner wall, from the FEM (m)."""
        wall = self.tube.wall
        return wall_mesh(wall.points(self.tube.solid.u), wall.triangles)

    # --- increments ------------------------------------------------------------------

    def solve_increment(self, k: int, step: float) -> dict:
        """Steps 1–4 of the module docstring."""
        state = super().solve_increment(k, step)
        fem = self.solve_tube(state["walls"])
        self.swap_tube_wall(self.case.tube.straight_length - k * step)
        self.record_tube(k, fem)
        return state

    def swap_tube_wall(self, piston_at: float):
        """The FEM's deformed inner wall into LIGGGHTS. Every wall is redefined from its
        STL (see Dem.swap_mesh), so the piston's move fix goes first and the piston's STL
        is rewritten where the piston is; the next move makes a new fix."""
        if self.piston_fix:
            self.dem.lmp.command("unfix piston")
            self.piston_fix = False
        self.dem.swap_mesh("tube", self.write_walls(piston_at)["tube"])

    def solve_tube(self, walls) -> dict:
        """The tube under the wall forces of the relaxed filler."""
        t = time.perf_counter()
        wall = self.tube.wall
        tri, bary, force = wall_loads(walls, self.dem.wall_index("tube"), wall.points(self.tube.solid.u),
                                      wall.triangles)
        self.tube.set_wall_forces(tri, bary, force)
        on = walls.mesh == self.dem.wall_index("tube")
        self.loads, self.barycentric = (walls.point[on], force), bary   # what the FEM got (hoop_check, tests)
        report = self.tube.solid.newton()
        if not report.converged:
            raise SceneError(f"FEM: Newton did not converge (residual {report.residual:.3g} N after "
                             f"{report.iterations} iterations)")
        self.tube.solid.commit()
        self.fem_time += time.perf_counter() - t
        self.fem_iterations += report.iterations
        return {"forces": force, "newton_iterations": report.iterations, "time_s": time.perf_counter() - t}

    def hoop_check(self) -> dict:
        """Mid-third of the tube: the mean radial displacement of its nodes (FEM) against
        the thin-wall hoop relation u = p ri r_m / (E t), with p the wall pressure the
        FEM was loaded with there (the radial DEM wall contact forces of the last
        increment over the bore area of that band)."""
        case, tube = self.case, self.case.tube
        length = tube.straight_length
        lo, hi = length / 3, 2 * length / 3
        point, force = self.loads
        band = (point[:, 0] > lo) & (point[:, 0] < hi)
        radial = point[band, 1:] / np.linalg.norm(point[band, 1:], axis=1, keepdims=True)
        pressure = np.einsum("ij,ij->i", force[band, 1:], radial).sum() / (2 * math.pi * tube.bore_radius * (hi - lo))
        x = self.tube.X * MM
        u = self.tube.solid.u.x.array.reshape(-1, 3) * MM
        r = np.hypot(x[:, 1], x[:, 2])
        nodes = (x[:, 0] > lo) & (x[:, 0] < hi)
        ur = np.mean((u[nodes, 1] * x[nodes, 1] + u[nodes, 2] * x[nodes, 2]) / r[nodes])
        ri, t = tube.bore_radius, tube.wall_thickness
        expected = pressure * ri * (ri + t / 2) / (case.fem.young_modulus * t)
        return {"band_m": [lo, hi], "wall_pressure_Pa": pressure, "radial_displacement_m": ur,
                "hoop_relation_m": expected, "relative_error": ur / expected - 1}

    def record_tube(self, k: int, fem: dict):
        self.tube.write_fields(self.xdmf, float(k))
        self.say(f"  FEM: {fem['newton_iterations']} Newton iterations, {fem['time_s']:.2f} s, "
                 f"wall force {np.linalg.norm(fem['forces'].sum(axis=0)):.4g} N resultant")
        if self.root:
            self.history.append({"increment": k, "fem_newton_iterations": fem["newton_iterations"],
                                 "fem_time_s": fem["time_s"]}, group="fem")

    # --- finalise --------------------------------------------------------------------

    def finalise(self):
        """Plots under plots/ (forces and wall pressure profile, the mapped nodal wall
        pressure), the tube's XDMF closed, then the DEM scene's summary."""
        from orchestrator.plots import plot_compress, plot_wall_pressure

        self.xdmf.close()
        plots = self.out / "plots"
        if self.root:
            plots.mkdir(exist_ok=True)
            plot_compress(self.out / "history.h5", plots / "forces.png")
            wall = self.tube.wall
            f = self.tube.solid.point_forces.reshape(-1, 3)[wall.nodes]
            plot_wall_pressure(wall.points() * MM, f, wall.node_areas() * MM ** 2, plots / "wall_pressure.png",
                               "Wall pressure on the FEM nodes, last increment (no smoothing)")
        return super().finalise()

    def summary(self, status: str = "ok", reason: str | None = None) -> dict:
        out = super().summary(status, reason)
        tube = getattr(self, "tube", None)
        if tube is None:
            return out
        out["model"] = {**model_block(self.case), **tube.modelled,
                        "walls": "tube: the dolfinx tube's deformed inner wall (STL swapped every increment); "
                                 "bottom cap and piston rigid",
                        "plasticity": "none" if self.case.fem.yield_stress is None else tube.setup.model,
                        "coupling": "staggered, one pass per increment (no sub-iterations)"}
        out["fem_dofs"] = tube.solid.V.dofmap.index_map.size_global * 3
        out["fem_time_s"] = self.fem_time
        out["fem_newton_iterations"] = self.fem_iterations
        if status == "ok" and self.increments_done:
            out["hoop_check"] = self.hoop_check()
        return out
