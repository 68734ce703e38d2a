"""The ``settle`` and ``compress`` scenes: balls in a rigid straight tube, pushed (compress)
by a piston. The tube axis is x, gravity acts along −x, the bottom cap is at x = 0 and
the piston starts at x = straight_length. Units: SI."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from adapters.dem import WallContacts
from meshes.tube import Centreline, TriMesh, disc, tube_wall
from orchestrator.scenes.filler import FillerScene, friction_mobilisation


class CompressScene(FillerScene):
    """A rigid straight tube filled with balls, optionally compressed by a piston."""

    @property
    def driven(self) -> bool:
        return self.case.scene != "settle"

    def start(self):
        self.open()
        self.fill()
        self.settle("settle")

    def open(self, piston_at: float | None = None, point=None, restart: Path | None = None):
        """Walls (the piston at x = ``piston_at``, default the tube end) and LIGGGHTS (its
        balls those of the checkpoint ``point`` or of the LIGGGHTS ``restart`` file)."""
        self.out.mkdir(parents=True, exist_ok=True)
        walls = self.write_walls(self.case.tube.straight_length if piston_at is None else piston_at)
        smooth = self.case.tube.bore == "smooth"
        self.open_dem(walls, point, restart, bore=self.case.tube.bore_radius if smooth else None)

    def start_from(self, restart: Path, piston_at: float):
        """Instead of :meth:`initialise`: the balls of a LIGGGHTS ``restart`` file (with
        their contact histories), the piston's face at x = ``piston_at`` (m)."""
        self.open(piston_at, restart=restart)
        self.balls = self.dem.lmp.natoms

    def set_bore(self, radius: float):
        """The rigid bore's radius (m) changed at once, the balls as they are."""
        if self.case.tube.bore == "smooth":
            self.dem.set_cylinder("tube", radius, self.contact.kn)
        else:
            tube = self.case.tube
            path = self.write_meshes({"tube": tube_wall(radius, Centreline(tube.straight_length), tube.wall_segments)})
            self.dem.swap_mesh("tube", path["tube"])

    def reopen(self, point):
        self.open(self.case.tube.straight_length - self.progress.stroke, point)

    def domain(self) -> tuple[float, ...]:
        """The straight tube and a margin (m)."""
        tube = self.case.tube
        margin, ri = 2 * self.case.particles.diameter, tube.bore_radius
        return -margin, tube.straight_length + margin, -ri - margin, ri + margin, -ri - margin, ri + margin

    def write_walls(self, piston_at: float) -> dict[str, Path]:
        """Tube bore, bottom cap and piston (its face at x = ``piston_at``) as STL files;
        for a half model the caps are half discs (and the symmetry plane is added)."""
        tube = self.case.tube
        n, half = tube.wall_segments, self.case.half
        ri = tube.bore_radius
        meshes = {"tube": self.bore_mesh()} if tube.bore == "faceted" else {}
        return self.write_meshes({**meshes, "bottom": disc(ri, [0, 0, 0], [1, 0, 0], n, half),
                                  "piston": disc(ri, [piston_at, 0, 0], [-1, 0, 0], n, half)})

    def bore_mesh(self) -> TriMesh:
        """The rigid tube bore (m)."""
        tube = self.case.tube
        return tube_wall(tube.bore_radius, Centreline(tube.straight_length), tube.wall_segments)

    # --- increments ----------------------------------------------------------------

    def increment(self, k: int, stroke: float) -> dict:
        """The piston advances to ``stroke`` (m), the filler relaxes, the state is checked
        and recorded."""
        self.inject_solver_faults(k)
        self.move_piston(stroke - self.progress.stroke)
        state = self.relax(f"increment {k} (stroke {stroke * 1e3:.4g} mm)")
        self.record(stroke, state)
        return state

    def move_piston(self, distance: float, speed: float | None = None):
        """Move the piston ``distance`` (m) down the tube at ``speed`` (m/s; default load.piston_speed)."""
        dt = self.contact.timestep
        speed = self.case.load.piston_speed if speed is None else speed
        moves = max(1, round(abs(distance) / (speed * dt)))
        self.dem.translate_wall("piston", -distance / (moves * dt), moves)

    def set_piston(self, at: float):
        """The piston's face put at x = ``at`` (m) at once, the balls as they are."""
        self.dem.swap_mesh("piston", self.write_walls(at)["piston"])

    def piston_force(self, walls: WallContacts) -> float:
        """The balls' force on the piston along x (N, the modelled part)."""
        return self.dem.wall_force("piston", walls)[0]

    def record(self, stroke: float, state: dict):
        """One history row: forces of the whole tube (a half model's doubled), the wall
        pressure profile along x."""
        walls: WallContacts = state["walls"]
        tube = self.case.tube
        bins = self.case.output.profile_bins
        edges = np.linspace(0.0, tube.straight_length - stroke, bins + 1)
        on_tube = walls.mesh == self.dem.wall_index("tube")
        point, force_on_wall = walls.point[on_tube], -walls.force[on_tube]
        radial = point[:, 1:] / np.linalg.norm(point[:, 1:], axis=1, keepdims=True)
        fr = np.einsum("ij,ij->i", force_on_wall[:, 1:], radial)
        sums = np.histogram(point[:, 0], edges, weights=fr)[0]
        pressure = sums / (2 * math.pi / self.case.mirror * tube.bore_radius * np.diff(edges))
        piston = self.whole(self.dem.wall_force("piston", walls))
        bottom = self.whole(self.dem.wall_force("bottom", walls))
        axial, normal = self.whole(force_on_wall.sum(axis=0))[0], self.case.mirror * fr.sum()
        row = {"stroke": stroke, "piston_force": piston[0], "bottom_force": -bottom[0],
               "wall_axial_force": axial, "wall_normal_force": normal,
               "friction_mobilisation": friction_mobilisation(axial, normal, self.case.particles.wall_friction),
               "unbalanced_ratio": state["ratio"],
               "pair_contacts": len(state["pairs"]), "wall_contacts": len(walls),
               "wall_pressure": pressure, "bin_centres": 0.5 * (edges[1:] + edges[:-1]),
               "converged": state["converged"], **self.progress.clocks(), "dem_time_s": self.dem.run_time}
        self.say(f"  stroke {stroke * 1e3:.4f} mm: piston force {piston[0]:.4g} N, "
                 f"bottom force {-bottom[0]:.4g} N, wall mean pressure {pressure.mean():.4g} Pa, "
                 f"wall friction mobilised {100 * row['friction_mobilisation']:.3g} %")
        if self.root:
            self.history.append(row)
        self.last_row = row

    def headline(self) -> str:
        return f"piston force {self.last_row['piston_force']:.4g} N"

    def results(self) -> dict:
        row = self.last_row
        return {"stroke_m": row["stroke"], "piston_force_N": row["piston_force"], "bottom_force_N": row["bottom_force"],
                "wall_axial_force_N": row["wall_axial_force"], "wall_normal_force_N": row["wall_normal_force"],
                "wall_friction_mobilisation": row["friction_mobilisation"],
                "mean_wall_pressure_Pa": float(np.mean(row["wall_pressure"]))}

    def finish(self):
        if self.root and self.case.scene == "compress":
            from orchestrator.plots import plot_compress
            plot_compress(self.out / "history.h5", self.out / "compress.png")
