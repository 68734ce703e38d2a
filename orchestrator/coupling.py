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
from dataclasses import fields
from functools import cached_property
from pathlib import Path

import numpy as np
from dolfinx import io

from adapters.dem import SYMMETRY_WALL, WallContacts
from adapters.transfer import MM, ring_layout, section_frames, transport, wall_loads, wall_mesh
from fem.die import Die
from fem.material import Steel, choose_model
from fem.tube import Tube, TubeSetup
from meshes.blank import Blank
from meshes.tube import Centreline, TriMesh, disc
from orchestrator.energy import JOULE_PER_NMM, balance, contact_energy, kinetic_energy
from orchestrator.scenes import DemScene, Divergence, SceneError, model_block

PA_PER_MPA = 1e6
PRECOMPRESS_STEPS = 20
ASYMMETRY = 0.5         # x wall thickness: a full model's wall further from its mirror image broke the symmetry


def passed_limits(limits, thickness_mm: float, row: dict) -> list[tuple[str, str]]:
    """The case's [limits] (orchestrator.case.Limits) that an elbow history row passes:
    (name, cause) pairs, the wall thickness in mm."""
    at = f"at stroke {row['stroke'] * 1e3:.3g} mm"
    energy = row["energy_relative_residual"]
    checks = [
        ("wrinkle", row["wrinkle_mm"] > limits.wrinkle * thickness_mm,
         f"wrinkling onset {at}: wrinkle indicator {row['wrinkle_mm']:.3g} mm > limits.wrinkle "
         f"{limits.wrinkle:g} x t"),
        ("die_penetration", row["max_die_penetration_mm"] > limits.die_penetration * thickness_mm,
         f"die penetration above tolerance {at}: {row['max_die_penetration_mm']:.3g} mm > "
         f"limits.die_penetration {limits.die_penetration:g} x t"),
        ("energy_residual", not abs(energy) <= limits.energy_residual,
         f"energy balance residual above bound {at}: {100 * energy:.3g} % of the punch work > "
         f"limits.energy_residual {100 * limits.energy_residual:g} %")]
    return [(name, cause) for name, passed, cause in checks if passed]


class CoupledScene(DemScene):
    """The dolfinx tube beside LIGGGHTS' filler: what the bulge and elbow scenes share."""

    checkpointed = True
    outputs = DemScene.outputs + ("tube.xdmf", "tube.h5")

    def tube_setup(self) -> TubeSetup:
        """The FEM tube of this scene (mm, N, MPa)."""
        raise NotImplementedError

    def blank(self) -> Blank:
        f, tube = self.case.fem, self.case.tube
        return Blank(tube.outer_diameter / 2 / MM, tube.wall_thickness / MM, tube.straight_length / MM,
                     around=f.around, along=self.case.fem_along, half=self.case.half)

    def steel(self) -> Steel:
        f = self.case.fem
        return Steel(young=f.young_modulus / PA_PER_MPA, poisson=f.poisson_ratio,
                     yield_stress=None if f.yield_stress is None else f.yield_stress / PA_PER_MPA,
                     strength=f.swift_strength / PA_PER_MPA, exponent=f.swift_exponent)

    def open(self, piston_at: float | None = None, point=None):
        self.tube = Tube(self.tube_setup())
        self.out.mkdir(parents=True, exist_ok=True)
        if point is None:
            self.xdmf = io.XDMFFile(self.comm, self.out / "tube.xdmf", "w")
            self.xdmf.write_mesh(self.tube.mesh)
        else:
            self.tube.restart({k[4:]: v for k, v in point.arrays.items() if k.startswith("fem.")})
            self.xdmf = io.XDMFFile(self.comm, self.out / "tube.xdmf", "a")
        super().open(piston_at, point)

    fem_time = 0.0
    fem_iterations = 0

    def increment_done(self, k: int):
        """As DemScene's, the tube's XDMF closed for the checkpoint's copy and reopened."""
        self.xdmf.close()
        super().increment_done(k)
        self.xdmf = io.XDMFFile(self.comm, self.out / "tube.xdmf", "a")

    def close(self):
        self.xdmf.close()
        super().close()

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        values, arrays = super().checkpoint_state()
        values.update(fem_time=self.fem_time, fem_iterations=self.fem_iterations)
        arrays.update({f"fem.{k}": v for k, v in self.tube.checkpoint().items()})
        return values, arrays

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        super().restore_state(values, arrays)
        self.fem_time, self.fem_iterations = values["fem_time"], values["fem_iterations"]

    def wall_points(self) -> np.ndarray:
        """The FEM inner wall's nodes now (mm)."""
        return self.tube.wall.points(self.tube.solid.u)

    def bore_mesh(self) -> TriMesh:
        """The tube's deformed inner wall, from the FEM (m)."""
        return wall_mesh(self.wall_points(), self.tube.wall.triangles)

    def load_tube(self, walls):
        """The wall contact forces of a DEM state onto the FEM wall's nodes (dead loads)."""
        wall = self.tube.wall
        tri, bary, force = wall_loads(walls, self.dem.wall_index("tube"), self.wall_points(), wall.triangles)
        self.tube.set_wall_forces(tri, bary, force)
        on = walls.mesh == self.dem.wall_index("tube")
        self.loads, self.barycentric = (walls.point[on], force), bary   # what the FEM got (hoop_check, tests)
        return force

    def advance_tube(self, stroke: float, t0: float) -> dict:
        """The FEM increment to ``stroke`` (mm) under the loads set, begun at ``t0``
        (perf_counter); its counts and time, or a Divergence with its last residuals."""
        if self.faults.due("fem", self.increments_done + 1):
            self.tube.loads[:] = np.nan
        inc = self.tube.advance(stroke)
        if not inc.converged:
            last = inc.reports[-1] if inc.reports else None
            history = "" if last is None else \
                f"; last attempt's residuals (N): {', '.join(f'{r:.3g}' for r in last.history)}"
            raise Divergence("FEM Newton did not converge",
                             f"the increment to stroke {stroke:.3f} mm ({inc.cutbacks} FEM cutbacks, stopped at "
                             f"{inc.stroke:.3f} mm){history}")
        if not np.isfinite(self.tube.solid.u.x.array).all():
            raise Divergence("non-finite state", f"NaN or Inf in the tube's displacement at stroke {stroke:.3f} mm")
        dt = time.perf_counter() - t0
        self.fem_time += dt
        self.fem_iterations += inc.newton_iterations
        return {"newton_iterations": inc.newton_iterations, "cutbacks": inc.cutbacks, "time_s": dt}

    def record_tube(self, k: int, fem: dict):
        self.tube.write_fields(self.xdmf, float(k))
        self.say(f"  FEM: {fem['newton_iterations']} Newton iterations, {fem['time_s']:.2f} s, "
                 f"wall force {np.linalg.norm(fem['forces'].sum(axis=0)):.4g} N resultant")
        if self.root:
            self.history.append({"increment": k, "fem_newton_iterations": fem["newton_iterations"],
                                 "fem_time_s": fem["time_s"]}, group="fem")

    def finalise_tube(self, title: str) -> Path:
        """Close the tube's XDMF; plot the mapped nodal wall pressure of the last
        increment into plots/wall_pressure.png. Returns the plots folder."""
        from orchestrator.plots import plot_wall_pressure

        self.xdmf.close()
        plots = self.out / "plots"
        wall = self.tube.wall
        f = wall.gather(self.tube.nodal_loads().reshape(-1, 3))      # collective
        if self.root:
            plots.mkdir(exist_ok=True)
            plot_wall_pressure(wall.points() * MM, f, wall.node_areas() * MM ** 2, plots / "wall_pressure.png", title)
        return plots

    def summary(self, status: str = "ok", reason: str | None = None) -> dict:
        out = super().summary(status, reason)
        tube = getattr(self, "tube", None)
        if tube is None:
            return out
        out["model"] = {**model_block(self.case), **tube.modelled,
                        "plasticity": "none" if self.case.fem.yield_stress is None else tube.setup.model,
                        "coupling": "staggered, one pass per increment (no sub-iterations)"}
        out["fem_dofs"] = tube.solid.V.dofmap.index_map.size_global * 3
        out["fem_time_s"] = self.fem_time
        out["fem_newton_iterations"] = self.fem_iterations
        return out


class BulgeScene(CoupledScene):
    """The ``bulge`` case: an elastic dolfinx tube, the filler compressed by the piston."""

    loads = (np.zeros((0, 3)), np.zeros((0, 3)))     # wall contact points (m) and forces (N) the FEM got

    def tube_setup(self) -> TubeSetup:
        steel = self.steel()
        return TubeSetup(self.blank(), steel, choose_model(steel, large_rotations=False))

    # --- increments ------------------------------------------------------------------

    def solve_increment(self, k: int, stroke: float) -> dict:
        """Steps 1–4 of the module docstring."""
        state = super().solve_increment(k, stroke)
        fem = self.solve_tube(state["walls"])
        self.swap_tube_wall(self.case.tube.straight_length - stroke)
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

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        values, arrays = super().checkpoint_state()
        arrays.update({"bulge.load_points": self.loads[0], "bulge.load_forces": self.loads[1]})
        return values, arrays

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        super().restore_state(values, arrays)
        self.loads = arrays["bulge.load_points"], arrays["bulge.load_forces"]

    def solve_tube(self, walls) -> dict:
        """The tube under the wall forces of the relaxed filler."""
        t = time.perf_counter()
        force = self.load_tube(walls)
        return {"forces": force, **self.advance_tube(self.tube.stroke, t)}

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
        owned = self.tube.solid.V.dofmap.index_map.size_local     # the nodes this rank owns
        x = self.tube.X[:owned] * MM
        u = self.tube.solid.u.x.array.reshape(-1, 3)[:owned] * MM
        r = np.hypot(x[:, 1], x[:, 2])
        nodes = (x[:, 0] > lo) & (x[:, 0] < hi)
        local = np.sum((u[nodes, 1] * x[nodes, 1] + u[nodes, 2] * x[nodes, 2]) / r[nodes])
        ur = self.comm.allreduce(local) / self.comm.allreduce(int(nodes.sum()))
        ri, t = tube.bore_radius, tube.wall_thickness
        sections = np.linspace(lo, hi, 51)
        axial = np.array([force[point[:, 0] > xs, 0].sum() for xs in sections]).mean()
        sigma_x = axial / (2 * math.pi / case.mirror * (ri + t / 2) * t)
        expected = (pressure * ri / t - case.fem.poisson_ratio * sigma_x) * (ri + t / 2) / case.fem.young_modulus
        return {"band_m": [lo, hi], "wall_pressure_Pa": pressure, "axial_stress_Pa": sigma_x,
                "radial_displacement_m": ur, "hoop_relation_m": expected, "relative_error": ur / expected - 1}

    # --- finalise --------------------------------------------------------------------

    def finalise(self):
        """Plots under plots/ (forces and wall pressure profile, the mapped nodal wall
        pressure), the tube's XDMF closed, then the DEM scene's summary."""
        from orchestrator.plots import plot_compress

        plots = self.finalise_tube("Wall pressure on the FEM nodes, last increment (no smoothing)")
        if self.root:
            plot_compress(self.out / "history.h5", plots / "forces.png")
        return super().finalise()

    def summary(self, status: str = "ok", reason: str | None = None) -> dict:
        out = super().summary(status, reason)
        if "fem_dofs" not in out:
            return out
        out["model"]["walls"] = ("tube: the dolfinx tube's deformed inner wall (STL swapped every increment); "
                                 "bottom cap and piston rigid")
        if status == "ok" and self.increments_done:
            out["hoop_check"] = self.hoop_check()
        return out


class ElbowScene(CoupledScene):
    """The ``elbow`` case: push-bending. The blank lies in the die's entry straight, its
    front end at the start of the bend; the punch pushes its rear end along +x by the
    stroke. The filler is closed in by two rigid plugs: the punch face at the rear end
    and a plug fixed to the front end (its filler force goes to the front face's nodes
    as a rigid plug's would: same resultant and moment, :func:`fem.transfer.plug_loads`).

    One increment, in the issue's order: the FEM with the filler forces of the previous
    DEM state → the balls carried with the tube's sections while LIGGGHTS' walls follow
    the new FEM wall in steps of at most load.follow_fraction ball diameters → LIGGGHTS
    relaxes (with the accelerator if asked) → the filler forces for the next increment.
    Forming force = the FEM punch force on the tube + the filler's force on the punch face.
    """

    def tube_setup(self) -> TubeSetup:
        case, tube, die = self.case, self.case.tube, self.case.die
        steel = self.steel()
        per_mm3 = MM ** 3    # (N/m³) → (N/mm³)
        return TubeSetup(self.blank(), steel, choose_model(steel, large_rotations=True),
                         die=Die(self.line, radius=(tube.outer_diameter / 2 + die.clearance) / MM,
                                 friction=die.friction, penalty=die.penalty * per_mm3),
                         foundation=case.fem.filler_stiffness * per_mm3, front_plug=die.leading_plug / MM)

    plugs = None
    plug_offset = 0.0     # m: the punch face this far into the tube from its rear end
    follow_updates = 0    # wall updates so far
    precompression = None
    account = None        # the filler's side of orchestrator.energy's account (J, N)
    limits_passed: dict = {}   # limits.warn_only: name → the cause at its first passage (replaced, never mutated)

    def open(self, piston_at: float | None = None, point=None):
        tube, die = self.case.tube, self.case.die
        self.line = Centreline(tube.straight_length / MM, tube.bend_radius / MM, tube.bend_angle,
                               die.exit_length / MM)     # the die's centreline (mm)
        super().open(piston_at, point)

    def domain(self) -> tuple[float, ...]:
        """LIGGGHTS' box: around the die's bore from the blank's rear end to where the
        front end is at full stroke (m)."""
        tube, p = self.case.tube, self.case.particles
        axis = self.line.at(np.linspace(0.0, tube.straight_length + self.case.load.stroke, 400) / MM) * MM
        margin = tube.outer_diameter / 2 + 2 * p.diameter
        lo, hi = axis.min(axis=0) - margin, axis.max(axis=0) + margin
        return lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]

    # --- the tube's sections and the plugs ------------------------------------------

    @cached_property
    def rings(self) -> np.ndarray:
        """The inner wall's nodes as rings (stations, around), see ring_layout; a half
        model's rings are half rings, angles 0 to π."""
        return ring_layout(self.tube.wall.points(), half=self.case.half)

    def ring_points(self, points: np.ndarray) -> np.ndarray:
        """Whole rings (stations, around, 3) of the wall nodes ``points`` (n, 3), in
        angle order from +y: a half model's half rings completed by their mirror images
        in z = 0 (the cut's nodes once)."""
        rings = points[self.rings]
        if not self.case.half:
            return rings
        return np.concatenate([rings, rings[:, -2:0:-1] * [1.0, 1.0, -1.0]], axis=1)

    @cached_property
    def ring_angle(self) -> np.ndarray:
        """Angle of each position of :meth:`ring_points` about the blank's axis (rad; 0 is
        +y, the bend's inside)."""
        first = self.ring_points(self.tube.wall.points())[0]
        return np.arctan2(first[:, 2], first[:, 1])

    @cached_property
    def mirror(self) -> np.ndarray:
        """Index of each position's mirror partner in the bend plane (angle −a for a)."""
        a = self.ring_angle
        return np.abs(np.angle(np.exp(1j * (a[:, None] + a[None, :])))).argmin(axis=1)

    def frames(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Section centres (m) and frames of the wall nodes ``points`` (mm)."""
        c, R = section_frames(self.ring_points(points), self.ring_angle)
        return c * MM, R

    def write_walls(self, piston_at: float | None = None, points: np.ndarray | None = None) -> dict[str, Path]:
        """The FEM inner wall (``points`` in mm, default now) and the two plugs: discs
        at the end rings' centres, across their sections."""
        points = self.wall_points() if points is None else points
        half = self.case.half
        if self.plugs is None:
            n, ri = self.case.tube.wall_segments, self.case.tube.bore_radius
            self.plugs = disc(ri, [0, 0, 0], [1, 0, 0], n, half), disc(ri, [0, 0, 0], [-1, 0, 0], n, half)
        c, R = self.frames(points)
        meshes = {"tube": wall_mesh(points, self.tube.wall.triangles),
                  "punch": TriMesh(c[0] + self.plug_offset * R[0][:, 0] + self.plugs[0].points @ R[0].T,
                                   self.plugs[0].triangles),
                  "front": TriMesh(c[-1] + self.plugs[1].points @ R[-1].T, self.plugs[1].triangles)}
        if half:
            meshes[SYMMETRY_WALL] = self.symmetry_plane()
        return self.write_meshes(meshes)

    # --- lifecycle --------------------------------------------------------------------

    def start(self):
        super().start()
        self.precompress()
        state = self.measure()
        self.walls = state["walls"]
        self.load_filler(self.walls)
        if self.precompression is not None:
            state = self.preload_tube()
            self.precompression["tube_preloaded"] = True
        self.account = {"filler_initial": self.filler_energy(state)[0], "punch_face_force": self.punch_push(self.walls),
                        "punch_face_work": 0.0, "wall_work": 0.0,
                        "tube_initial": self.tube_energy()}
        self.say(f"elbow: {self.dem.lmp.natoms} balls, FEM {self.tube.solid.V.dofmap.index_map.size_global * 3} "
                 f"dofs, filler weight {self.filler_weight():.3g} N (gravity "
                 f"{'on' if self.case.dem.gravity > 0 else 'off'})")

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """Besides the scene's: the punch face's offset, the counts, the last history row
        and the filler forces the next FEM increment is loaded with."""
        values, arrays = super().checkpoint_state()
        values.update(plug_offset=self.plug_offset, follow_updates=self.follow_updates,
                      precompression=self.precompression, account=self.account, limits_passed=self.limits_passed)
        arrays.update({f"walls.{f.name}": getattr(self.walls, f.name) for f in fields(WallContacts)})
        return values, arrays

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        super().restore_state(values, arrays)
        self.plug_offset, self.follow_updates = values["plug_offset"], values["follow_updates"]
        self.precompression, self.account = values["precompression"], values["account"]
        self.limits_passed = values["limits_passed"]
        self.walls = WallContacts(**{f.name: arrays[f"walls.{f.name}"] for f in fields(WallContacts)})

    def precompress(self):
        """Push the punch face into the tube until the filler's axial stress on it is
        load.filler_pressure (±5 %), as the filler is pressed before bending. Steps on
        the measured stiffness of the column, each at most load.follow_fraction ball
        diameters per wall update, then a settle."""
        load, p = self.case.load, self.case.particles
        target = load.filler_pressure * math.pi * self.case.tube.bore_radius ** 2
        if target <= 0:
            return
        force, stiffness = self.punch_push(self.measure()["walls"]), None
        for _ in range(PRECOMPRESS_STEPS):
            if abs(force - target) <= 0.05 * target:
                break
            step = 0.5 * p.diameter if stiffness is None else (target - force) / stiffness
            step = float(np.clip(step, -0.5 * p.diameter, 0.5 * p.diameter))
            moves = max(1, math.ceil(abs(step) / (load.follow_fraction * p.diameter)))
            for _ in range(moves):
                self.plug_offset += step / moves
                self.dem.set_walls(self.write_walls())
                self.dem.run(load.follow_steps)
            new = self.punch_push(self.settle("precompress")["walls"])
            if new > force and force > 0:
                stiffness = (new - force) / step
            force = new
            self.say(f"precompress: punch face {self.plug_offset * 1e3:.3f} mm into the tube, filler force "
                     f"{force:.4g} N (target {target:.4g} N)")
        self.precompression = {"offset_m": self.plug_offset, "force_N": force, "target_N": target}

    def preload_tube(self) -> dict:
        """The pressed filler's forces on the tube before the punch moves (an FEM step at
        stroke 0), the balls carried with the wall and relaxed again: the state bending
        starts from, so that the first increment's loads do not rise from nothing."""
        before = self.wall_points()
        self.advance_tube(self.tube.stroke, time.perf_counter())
        self.follow_tube(before, self.wall_points())
        state = self.settle("precompress: the tube under the filler")
        self.walls = state["walls"]
        self.load_filler(self.walls)
        return state

    def punch_push(self, walls) -> float:
        """The punch face's force on the filler along the punch axis (N, whole tube)."""
        return -self.whole(self.dem.wall_force("punch", walls))[0]

    def filler_weight(self) -> float:
        p = self.case.particles
        return self.case.mirror * self.dem.lmp.natoms * p.mass * 9.81

    def solve_increment(self, k: int, stroke: float) -> dict:
        """Increment k to the punch stroke ``stroke`` (m), in the order of the class
        docstring; the relaxed state checked (DemScene.check)."""
        load = self.case.load
        self.inject_solver_faults(k)
        before, u, start = self.wall_points(), self.tube.solid.u.x.array.copy(), self.tube.stroke * MM
        fem = self.solve_tube(stroke)
        self.follow_tube(before, self.wall_points())
        label = f"increment {k} (stroke {stroke * 1e3:.4g} mm)"
        state = self.settle(label, min_time=load.relax_time, max_time=max(load.relax_time, self.case.dem.max_settle_time))
        self.check(label, state)
        self.walls = state["walls"]
        fem["forces"] = self.load_filler(self.walls)
        self.account_filler(start, stroke, u)
        self.record_tube(k, fem)
        row = self.record_elbow(k, stroke, state, fem)
        self.check_limits(row)
        return row

    def check_limits(self, row: dict):
        """Stop the run (a SceneError naming the cause) where the increment just recorded
        passed one of the case's [limits]: no smaller increment undoes those. A limit in
        limits.warn_only gives a warning instead; its first passage goes to the summary."""
        limits = self.case.limits
        for name, cause in passed_limits(limits, self.case.tube.wall_thickness / MM, row):
            if name not in limits.warn_only:
                raise SceneError(cause)
            self.say(f"  warning: {cause} (limits.warn_only: the run goes on)")
            self.limits_passed = {name: cause, **self.limits_passed}

    def solve_tube(self, stroke: float) -> dict:
        """The FEM increment to ``stroke`` (m) under the last DEM state's filler forces
        (set by :meth:`load_filler`)."""
        return self.advance_tube(stroke / MM, time.perf_counter())

    def load_filler(self, walls) -> np.ndarray:
        """The filler forces of a relaxed DEM state onto the FEM, the loads of the next
        increment: the tube wall's contacts onto its nodes, the front plug's onto the
        front face. Returns the wall contact forces (k, 3) N."""
        force = self.load_tube(walls)
        self.load_front_plug(walls)
        return force

    def account_filler(self, start: float, stroke: float, u: np.ndarray):
        """The work done on the filler over the increment from ``start`` to ``stroke`` (m): the punch
        face's (trapezoid on its force) and the tube wall's, moved from FEM displacement
        ``u`` (mm) to the present one, against the nodal filler forces of the last and the
        new DEM state (orchestrator.energy)."""
        a, tube = self.account, self.tube
        push = self.punch_push(self.walls)
        a["punch_face_work"] += 0.5 * (a["punch_face_force"] + push) * (stroke - start)
        a["punch_face_force"] = push
        a["wall_work"] -= self.case.mirror * JOULE_PER_NMM * tube.nodal_work(
            0.5 * (tube.solid.point_forces + tube.loads), tube.solid.u.x.array - u)

    def filler_energy(self, state: dict) -> tuple[float, float]:
        """Spring energy of the filler's contacts and its kinetic energy (J, whole tube)."""
        p, pairs, walls = self.case.particles, state["pairs"], state["walls"]
        springs = contact_energy(np.r_[pairs.overlap, walls.overlap], np.r_[pairs.force_normal, walls.force_normal],
                                 np.r_[pairs.force_tangential, walls.force_tangential], p.kt)
        dem = self.dem
        kinetic = kinetic_energy(dem.masses(), dem.velocities(), dem.radii(), dem.angular_velocities())
        return self.case.mirror * springs, self.case.mirror * kinetic

    def tube_energy(self) -> dict:
        """The tube's account (:meth:`fem.tube.Tube.energy`) in J, whole tube."""
        return {k: self.case.mirror * JOULE_PER_NMM * v for k, v in self.tube.energy().items()}

    def energy_balance(self, state: dict) -> dict:
        """orchestrator.energy's account since bending began (J, whole tube)."""
        a = self.account
        tube = {k: v - a["tube_initial"][k] for k, v in self.tube_energy().items()}
        springs, kinetic = self.filler_energy(state)
        return balance(tube, a["punch_face_work"], a["wall_work"], springs - a["filler_initial"], kinetic)

    def load_front_plug(self, walls):
        """The filler's force on the front plug onto the front face's nodes (rigid plug)."""
        on = walls.mesh == self.dem.wall_index("front")
        c, _ = self.frames(self.wall_points())
        force = -walls.force[on]
        moment = np.cross((walls.point[on] - c[-1]) / MM, force).sum(axis=0)
        self.tube.add_front_forces(c[-1] / MM, force.sum(axis=0), moment)

    def follow_tube(self, before: np.ndarray, after: np.ndarray):
        """Carry the balls with the tube's sections from wall nodes ``before`` to ``after``
        (mm), in steps of at most load.follow_fraction ball diameters, LIGGGHTS' walls
        moved with them and load.follow_steps time steps after each."""
        load, d = self.case.load, self.case.particles.diameter
        x = self.dem.positions()
        frames = self.frames(before)
        move = np.linalg.norm(transport(x, frames, self.frames(after)) - x, axis=1).max()
        steps = max(1, math.ceil(move / (load.follow_fraction * d)))
        for j in range(1, steps + 1):
            points = before + (after - before) * (j / steps)
            new = self.frames(points)
            self.dem.set_positions(transport(self.dem.positions(), frames, new))
            self.dem.set_velocities(np.zeros_like(x))
            self.dem.set_walls(self.write_walls(points=points))
            self.dem.run(load.follow_steps)
            frames = new
        self.follow_updates += steps

    # --- results ------------------------------------------------------------------------

    def shape(self) -> dict:
        """Per ring of the inner wall (reference position along the blank, mm): ovality,
        max − min over the ring's diameters (node to opposite node) of D / D_reference
        (so the polygonal mesh reads 0 when round); the wall thickness ratio t / t0 (min,
        max); the inner-arc line's distance from the die centreline (mm; r_i when the
        wall is undisturbed). Wrinkling indicator: the largest second difference of that
        distance over the rings in the bend (mm). Asymmetry: the largest distance of a node
        from its mirror partner's image in the bend plane z = 0 (mm; 0 in a half model,
        whose rings are mirrored: a full model that breaks that symmetry is one a half model
        cannot follow)."""
        points, reference = self.wall_points(), self.tube.wall.points()
        rings = self.ring_points(points)
        half = len(self.ring_angle) // 2

        def diameters(r):
            return np.linalg.norm(r[:, :half] - r[:, half:], axis=2)
        relative = diameters(rings) / diameters(self.ring_points(reference))
        ratio = (self.tube.wall_thickness_at_wall() / self.tube.setup.blank.thickness)[self.rings]
        t_min, t_max = np.nanmin(ratio, axis=1), np.nanmax(ratio, axis=1)
        inner = rings[:, np.argmin(np.abs(self.ring_angle))]   # angle 0: +y, the bend's inside
        distance = self.tube.setup.die.distance_numpy(inner)
        in_bend = (inner[:, 0] > self.line.straight_length)[1:-1]
        second = np.abs(distance[1:-1] - 0.5 * (distance[:-2] + distance[2:]))
        return {"position_mm": reference[self.rings[:, 0], 0],
                "ovality": relative.max(axis=1) - relative.min(axis=1),
                "thickness_min": t_min, "thickness_max": t_max, "inner_arc_distance_mm": distance,
                "wrinkle_mm": float(second[in_bend].max()) if in_bend.any() else 0.0,
                "asymmetry_mm": float(np.linalg.norm(rings - rings[:, self.mirror] * [1.0, 1.0, -1.0],
                                                     axis=2).max())}

    def bend_angle(self) -> float:
        """Rotation of the front ring's tangent from the entry axis (deg)."""
        _, R = self.frames(self.wall_points())
        return math.degrees(math.acos(np.clip(R[-1][0, 0], -1.0, 1.0)))

    def record_elbow(self, k: int, stroke: float, state: dict, fem: dict) -> dict:
        walls = state["walls"]
        filler_push = self.punch_push(walls)
        tube_punch = self.case.mirror * self.tube.forming_force()
        forming = tube_punch + filler_push
        shape = self.shape()
        die = self.whole(self.tube.die_reaction())
        foundation = self.whole(self.tube.foundation_force())
        on = walls.mesh == self.dem.wall_index("tube")
        energy = self.energy_balance(state)
        radius = self.case.particles.diameter / 2
        row = {"stroke": stroke, "piston_force": forming, "tube_punch_force": tube_punch,
               "filler_punch_force": filler_push, "die_reaction": die,
               "leading_plug_force": self.whole(self.tube.plug_reaction()),
               "foundation_force": np.linalg.norm(foundation),
               "wall_force": np.linalg.norm(self.whole(walls.force[on].sum(axis=0))),
               "bend_angle_deg": self.bend_angle(), "max_ovality": shape["ovality"].max(),
               "min_thickness_ratio": shape["thickness_min"].min(),
               "max_thickness_ratio": shape["thickness_max"].max(), "wrinkle_mm": shape["wrinkle_mm"],
               "asymmetry_mm": shape["asymmetry_mm"], "ovality": shape["ovality"],
               "thickness_min": shape["thickness_min"], "thickness_max": shape["thickness_max"],
               "inner_arc_distance_mm": shape["inner_arc_distance_mm"],
               "unbalanced_ratio": state["ratio"], "pair_contacts": len(state["pairs"]),
               "wall_contacts": len(walls), "converged": state["converged"],
               "fem_newton_iterations": fem["newton_iterations"], "fem_cutbacks": fem["cutbacks"],
               "max_die_penetration_mm": self.tube.max_penetration(),
               "max_overlap_ratio": float(np.r_[state["pairs"].overlap, walls.overlap, 0.0].max() / radius),
               **{f"energy_{k}": v for k, v in energy.items()},
               **self.clocks(), "dem_time_s": self.dem.run_time, "fem_time_s": self.fem_time}
        if self.symmetry_broken(row):
            self.say(f"  warning: {self.symmetry_check(row)}")
        self.say(f"  stroke {stroke * 1e3:.2f} mm, bend {row['bend_angle_deg']:.1f} deg: forming force "
                 f"{forming:.4g} N (tube {tube_punch:.4g} N + filler {row['filler_punch_force']:.4g} N), "
                 f"ovality {row['max_ovality']:.3g}, t/t0 {row['min_thickness_ratio']:.3f}–"
                 f"{row['max_thickness_ratio']:.3f}, ratio {state['ratio']:.2e}, energy residual "
                 f"{100 * energy['relative_residual']:.2f} % of the punch work {energy['punch_work_J']:.4g} J")
        if self.root:
            self.history.append(row, position_mm=shape["position_mm"])
        self.last_row = row
        load = self.case.load
        if k % (self.case.output.snapshot_every or load.increments) == 0 or stroke >= load.stroke:
            self.write_particles(k, state)
        return row

    def symmetry_broken(self, row: dict) -> bool:
        """Whether the increment's wall is further than ASYMMETRY t from its mirror image."""
        return row["asymmetry_mm"] > ASYMMETRY * self.tube.setup.blank.thickness

    def symmetry_check(self, row: dict) -> str:
        """What the increment's shape says of the bend-plane symmetry a half model assumes."""
        if self.case.half:
            return "half model: symmetric by construction (not measured)"
        at = (f"the wall up to {row['asymmetry_mm']:.3g} mm from its mirror image in the bend plane at stroke "
              f"{row['stroke'] * 1e3:.3g} mm")
        limit = f"{ASYMMETRY:g} x the wall thickness"
        if self.symmetry_broken(row):
            return f"broken: {at}, above {limit}; a half model cannot show this deformation"
        return f"held: {at}, within {limit}"

    def write_particles(self, k: int, state: dict):
        """Balls and the pair contact-force network as VTK (ParaView)."""
        from orchestrator.vtk import write_network, write_particles

        balls = self.dem.positions(), self.dem.radii(), self.dem.net_forces()    # collective
        if not self.root:
            return
        folder = self.out / "particles"
        folder.mkdir(exist_ok=True)
        write_particles(folder / f"balls_{k:04d}.vtk", *balls)
        pairs = state["pairs"]
        write_network(folder / f"network_{k:04d}.vtk", pairs.xi, pairs.xj, pairs.force)

    # --- finalise ----------------------------------------------------------------------

    def finalise(self):
        from orchestrator.plots import plot_elbow

        plots = self.finalise_tube("Filler pressure on the FEM nodes (reference positions), last increment, "
                                   "no smoothing")
        if self.root:
            plot_elbow(self.out / "history.h5", plots)
        return super().finalise()

    def summary(self, status: str = "ok", reason: str | None = None) -> dict:
        out = super().summary(status, reason)
        if "fem_dofs" not in out:
            return out
        case = self.case
        out["model"]["walls"] = ("tube: the dolfinx tube's deformed inner wall (STL swapped at every wall "
                                 "update); punch face and front plug rigid, across the end sections")
        out["model"]["gravity_test"] = (f"filler weight {self.filler_weight():.3g} N; gravity "
                                        f"{'on' if case.dem.gravity > 0 else 'off'} as the case sets it")
        out["model"]["filler_stiffness_predictor"] = (
            "none" if case.fem.filler_stiffness == 0 else
            f"{case.fem.filler_stiffness:g} N/m^3 Winkler foundation against the wall's normal motion away from "
            "the step's predicted state (fem.tube.Tube._foundation); its force is in history foundation_force")
        out["model"]["energy_balance"] = (
            "orchestrator.energy: punch work against the tube's elastic, penalty, plastic and die-friction "
            "energies (FEM) and the filler's spring and kinetic energy; the filler's dissipation is the closure "
            "of its own balance (LIGGGHTS does not tally it), so the residual is the FEM's error plus the "
            "staggered coupling's mismatch (history energy_*)")
        out["wall_updates"] = self.follow_updates
        out["precompression"] = self.precompression
        out["model"]["limits"] = (
            f"die_penetration {case.limits.die_penetration:g} t, wrinkle {case.limits.wrinkle:g} t, energy_residual "
            f"{case.limits.energy_residual:g} of the punch work: "
            + (f"{', '.join(case.limits.warn_only)} warn only, the others stop the run" if case.limits.warn_only
               else "each stops the run"))
        out["limits_passed"] = self.limits_passed
        row = self.last_row
        if row is not None:
            out["model"]["symmetry_check"] = self.symmetry_check(row)
            out.update(stroke_mm=row["stroke"] * 1e3, bend_angle_deg=row["bend_angle_deg"],
                       forming_force_N=row["piston_force"], max_ovality=row["max_ovality"],
                       thickness_ratio_range=[row["min_thickness_ratio"], row["max_thickness_ratio"]],
                       wrinkle_mm=row["wrinkle_mm"],
                       energy_balance={k[7:]: row[k] for k in row if k.startswith("energy_")})
        acc = out.get("accelerator_stages") or {}
        out["accel_time_s"] = acc.get("solve_time_s", 0.0)
        out["status"] = "completed" if status == "ok" else status
        return out
