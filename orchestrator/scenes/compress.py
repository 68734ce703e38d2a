"""The ``settle`` and ``compress`` scenes: balls in a rigid straight tube, pushed (compress)
by a piston, then (load.slide) the bore slid along past the pressed column. The tube axis
is x, gravity acts along −x, the bottom cap is at x = 0 and the piston starts at
x = straight_length. Units: SI."""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from adapters.dem import WallContacts
from meshes.tube import Centreline, TriMesh, disc, tube_wall
from orchestrator.scenes.filler import FillerScene, friction_mobilisation


SLIDE_SAMPLES = 10     # samples of the wall forces while the bore slides (load.slide)


def janssen_share(friction: float, lateral_ratio: float, length: float, diameter: float) -> float:
    """Janssen's share of the piston force a column of ``length`` in a bore of ``diameter``
    (m) passes to the wall when its friction is fully mobilised: 1 − exp(−4 μ_w K L / D),
    with K the lateral pressure ratio (wall pressure over axial stress)."""
    return 1.0 - math.exp(-4.0 * friction * lateral_ratio * length / diameter)


class CompressScene(FillerScene):
    """A rigid straight tube filled with balls, optionally compressed by a piston."""

    slid: dict | None = None     # the last sample of the bore's slide (load.slide)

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
            path = self.write_meshes({"tube": self.bore_mesh(radius)})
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

    def bore_mesh(self, radius: float | None = None) -> TriMesh:
        """The rigid tube bore (m) of ``radius`` (default tube.bore_radius), from the bottom
        cap to the tube's end; for a slide (load.slide) it starts that far below the cap."""
        tube, slide = self.case.tube, self.case.load.slide
        bore = tube_wall(tube.bore_radius if radius is None else radius, Centreline(tube.straight_length + slide),
                         tube.wall_segments)
        return TriMesh(bore.points - [slide, 0.0, 0.0], bore.triangles)

    # --- increments ----------------------------------------------------------------

    def increment(self, k: int, stroke: float) -> dict:
        """The piston advances to ``stroke`` (m), the filler relaxes, the state is checked
        and recorded."""
        self.inject_solver_faults(k)
        self.move_piston(stroke - self.progress.stroke)
        state = self.relax(f"increment {k} (stroke {stroke * 1e3:.4g} mm)")
        self.record(stroke, state)
        if self.case.load.slide > 0 and stroke == self.case.load.stroke:     # the stage ends on it exactly
            self.slide_bore(stroke)
        return state

    def slide_bore(self, stroke: float):
        """The bore slides load.slide (m) along x at load.piston_speed past the pressed
        filler, the caps still: the wall friction of a column pushed steadily along its
        tube. Sampled SLIDE_SAMPLES times while it moves (history group "slide"); the last
        sample is the results' ``slide``."""
        load, dt = self.case.load, self.contact.timestep
        steps = max(1, round(load.slide / (SLIDE_SAMPLES * load.piston_speed * dt)))
        for j in range(1, SLIDE_SAMPLES + 1):
            self.dem.translate_wall("tube", load.piston_speed, steps)
            row = self.column(stroke, self.dem.contacts()[1])
            share = janssen_share(self.case.particles.wall_friction, row["lateral_pressure_ratio"],
                                  self.case.tube.straight_length - stroke, 2 * self.case.tube.bore_radius)
            row.update(slid=j * steps * load.piston_speed * dt, janssen_share=share,
                       wall_share=-row["wall_axial_force"] / row["piston_force"])
            self.say(f"  slide {row['slid'] * 1e3:.3g} mm: piston force {row['piston_force']:.4g} N, the wall "
                     f"carries {100 * row['wall_share']:.3g} % of it (Janssen {100 * share:.3g} %), friction "
                     f"mobilised {100 * row['friction_mobilisation']:.3g} %")
            if self.root:
                self.history.append(row, group="slide")
        self.slid = row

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

    def column(self, stroke: float, walls: WallContacts) -> dict:
        """The filler column's forces on its walls at ``stroke`` (m): the whole tube's (a
        half model's doubled; N), the bore's normal pressure binned along x (Pa), the
        friction mobilisation and the lateral pressure ratio K, the bore's mean pressure
        over the column's mean axial stress (piston and bottom forces averaged)."""
        tube = self.case.tube
        bins = self.case.output.profile_bins
        length = tube.straight_length - stroke
        edges = np.linspace(0.0, length, bins + 1)
        on_tube = walls.mesh == self.dem.wall_index("tube")
        point, force_on_wall = walls.point[on_tube], -walls.force[on_tube]
        radial = point[:, 1:] / np.linalg.norm(point[:, 1:], axis=1, keepdims=True)
        fr = np.einsum("ij,ij->i", force_on_wall[:, 1:], radial)
        sums = np.histogram(point[:, 0], edges, weights=fr)[0]
        pressure = sums / (2 * math.pi / self.case.mirror * tube.bore_radius * np.diff(edges))
        piston = self.whole(self.dem.wall_force("piston", walls))[0]
        bottom = -self.whole(self.dem.wall_force("bottom", walls))[0]
        axial, normal = self.whole(force_on_wall.sum(axis=0))[0], self.case.mirror * fr.sum()
        r = tube.bore_radius
        axial_stress = 0.5 * (piston + bottom) / (math.pi * r ** 2)
        return {"stroke": stroke, "piston_force": piston, "bottom_force": bottom,
                "wall_axial_force": axial, "wall_normal_force": normal,
                "friction_mobilisation": friction_mobilisation(axial, normal, self.case.particles.wall_friction),
                "lateral_pressure_ratio": normal / (2 * math.pi * r * length) / axial_stress if axial_stress > 0
                else math.nan,
                "wall_pressure": pressure, "bin_centres": 0.5 * (edges[1:] + edges[:-1])}

    def record(self, stroke: float, state: dict):
        """One history row: the column's forces (:meth:`column`), the state's measures."""
        walls: WallContacts = state["walls"]
        row = {**self.column(stroke, walls), "unbalanced_ratio": state["ratio"],
               "pair_contacts": len(state["pairs"]), "wall_contacts": len(walls),
               "converged": state["converged"], **self.progress.clocks(), "dem_time_s": self.dem.run_time}
        self.say(f"  stroke {stroke * 1e3:.4f} mm: piston force {row['piston_force']:.4g} N, "
                 f"bottom force {row['bottom_force']:.4g} N, wall mean pressure {row['wall_pressure'].mean():.4g} Pa, "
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
                "mean_wall_pressure_Pa": float(np.mean(row["wall_pressure"])),
                "lateral_pressure_ratio": row["lateral_pressure_ratio"],
                **({"slide": {"slide_m": self.slid["slid"], "piston_force_N": self.slid["piston_force"],
                              "wall_share": self.slid["wall_share"], "janssen_share": self.slid["janssen_share"],
                              "wall_friction_mobilisation": self.slid["friction_mobilisation"],
                              "lateral_pressure_ratio": self.slid["lateral_pressure_ratio"]}}
                   if self.slid is not None else {})}

    def finish(self):
        if self.root and self.case.scene == "compress":
            from orchestrator.plots import plot_compress
            plot_compress(self.out / "history.h5", self.out / "compress.png", slide=self.slid is not None)
