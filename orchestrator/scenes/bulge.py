"""The ``bulge`` scene: a straight elastic dolfinx tube segment, filled, the filler
compressed axially by the piston; the tube's rear end (at the bottom cap, x = 0) is held.

One increment is the staggered scheme of the paper's section 4:

1. the piston advances and LIGGGHTS relaxes the filler inside the tube's inner wall
   of the previous increment (with the accelerator if the case asks for it);
2. the wall contact forces go to the FEM wall's nodes (:mod:`adapters.fem`);
3. dolfinx solves the tube under them;
4. its deformed inner wall becomes LIGGGHTS' tube mesh for the next increment.

No sub-iterations (a weak, explicit coupling): the FEM always sees the forces of the
DEM state relaxed inside the previous wall. Units: SI.
"""
from __future__ import annotations

import math
import time

import numpy as np

from meshes.tube import TriMesh
from orchestrator import summary
from orchestrator.scenes.compress import CompressScene
from orchestrator.scenes.coupled import Coupled


class BulgeScene(Coupled, CompressScene):
    """An elastic dolfinx tube, the filler compressed by the piston."""

    loads = (np.zeros((0, 3)), np.zeros((0, 3)))     # wall contact points (m) and forces (N) the FEM got

    def open(self, piston_at: float | None = None, point=None):
        self.open_tube(point)
        super().open(piston_at, point)

    def bore_mesh(self) -> TriMesh:
        """The tube's deformed inner wall, from the FEM (m)."""
        return self.fem.wall().mesh()

    def increment(self, k: int, stroke: float) -> dict:
        """Steps 1–4 of the module docstring."""
        state = super().increment(k, stroke)
        t = time.perf_counter()
        walls = state["walls"]
        force = self.fem.set_wall_loads(walls, self.dem.wall_index("tube"))
        self.loads = walls.point[walls.mesh == self.dem.wall_index("tube")], force
        fem = {"forces": force, **self.advance_tube(None, t)}
        # Every wall is redefined from its STL (Dem.set_walls), so the piston's STL is
        # rewritten where the piston is.
        self.dem.swap_mesh("tube", self.write_walls(self.case.tube.straight_length - stroke)["tube"])
        self.record_tube(k, fem)
        return state

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        values, arrays = super().checkpoint_state()
        arrays.update({"bulge.load_points": self.loads[0], "bulge.load_forces": self.loads[1]})
        return values, arrays

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        super().restore_state(values, arrays)
        self.loads = arrays["bulge.load_points"], arrays["bulge.load_forces"]

    def hoop_check(self) -> dict:
        """Mid-third of the tube: the mean radial displacement of its nodes (FEM) against
        the thin-wall relation u = r_m (σθ − ν σx) / E, σθ = p ri / t, with p the wall
        pressure the FEM was loaded with there (the radial DEM wall contact forces of the
        last increment over the bore area of that band) and σx the band's mean axial
        stress from the same loads: the wall friction beyond each section, carried to the
        held rear end (x = 0)."""
        case, tube = self.case, self.case.tube
        length = tube.straight_length
        lo, hi = length / 3, 2 * length / 3
        point, force = self.loads
        band = (point[:, 0] > lo) & (point[:, 0] < hi)
        radial = point[band, 1:] / np.linalg.norm(point[band, 1:], axis=1, keepdims=True)
        bore_area = 2 * math.pi / case.mirror * tube.bore_radius * (hi - lo)     # of the modelled part
        pressure = np.einsum("ij,ij->i", force[band, 1:], radial).sum() / bore_area
        ur = self.fem.radial_displacement(lo, hi)
        ri, t = tube.bore_radius, tube.wall_thickness
        sections = np.linspace(lo, hi, 51)
        axial = np.array([force[point[:, 0] > xs, 0].sum() for xs in sections]).mean()
        sigma_x = axial / (2 * math.pi / case.mirror * (ri + t / 2) * t)
        expected = (pressure * ri / t - case.fem.poisson_ratio * sigma_x) * (ri + t / 2) / case.fem.young_modulus
        return {"band_m": [lo, hi], "wall_pressure_Pa": pressure, "axial_stress_Pa": sigma_x,
                "radial_displacement_m": ur, "hoop_relation_m": expected, "relative_error": ur / expected - 1}

    def finish(self):
        """Plots under plots/ (forces and wall pressure profile, the mapped nodal wall
        pressure), the tube's fields file closed."""
        from orchestrator.plots import plot_compress

        plots = self.finish_tube("Wall pressure on the FEM nodes, last increment (no smoothing)")
        if self.root:
            plot_compress(self.out / "history.h5", plots / "forces.png")

    def summary(self, status: str) -> dict:
        out = super().summary(status)
        if "fem_dofs" not in out:
            return out
        out["model"]["walls"] = summary.BULGE_WALLS
        if status == "ok" and self.progress.increments_done:
            out["hoop_check"] = self.hoop_check()
        return out
