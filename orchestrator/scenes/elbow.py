"""The ``elbow`` scene: push-bending. The blank lies in the die's entry straight, its
front end at the start of the bend; the punch pushes its rear end along +x by the
stroke. The filler is closed in by two rigid plugs: the punch face at the rear end and a
plug fixed to the front end (its filler force goes to the front face's nodes as a rigid
plug's would: same resultant and moment, :func:`fem.wall.plug_loads`).

One increment, the staggered scheme of the paper's section 4: the FEM with the filler
forces of the previous DEM state → the balls carried with the tube's sections while
LIGGGHTS' walls follow the new FEM wall in steps of at most load.follow_fraction ball
diameters → LIGGGHTS relaxes (with the accelerator if asked) → the filler forces for the
next increment. The strongly coupled increment (coupling.scheme = "strong") gives the FEM
the filler's wall stiffness from its contact network as well (coupling.tangent: local
springs or the network condensed on the wall, :meth:`ElbowScene.filler_stiffness`) and
the filler column's secant stiffness on the front plug, and iterates: the FEM again from
the increment's start with the relaxed DEM state's forces, the stiffness anchored at the
wall they were relaxed against, the balls carried to the new wall (or its Aitken
relaxation) and relaxed, until the DEM's forces match those the FEM carried and the wall
no longer moves (the coupling section's tolerances). Forming force = the FEM punch force on
the tube + the filler's force on the punch face. Units: SI (the FEM's shape measures in
mm, as named).
"""
from __future__ import annotations

import math
import time
from dataclasses import fields
from pathlib import Path

import numpy as np

from adapters.constants import SYMMETRY_WALL
from adapters.dem import WallContacts
from adapters.fem import MM, WallShape, carry
from meshes.tube import TriMesh, disc
from orchestrator import summary
from orchestrator.case import softening_resolution
from orchestrator.accelerator.network import network_from_contacts
from orchestrator.accelerator.stiffness import WallCondensation, condensed_stiffness, wall_stiffness
from orchestrator.energy import Account, contact_energy, kinetic_energy
from orchestrator.progress import phase
from orchestrator.quasi_newton import InterfaceAitken, InterfaceQuasiNewton
from orchestrator.scenes.coupled import Coupled
from orchestrator.scenes.filler import FillerScene, SceneError, friction_mobilisation

PRECOMPRESS_STEPS = 20
PRECOMPRESS_BACKOUT = 0.6   # ball diameters the punch face may back out of the tube's end to release the fill
# Ball diameters of the first step back when the filler force is above its target: a pressed
# filler unloads elastically, far stiffer than it compacted (the paper's elbow: 1,317 N at
# 1.58 mm, 535 N at 0.79 mm; 0.64 mm back on that secant left 2,242 of its 84,254 contacts).
PRECOMPRESS_PROBE = 0.01
PRELOAD_SOLVES = 8      # FEM solves at stroke 0 at most, until the tube carries the filler's forces
PRELOAD_TOLERANCE = 0.03  # to this share (preload_tube: the first increment gains little below)
SECANT_MOTION = 1e-8    # m: the front plug's least motion between iterations for a column secant
SPRING_SCALE = (0.05, 1.0)  # coupling.springs = "measured": the local springs' scale within these (scale_springs)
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


class ElbowScene(Coupled, FillerScene):
    """Push-bending of the filled blank through the die (the module docstring)."""

    plugs = None
    plug_offset = 0.0     # m: the punch face this far into the tube from its rear end
    follow_updates = 0    # wall updates so far
    precompression = None
    account: Account | None = None
    limits_passed: dict = {}   # limits.warn_only: name → the cause at its first passage (replaced, never mutated)
    walls: WallContacts        # the wall contacts of the last relaxed DEM state: the next increment's loads
    tangent = np.zeros(0)      # strong: their stiffnesses (N/m), the next increment's filler tangent
    column = (0.0, 0.0)        # strong: the filler column's stiffness (N/m) and force (N) on the front plug
    interfaces: list = []      # strong: each increment's iterations (replaced, never mutated)
    front_state = None         # strong: (front section's position along the tube (m), column force (N)), last iteration
    secant = None              # strong: the column's last secant stiffness (N/m), column_secant
    friction = None            # strong: the wall contacts whose friction the increment's loads keep (friction_loads)
    column_network = None      # strong: the column's stiffness (N/m) the network condensed last
    spring_scale = 1.0         # strong: the local springs' scale (coupling.springs, scale_springs)

    def open(self, point=None):
        """The tube, the walls on its inner wall and LIGGGHTS."""
        self.open_tube(point)
        self.open_dem(self.write_walls(), point)

    def reopen(self, point):
        self.open(point)
        if self.strong:
            self.fem.set_filler_tangent(self.walls, self.dem.wall_index("tube"), self.tangent, anchored=False,
                                        front=self.column)

    @property
    def strong(self) -> bool:
        return self.case.coupling.scheme == "strong"

    def domain(self) -> tuple[float, ...]:
        """LIGGGHTS' box: around the die's bore from the blank's rear end to where the
        front end is at full stroke (m)."""
        tube, p = self.case.tube, self.case.particles
        axis = self.fem.axis(np.linspace(0.0, tube.straight_length + self.case.load.stroke, 400))
        margin = tube.outer_diameter / 2 + 2 * p.diameter
        lo, hi = axis.min(axis=0) - margin, axis.max(axis=0) + margin
        return lo[0], hi[0], lo[1], hi[1], lo[2], hi[2]

    def write_walls(self, shape: WallShape | None = None) -> dict[str, Path]:
        """The FEM inner wall (``shape``, default now) and the two plugs: discs at the end
        rings' centres, across their sections."""
        shape = self.fem.wall() if shape is None else shape
        half = self.case.half
        if self.plugs is None:
            n, ri = self.case.tube.wall_segments, self.case.tube.bore_radius
            self.plugs = disc(ri, [0, 0, 0], [1, 0, 0], n, half), disc(ri, [0, 0, 0], [-1, 0, 0], n, half)
        c, R = shape.frames()
        return self.write_meshes({
            "tube": shape.mesh(),
            "punch": TriMesh(c[0] + self.plug_offset * R[0][:, 0] + self.plugs[0].points @ R[0].T,
                             self.plugs[0].triangles),
            "front": TriMesh(c[-1] + self.plugs[1].points @ R[-1].T, self.plugs[1].triangles)})

    # --- start ------------------------------------------------------------------------

    def start(self):
        """Fill and settle, press the filler, load the tube with it; the energy account
        starts from that state."""
        self.open()
        self.fill()
        self.settle("settle")
        self.precompress()
        state = self.measure()
        self.load_filler(state)
        if self.precompression is not None:
            state = self.preload_tube()
        self.account = Account(filler_initial=self.filler_energy(state)[0], punch_face_force=self.punch_push(self.walls),
                               tube_initial=self.tube_energy())
        self.say(f"elbow: {self.dem.lmp.natoms} balls, FEM {self.fem.dofs} dofs, filler weight "
                 f"{self.filler_weight():.3g} N (gravity {'on' if self.case.dem.gravity > 0 else 'off'})")
        warning = softening_resolution(self.case)["warning"]
        if warning:
            self.say(f"warning: {warning}")

    def precompress(self):
        """Push the punch face into the tube until the filler's axial stress on it is
        load.filler_pressure (±5 %), as the filler is pressed before bending. Steps on
        the measured stiffness of the column, each at most load.follow_fraction ball
        diameters per wall update, then a settle. Where the fill is tighter than that
        pressure the face backs out of the tube's end, at most PRECOMPRESS_BACKOUT ball
        diameters: through a wider gap balls escape (the default elbow at 0.9 diameters
        lost 3), which stops the run, naming the cause. The secant is of the branch the
        face is on: the loose fill compacts as the face first pushes in; after a reversal it
        unloads (or reloads) elastically, far stiffer, so that branch begins with a step of
        PRECOMPRESS_PROBE diameters. The face's offsets (m) and forces (N) are in
        :attr:`precompression` ``steps``."""
        load, p = self.case.load, self.case.particles
        target = load.filler_pressure * math.pi * self.case.tube.bore_radius ** 2
        if target <= 0:
            return
        force, stiffness, last, elastic = self.punch_push(self.measure()["walls"]), None, 0.0, False
        steps = [{"offset_m": self.plug_offset, "force_N": force}]
        for _ in range(PRECOMPRESS_STEPS):
            if abs(force - target) <= 0.05 * target:
                break
            if (target - force) * last < 0:       # a reversal: the filler unloads (or reloads) elastically
                stiffness, elastic = None, True
            if stiffness is not None:
                step = (target - force) / stiffness
            elif not elastic and force < target:   # the loose fill compacts
                step = 0.5 * p.diameter
            else:
                step = math.copysign(PRECOMPRESS_PROBE * p.diameter, target - force)
            step = float(np.clip(step, max(-0.5 * p.diameter, -PRECOMPRESS_BACKOUT * p.diameter - self.plug_offset),
                                 0.5 * p.diameter))
            if abs(step) < 1e-9 * p.diameter:     # backed out as far as the balls stay in
                break
            moves = max(1, math.ceil(abs(step) / (load.follow_fraction * p.diameter)))
            for _ in range(moves):
                self.plug_offset += step / moves
                self.dem.set_walls(self.write_walls())
                self.dem.run(load.follow_steps)
            new = self.punch_push(self.settle("precompress")["walls"])
            if new > 0 and (new - force) / step > 0:
                stiffness = (new - force) / step
            force, last = new, step
            steps.append({"offset_m": self.plug_offset, "force_N": force})
            self.say(f"precompress: punch face {self.plug_offset * 1e3:.3f} mm into the tube, filler force "
                     f"{force:.4g} N (target {target:.4g} N)")
        if abs(force - target) > 0.05 * target:
            self.say(f"warning: precompress: the filler force {force:.4g} N is not within 5 % of its target "
                     f"{target:.4g} N (load.filler_pressure), the punch face {self.plug_offset * 1e3:.3f} mm into "
                     "the tube")
        self.precompression = {"offset_m": self.plug_offset, "force_N": force, "target_N": target,
                               "steps": steps}
        lost = self.case.particle_count - self.dem.lmp.natoms
        if lost > 0:        # the bed's ids are no longer 1..N: nothing after this could use them
            raise SceneError(f"precompress: {lost} of {self.case.particle_count} balls left the tube through the gap "
                             f"behind the punch face, {-self.plug_offset * 1e3:.3f} mm out of the tube's end to bring "
                             f"the filler force down to {force:.4g} N (target {target:.4g} N, load.filler_pressure): "
                             "the fill packs the tube tighter than that pressure (lower particles.fill_fraction)")

    def preload_tube(self) -> dict:
        """The pressed filler's forces on the tube before the punch moves: FEM solves at
        stroke 0, the balls carried with the wall and relaxed after each, until the loads
        the tube carries match the relaxed filler's within PRELOAD_TOLERANCE (at most
        PRELOAD_SOLVES, or until the mismatch grows). The state bending starts from, so
        that the first increment's loads neither rise from nothing nor jump by the
        filler's response to the tube's expansion. A short elbow-small's mismatch and
        first 0.5 mm increment's energy residual: one solve 18 % and -6.2 %, two 5.8 % and
        -3.8 %, four 1.9 % and -2.6 %, six 0.9 % and -2.5 %. The strong scheme's solves
        carry the filler's stiffness anchored at the wall it was relaxed against, as its
        interface iterations do. Its solves and last mismatch are in
        :attr:`precompression`."""
        tolerance, last = PRELOAD_TOLERANCE, math.inf
        self.front_state = None
        for solves in range(1, PRELOAD_SOLVES + 1):
            before = self.fem.wall()
            self.advance_tube(None, time.perf_counter())
            self.follow_tube(before, self.fem.wall())
            state = self.settle("precompress: the tube under the filler")
            self.load_filler(state, anchored=None)
            mismatch = self.fem.filler_mismatch()
            self.say(f"precompress: tube solve {solves}, its loads against the relaxed filler's {100 * mismatch:.3g} % "
                     f"(tolerance {100 * tolerance:g} %)")
            if mismatch <= tolerance or mismatch >= last:
                break
            self.load_filler(state, anchored=True)
            last = mismatch
        self.load_filler(state)
        self.precompression.update(tube_preloaded=True, tube_solves=solves, tube_mismatch=mismatch)
        return state

    def punch_push(self, walls) -> float:
        """The punch face's force on the filler along the punch axis (N, whole tube)."""
        return -self.whole(self.dem.wall_force("punch", walls))[0]

    def filler_weight(self) -> float:
        p = self.case.particles
        return self.case.mirror * self.dem.lmp.natoms * p.mass * 9.81

    # --- one increment ----------------------------------------------------------------

    def increment(self, k: int, stroke: float) -> dict:
        """Increment k to the punch stroke ``stroke`` (m), in the order of the module
        docstring; the relaxed state checked, the limits too."""
        self.inject_solver_faults(k)
        before, u, loads, start = self.fem.wall(), self.fem.displacement(), self.fem.loads(), self.fem.stroke
        snapshot = self.fem.snapshot() if self.strong else None
        label = f"increment {k} (stroke {stroke * 1e3:.4g} mm)"
        fem = self.advance_tube(stroke, time.perf_counter())
        self.follow_tube(before, self.fem.wall())
        state = self.relax(label)
        if self.strong:
            state = self.converge_interface(label, stroke, snapshot, state, fem)
        fem["forces"] = self.load_filler(state)
        with self.progress.phase("energy"):
            self.account.step(start, stroke, self.punch_push(self.walls), self.case.mirror * self.fem.filler_work(u, loads))
        self.record_tube(k, fem)
        row = self.record(k, stroke, state, fem)
        self.check_limits(row)
        return row

    @phase("follow")
    def follow_tube(self, before: WallShape, after: WallShape):
        """Carry the balls with the tube's sections from the wall ``before`` to ``after``,
        in steps of at most load.follow_fraction ball diameters, LIGGGHTS' walls moved with
        them and load.follow_steps time steps after each."""
        load, d = self.case.load, self.case.particles.diameter
        x = self.dem.positions()
        frames = before.frames()
        move = np.linalg.norm(carry(x, frames, after.frames()) - x, axis=1).max()
        steps = max(1, math.ceil(move / (load.follow_fraction * d)))
        for j in range(1, steps + 1):
            shape = before.towards(after, j / steps)
            new = shape.frames()
            self.dem.set_positions(carry(self.dem.positions(), frames, new))
            self.dem.set_velocities(np.zeros_like(x))
            self.dem.set_walls(self.write_walls(shape))
            self.dem.run(load.follow_steps)
            frames = new
        self.follow_updates += steps

    def converge_interface(self, label: str, stroke: float, snapshot: dict, state: dict, fem: dict) -> dict:
        """The iterations of a strongly coupled increment after its first FEM solve and
        relaxation (the module docstring), the FEM's counts added to ``fem``. Returns the
        last relaxed state; its record in :attr:`interfaces`, and a warning where the
        interface did not reach the coupling section's tolerances."""
        c = self.case.coupling
        tolerance = c.displacement_tolerance * self.fem.thickness_mm
        rows, previous, solved, omega, iterations = [], None, None, "", fem["newton_iterations"]
        self.front_state = None
        self.friction = state["walls"] if c.friction_loads == "first" else None
        kind = {"aitken": InterfaceAitken, "iqn-ils": InterfaceQuasiNewton}.get(c.acceleration)
        accelerate = kind(self.fem.dot) if kind else None
        while True:
            wall = self.fem.wall()
            self.load_filler(state, anchored=None)
            if rows and c.springs == "measured":
                self.scale_springs(self.fem.spring_answer())
            mismatch = self.fem.filler_mismatch()
            change = math.nan if previous is None else float(np.abs(wall.points - previous.points).max())
            converged = mismatch <= c.force_tolerance and not change > tolerance
            rows.append({"force_mismatch": mismatch, "wall_change_mm": change, "newton_iterations": iterations,
                         "relax_steps": state["steps"]})
            self.say(f"  interface {len(rows)}: force mismatch {100 * mismatch:.3g} % (tolerance "
                     f"{100 * c.force_tolerance:g} %), wall change {change:.3g} mm (tolerance {tolerance:.3g} mm){omega}"
                     f"{'' if c.springs == 'fixed' else f', local springs x {self.spring_scale:.3g}'}; "
                     f"its FEM solve {iterations} Newton iterations, its relaxation {state['steps']} steps")
            if converged or len(rows) >= c.max_iterations:
                break
            self.load_filler(state, anchored=True)
            relaxed_on = self.fem.displacement()
            self.fem.restore(snapshot)
            resolved = self.advance_tube(stroke, time.perf_counter(), again=True)
            for key in ("newton_iterations", "cutbacks", "time_s"):
                fem[key] += resolved[key]
            iterations = resolved["newton_iterations"]
            if accelerate is not None:   # the filler next relaxes against the accelerated wall
                solved = self.fem.snapshot()
                self.fem.set_displacement(accelerate.next_input(relaxed_on, self.fem.displacement()))
                if isinstance(accelerate, InterfaceAitken):
                    omega = f", against a wall relaxed with Aitken's ω = {accelerate.omega:.3g}"
            self.follow_tube(wall, self.fem.wall())
            state = self.relax(f"{label}, interface iteration {len(rows) + 1}",
                               c.relax_fraction * self.case.load.relax_time)
            previous = wall
        if solved is not None:           # the tube as its last FEM solve left it
            self.fem.restore(solved)
        if not converged:
            self.say(f"  warning: {label}: the interface did not converge in coupling.max_iterations = "
                     f"{c.max_iterations} FEM solves (force mismatch {100 * mismatch:.3g} %, wall change "
                     f"{change:.3g} mm)")
        self.interfaces = self.interfaces + [{"iterations": len(rows), "converged": converged,
                                              "force_mismatch": mismatch, "wall_change_mm": change,
                                              "mismatches": [r["force_mismatch"] for r in rows],
                                              "newton_iterations": [r["newton_iterations"] for r in rows],
                                              "relax_steps": [r["relax_steps"] for r in rows],
                                              "spring_scale": self.spring_scale}]
        return state

    def scale_springs(self, answer: float):
        """coupling.springs = "measured": the local springs' scale :attr:`spring_scale`
        times the filler's answer to the last re-solve over their prediction
        (adapters.fem.Fem.spring_answer), within SPRING_SCALE; kept for the next increments'
        re-solves (their first solve, at the extrapolated motion, has the derived springs:
        with the scale there, at 0.05 on the default elbow at 60.9 mm, the tube's Newton
        diverged at every cutback).
        On the default elbow the derived springs' mismatch falls slowly and alike in sign
        from iteration to iteration (a mode in which they are too stiff); the filler
        answered 0.05–0.2 of their prediction after an increment's first re-solve, 0.3–0.75
        near convergence (docs/model.md, the strongly coupled increment)."""
        if math.isfinite(answer):
            self.spring_scale = float(np.clip(self.spring_scale * answer, *SPRING_SCALE))

    @phase("loads")
    def load_filler(self, state: dict, anchored: bool | None = False) -> np.ndarray:
        """The filler forces of a relaxed DEM state onto the FEM, the loads of the next
        FEM solve: the tube wall's contacts onto its nodes, the front plug's onto the front
        face; in the strong scheme also the filler's wall stiffness, ``anchored`` at the
        present wall, or (False) for the next increment's first solve at its extrapolated
        motion, or (None) not yet; their friction that of :attr:`friction`'s contacts where
        set (coupling.friction_loads = "first"). The anchored solves' local springs are
        scaled by :attr:`spring_scale`; the first solve's at the extrapolated motion are as
        derived. The state's wall contacts become :attr:`walls`. Returns their forces on
        the tube wall (k, 3) N."""
        walls = self.walls = state["walls"]
        tube = self.dem.wall_index("tube")
        force = self.fem.set_wall_loads(walls, tube, self.friction)
        self.fem.add_plug_load(walls, self.dem.wall_index("front"), self.fem.wall().frames()[0][-1])
        if self.strong and anchored is not None:
            fresh = not anchored or self.column_network is None
            self.tangent, self.column, network = self.filler_stiffness(state, column=fresh)
            if anchored:
                self.column = (self.column_secant(self.column), self.column[1])
            springs = self.tangent * (self.spring_scale if anchored else 1.0)
            self.fem.set_filler_tangent(walls, tube, springs, anchored, front=self.column,
                                        network=network if anchored else None)
        return force

    def column_secant(self, column: tuple[float, float]) -> float:
        """The filler column's stiffness (N/m) against the front plug's motion: the secant
        −ΔF/Δx of its force F over the front section's position x along the tube, between
        the last two relaxed states of the interface iterations (the last one measured,
        kept across increments), else the network's ``column`` (stiffness, force). The
        network's sticking springs overestimate it: the column slides. On the short
        elbow at the Hertz stiffness the secant was 8.4e6 N/m against the network's
        9.8e7, and the front end's motion the slowest mode of the interface."""
        stiffness, force = column
        c, R = self.fem.wall().frames()
        x = float(c[-1] @ R[-1][:, 0])
        if self.front_state is not None and abs(x - self.front_state[0]) > SECANT_MOTION:
            secant = -(force - self.front_state[1]) / (x - self.front_state[0])
            if 0 < secant < stiffness:
                self.secant = secant
        self.front_state = (x, force)
        return stiffness if self.secant is None else self.secant

    @phase("filler tangent")
    def filler_stiffness(self, state: dict,
                         column: bool = True) -> tuple[np.ndarray, tuple[float, float], tuple | None]:
        """The filler's stiffness on the tube in the state ``state``: each wall contact's
        along its normal (N/m, :func:`orchestrator.accelerator.stiffness.wall_stiffness`);
        the filler column's against the front plug's motion along the tube with its
        force that way ((N/m, N), the network condensed on that motion,
        :func:`orchestrator.accelerator.stiffness.condensed_stiffness`, for a
        frictional filler with its sticking tangential springs and spins: its normal
        springs alone are a mechanism, 80 N/m against 3.8e8 at kn 2e7); and with
        coupling.tangent = "network" the network condensed on the tube wall's contacts,
        (their unit normals (w, 3), r (w,) m → N,
        :class:`orchestrator.accelerator.stiffness.WallCondensation`), else None.
        Symmetry walls at their own stiffness. Without ``column`` the column's stiffness is
        the one condensed last (:attr:`column_network`: once per increment, where the
        interface iterations use it as the secant's cap), its force this state's."""
        pairs, walls, mat, dem = state["pairs"], state["walls"], self.contact, self.dem
        symmetry = dem.wall_index(SYMMETRY_WALL) if SYMMETRY_WALL in dem.walls else None
        factor, _ = mat.walls(walls.mesh, symmetry)
        arm = walls.point - walls.x
        normal = arm / np.linalg.norm(arm, axis=1, keepdims=True)
        contacts = wall_stiffness(dem.lmp.natoms, np.c_[pairs.i, pairs.j] - 1, pairs.normal,
                                  np.full(len(pairs), mat.kn), walls.particle - 1, normal, mat.kn * factor)
        net = network_from_contacts(dem.radii(), dem.positions(), np.c_[pairs.i, pairs.j] - 1, pairs.overlap,
                                    walls.particle - 1, walls.point, walls.overlap, mat.kn, mat.kt,
                                    wall_stiffness=factor)
        network, balls = None, None
        if self.case.coupling.tangent == "network":
            row = np.full(len(walls), -1)              # each wall contact's row in the network
            kept = net.rows >= len(pairs)
            row[net.rows[kept] - len(pairs)] = np.flatnonzero(kept)
            on_tube = (walls.mesh == dem.wall_index("tube")) & (row >= 0)
            condensation = WallCondensation(net, row[on_tube], rotations=mat.frictional)
            balls = condensation.balls

            def condensed(r: np.ndarray) -> np.ndarray:
                out = np.zeros(len(walls))
                out[on_tube] = condensation(r[on_tube])
                return out
            network = (normal, condensed)
        axis = self.fem.wall().frames()[1][-1][:, 0]
        on_front = walls.mesh == dem.wall_index("front")
        if column:
            front = np.r_[np.zeros(len(pairs), bool), on_front][net.rows]
            self.column_network = condensed_stiffness(net, np.where(front[:, None], axis, 0.0),
                                                      rotations=mat.frictional, balls=balls)
        return contacts, (self.column_network, float(walls.force[on_front].sum(axis=0) @ -axis)), network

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

    # --- the account ------------------------------------------------------------------

    def filler_energy(self, state: dict) -> tuple[float, float]:
        """Spring energy of the filler's contacts and its kinetic energy (J, whole tube)."""
        pairs, walls = state["pairs"], state["walls"]
        springs = contact_energy(np.r_[pairs.overlap, walls.overlap], np.r_[pairs.force_normal, walls.force_normal],
                                 np.r_[pairs.force_tangential, walls.force_tangential], self.contact.kt)
        dem = self.dem
        kinetic = kinetic_energy(dem.masses(), dem.velocities(), dem.radii(), dem.angular_velocities())
        return self.case.mirror * springs, self.case.mirror * kinetic

    def tube_energy(self) -> dict:
        """The tube's account (adapters.fem.Fem.energy) in J, whole tube."""
        return {k: self.case.mirror * v for k, v in self.fem.energy().items()}

    # --- results ----------------------------------------------------------------------

    @phase("record")
    def record(self, k: int, stroke: float, state: dict, fem: dict) -> dict:
        walls = state["walls"]
        filler_push = self.punch_push(walls)
        tube_punch = self.case.mirror * self.fem.forming_force()
        forming = tube_punch + filler_push
        shape = self.fem.shape()
        die = self.whole(self.fem.die_reaction())
        foundation = self.whole(self.fem.foundation_force())
        on = walls.mesh == self.dem.wall_index("tube")
        normal = self.case.mirror * np.linalg.norm(walls.force_normal[on], axis=1).sum()
        energy = self.account.balance(self.tube_energy(), *self.filler_energy(state))
        radius = self.case.particles.diameter / 2
        row = {"stroke": stroke, "piston_force": forming, "tube_punch_force": tube_punch,
               "filler_punch_force": filler_push, "die_reaction": die,
               "leading_plug_force": self.whole(self.fem.plug_reaction()),
               "foundation_force": np.linalg.norm(foundation),
               "wall_force": np.linalg.norm(self.whole(walls.force[on].sum(axis=0))),
               "wall_normal_force": normal, "friction_mobilisation": friction_mobilisation(
                   self.case.mirror * np.linalg.norm(walls.force_tangential[on], axis=1).sum(), normal,
                   self.case.particles.wall_friction),
               "bend_angle_deg": self.fem.bend_angle(), "max_ovality": shape["ovality"].max(),
               "min_thickness_ratio": shape["thickness_min"].min(),
               "max_thickness_ratio": shape["thickness_max"].max(), "wrinkle_mm": shape["wrinkle_mm"],
               "asymmetry_mm": shape["asymmetry_mm"], "ovality": shape["ovality"],
               "thickness_min": shape["thickness_min"], "thickness_max": shape["thickness_max"],
               "inner_arc_distance_mm": shape["inner_arc_distance_mm"],
               "unbalanced_ratio": state["ratio"], "pair_contacts": len(state["pairs"]),
               "wall_contacts": len(walls), "converged": state["converged"],
               "fem_newton_iterations": fem["newton_iterations"], "fem_cutbacks": fem["cutbacks"],
               "max_die_penetration_mm": self.fem.max_penetration_mm(),
               "max_overlap_ratio": float(np.r_[state["pairs"].overlap, walls.overlap, 0.0].max() / radius),
               **{f"energy_{k}": v for k, v in energy.items()},
               **({f"interface_{k}": v for k, v in self.interfaces[-1].items() if not isinstance(v, list)}
                  if self.strong else {}),
               **self.progress.clocks(), "dem_time_s": self.dem.run_time, "fem_time_s": self.fem_time}
        if self.symmetry_broken(row):
            self.say(f"  warning: {self.symmetry_check(row)}")
        self.say(f"  stroke {stroke * 1e3:.2f} mm, bend {row['bend_angle_deg']:.1f} deg: forming force "
                 f"{forming:.4g} N (tube {tube_punch:.4g} N + filler {row['filler_punch_force']:.4g} N), "
                 f"ovality {row['max_ovality']:.3g}, t/t0 {row['min_thickness_ratio']:.3f}–"
                 f"{row['max_thickness_ratio']:.3f}, wall friction mobilised {100 * row['friction_mobilisation']:.3g} %, "
                 f"ratio {state['ratio']:.2e}, energy residual "
                 f"{100 * energy['relative_residual']:.2f} % of the punch work {energy['punch_work_J']:.4g} J")
        if self.root:
            self.history.append(row, position_mm=shape["position_mm"])
        self.last_row = row
        load = self.case.load
        if k % (self.case.output.snapshot_every or load.increments) == 0 or stroke >= load.stroke:
            self.write_particles(k, state)
        return row

    def headline(self) -> str:
        return f"forming force {self.last_row['piston_force']:.4g} N"

    def results(self) -> dict:
        row = self.last_row
        return {"stroke_m": row["stroke"], "forming_force_N": row["piston_force"],
                "bend_angle_deg": row["bend_angle_deg"], "max_ovality": row["max_ovality"],
                "min_thickness_ratio": row["min_thickness_ratio"], "max_thickness_ratio": row["max_thickness_ratio"],
                "wrinkle_mm": row["wrinkle_mm"], "energy_relative_residual": row["energy_relative_residual"],
                "wall_friction_mobilisation": row["friction_mobilisation"]}

    def symmetry_broken(self, row: dict) -> bool:
        """Whether the increment's wall is further than ASYMMETRY t from its mirror image."""
        return row["asymmetry_mm"] > ASYMMETRY * self.fem.thickness_mm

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

    @phase("particles output")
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

    # --- checkpoint and finish ----------------------------------------------------------

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """Besides the scene's: the punch face's offset, the counts, the account and the
        filler forces (strong: and stiffnesses) the next FEM increment is loaded with."""
        values, arrays = super().checkpoint_state()
        values.update(plug_offset=self.plug_offset, follow_updates=self.follow_updates,
                      precompression=self.precompression, account=self.account.values(),
                      limits_passed=self.limits_passed, interfaces=self.interfaces, column=self.column,
                      secant=self.secant, spring_scale=self.spring_scale)
        arrays.update({f"walls.{f.name}": getattr(self.walls, f.name) for f in fields(WallContacts)})
        arrays["tangent"] = self.tangent
        return values, arrays

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        super().restore_state(values, arrays)
        self.plug_offset, self.follow_updates = values["plug_offset"], values["follow_updates"]
        self.precompression, self.account = values["precompression"], Account(**values["account"])
        self.limits_passed, self.interfaces = values["limits_passed"], values["interfaces"]
        self.column = tuple(values["column"])
        self.column_network = self.column[0]      # a checkpoint's column is the network's (load_filler)
        self.secant = values.get("secant")        # the column's; a checkpoint of an earlier version has none
        self.spring_scale = values.get("spring_scale", 1.0)
        self.walls = WallContacts(**{f.name: arrays[f"walls.{f.name}"] for f in fields(WallContacts)})
        self.tangent = arrays["tangent"]

    def interface_summary(self) -> dict:
        """The strong scheme's interface over the run: FEM solves per increment, the
        increments that did not converge, the largest final force mismatch; the Newton
        iterations and LIGGGHTS relaxation steps of the increments' first solve and
        relaxation against those of their later interface iterations."""
        rows, c = self.interfaces, self.case.coupling
        its = [r["iterations"] for r in rows]
        late = [i for i, r in enumerate(rows, 1) if not r["converged"]]
        split = lambda key: {"first": int(sum(r[key][0] for r in rows)),  # noqa: E731
                             "later": int(sum(sum(r[key][1:]) for r in rows))}
        out = {"scheme": "strong", "force_tolerance": c.force_tolerance,
               "displacement_tolerance_t": c.displacement_tolerance, "iterations_per_increment": its,
               "mean_iterations": float(np.mean(its)) if its else None, "unconverged_increments": late,
               "largest_force_mismatch": max((r["force_mismatch"] for r in rows), default=None),
               "newton_iterations": split("newton_iterations") if rows else None,
               "relax_steps": split("relax_steps") if rows else None, "spring_scale": self.spring_scale,
               "warning": None}
        if late:
            out["warning"] = (f"{len(late)} of {len(rows)} increments ended above the interface tolerances (force "
                              f"mismatch {100 * c.force_tolerance:g} %, wall change {c.displacement_tolerance:g} t) "
                              f"after coupling.max_iterations = {c.max_iterations} FEM solves; the largest final "
                              f"mismatch {100 * out['largest_force_mismatch']:.3g} %")
        return out

    def finish(self):
        from orchestrator.plots import plot_elbow

        plots = self.finish_tube("Filler pressure on the FEM nodes (reference positions), last increment, "
                                 "no smoothing")
        if self.root:
            plot_elbow(self.out / "history.h5", plots)

    def summary(self, status: str) -> dict:
        out = super().summary(status)
        if "fem_dofs" not in out:
            return out
        out["model"].update(summary.elbow_model(self.case, self.filler_weight()))
        out.update(wall_updates=self.follow_updates, precompression=self.precompression,
                   limits_passed=self.limits_passed, fem_resolution=softening_resolution(self.case))
        if self.strong:
            out["interface"] = self.interface_summary()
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
