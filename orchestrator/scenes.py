"""DEM-only scenes in a rigid straight tube: ``settle`` and ``compress``.

Lifecycle, as in every scene: :meth:`initialise` (meshes, LIGGGHTS, filling),
:meth:`solve_increments` (the piston strokes), :meth:`finalise` (summary and plots).
Units: SI. The tube axis is x, gravity acts along -x, the bottom cap is at x = 0 and
the piston starts at x = straight_length.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI

from adapters.dem import BALL, SYMMETRY_WALL, Dem, WallContacts, contact_properties, damping_commands, \
    from_restart, new_box, unbalanced_ratio
from adapters.liggghts import Liggghts
from meshes.tube import Centreline, TriMesh, disc, plane, tube_wall
from orchestrator import checkpoint
from orchestrator.accelerator import Accelerator, AcceleratorSettings, Material
from orchestrator.case import Case
from orchestrator.faults import Faults
from orchestrator.output import History, write_json
from orchestrator.packing import random_cylinder_packing

INSERT_FRACTION = 0.3    # volume fraction at which the shrunk balls are placed
GROW_STAGES = 40         # diameter growth in this many equal steps
GROW_STEPS = 60          # LIGGGHTS steps per growth stage


ACCELERATOR_MODELS = {
    "off": "off (LIGGGHTS dynamics only)",
    "eq3.2": "eq. 3.2: normal springs, translations; tangential forces held at their LIGGGHTS values",
    "eq3.1": "eq. 3.1: normal and tangential springs (stick, Coulomb outer iteration), translations "
             "and rotations; tangential increments written into LIGGGHTS' history",
}


SYMMETRY_MODELS = {
    "full": "full model",
    "half": "half model: the z >= 0 half, cut on the plane z = 0 (the bend plane; the bulge is axisymmetric), "
            "which holds the FEM's cut face at u_z = 0 and is a frictionless wall for the balls with twice "
            "the ball stiffness, the pair's normal damping and no tangential damping (a ball meets its "
            "mirror image there); forces and pressures reported for the whole tube (x 2), counts of balls, "
            "contacts and dofs for the half",
}


def model_block(case: Case) -> dict:
    """Which physics this scene models, derived from the case."""
    p = case.particles
    frictional = p.frictional
    kn, kt = p.stiffness()
    return {
        "dem": "LIGGGHTS, linear spring-dashpot (hooke/stiffness), normal force never attractive",
        "kn_N_per_m": kn, "kt_N_per_m": kt if frictional else None,
        "tangential_springs": "history, Coulomb limit" if frictional else "none (frictionless)",
        "rotations": frictional,
        "gravity": case.dem.gravity > 0,
        "walls": "rigid meshes (tube bore, bottom cap, piston)",
        "symmetry": SYMMETRY_MODELS[case.symmetry],
        "fem": "none (rigid tube)",
        "plasticity": "none",
        "accelerator": ACCELERATOR_MODELS[case.accelerator.mode],
        "timestep_s": case.timestep,
        "critical_timestep_s": p.critical_timestep(),
    }


def tube_spin(x: np.ndarray, rotations: bool) -> np.ndarray | None:
    """The spin of the whole packing about the straight tube's axis (x), in ΔU's layout:
    without tangential springs (eq. 3.2) no round wall resists it, so it is excluded (a
    half model's symmetry plane resists it: no mode there)."""
    if rotations:
        return None
    return np.stack([np.zeros(len(x)), -x[:, 2], x[:, 1]], 1).reshape(1, -1)


class DemScene:
    """A rigid straight tube filled with balls, optionally compressed by a piston.

    ``checkpointed`` scenes write a checkpoint (orchestrator.checkpoint) after every
    increment and can :meth:`resume` from one instead of :meth:`initialise`."""

    checkpointed = False
    outputs = ("history.h5",)    # the growing outputs a checkpoint keeps a copy of

    def __init__(self, case: Case, case_path: Path, out: Path, comm: MPI.Comm = MPI.COMM_WORLD):
        self.case, self.case_path, self.out, self.comm = case, case_path, Path(out), comm
        self.root = comm.rank == 0
        self.t0 = time.perf_counter()
        self.cpu0 = time.process_time()    # this process's CPU time: the cost when runs share the cores
        self.history = History(self.out / "history.h5") if self.root else None
        self.increments_done = 0
        self.stroke = 0.0                  # m, reached by the increments done
        self.step = case.load.stroke / case.load.increments   # m, the next increment's stroke
        self.cutbacks: list[dict] = []
        self.balls = 0                     # LIGGGHTS' ball count after the fill
        self.last_row: dict | None = None
        self.faults = Faults()
        self.ratio = float("nan")
        self.dem: Dem | None = None
        self.accelerator: Accelerator | None = None
        self.piston_fix = False

    def say(self, text: str):
        if self.root:
            print(text, flush=True)

    # --- initialise --------------------------------------------------------------

    def initialise(self):
        """Start-up (:meth:`start`); a checkpointed scene then writes the checkpoint of
        increment 0, where a cutback or a resume of increment 1 begins."""
        self.start()
        self.balls = self.dem.lmp.natoms
        if self.checkpointed:
            self.increment_done(0)

    def start(self):
        self.open()
        self.fill()
        self.settle("settle")

    def open(self, piston_at: float | None = None, point: checkpoint.Point | None = None):
        """Walls (the piston at x = ``piston_at``, default the tube end), LIGGGHTS, contact
        computes and, if the case asks for it, the accelerator; no particles yet, or
        those of the checkpoint ``point``."""
        case, tube, p = self.case, self.case.tube, self.case.particles
        self.out.mkdir(parents=True, exist_ok=True)
        walls = self.write_walls(tube.straight_length if piston_at is None else piston_at)
        lmp = Liggghts(self.comm, log=self.out / "liggghts.log", screen=self.out / "liggghts.screen")
        self.dem = Dem(lmp, wall_model="model hooke/stiffness tangential history",
                       wall_keywords="limitForce on", workdir=self.out)
        kn, kt = p.stiffness()
        if not p.frictional:
            kt = kn
        zeta = case.dem.damping
        gamma, gamma_wall = 2 * zeta * math.sqrt(2 * kn / p.mass), 2 * zeta * math.sqrt(kn / p.mass)
        self.dem.run_template(
            "setup.in", processors="* * *", skin=0.2 * p.diameter,
            box=new_box(*self.domain()) if point is None else from_restart(point.dem),
            **contact_properties(kn, kt, gamma, gamma_wall, p.friction, p.wall_friction),
            timestep=case.timestep, gravity=case.dem.gravity, thermo=case.dem.check_every)
        if case.dem.viscous_damping > 0:
            self.dem.lmp.command(f"fix viscous all viscous {case.dem.viscous_damping * p.mass!r}")
        if case.accelerator.mode != "off":
            self.start_accelerator(gamma, gamma_wall)
        self.dem.define_pair_computes()
        self.dem.set_walls(walls)
        if point is not None:
            # The run 0 every increment ends with (measure): it takes up the restart
            # file's last per-atom data (pair contact histories), without which LIGGGHTS
            # refuses the next wall update's reset_timestep.
            self.dem.refresh()

    def domain(self) -> tuple[float, ...]:
        """LIGGGHTS' box (xlo, xhi, ylo, yhi, zlo, zhi) in m: the straight tube and a margin."""
        tube = self.case.tube
        margin, ri = 2 * self.case.particles.diameter, tube.bore_radius
        return -margin, tube.straight_length + margin, -ri - margin, ri + margin, -ri - margin, ri + margin

    def start_accelerator(self, gamma: float, gamma_wall: float):
        """The accelerator, with the commands that switch all damping off and on again."""
        case, p, a = self.case, self.case.particles, self.case.accelerator
        kn, kt = p.stiffness()
        quiet, loud = damping_commands(0.0, 0.0), damping_commands(gamma, gamma_wall)
        if case.dem.viscous_damping > 0:
            quiet += "\nunfix viscous"
            loud += f"\nfix viscous all viscous {case.dem.viscous_damping * p.mass!r}"
        self.accelerator = Accelerator(
            self.dem, Material(kn, kt, p.friction, p.wall_friction),
            AcceleratorSettings(a.mode, a.tolerance, a.window, a.trigger_fraction, a.max_pushes, a.linear_solver,
                                a.write_history, a.geometric),
            case.timestep, quiet=quiet, loud=loud, say=self.say, modes=None if case.half else tube_spin)

    def write_walls(self, piston_at: float) -> dict[str, Path]:
        """Tube bore, bottom cap and piston (its face at x = ``piston_at``) as STL files;
        for a half model the caps are half discs and the symmetry plane is added."""
        tube = self.case.tube
        n, half = tube.wall_segments, self.case.half
        ri = tube.bore_radius
        meshes = {"tube": self.bore_mesh(),
                  "bottom": disc(ri, [0, 0, 0], [1, 0, 0], n, half),
                  "piston": disc(ri, [piston_at, 0, 0], [-1, 0, 0], n, half)}
        if half:
            meshes[SYMMETRY_WALL] = self.symmetry_plane()
        return self.write_meshes(meshes)

    def symmetry_plane(self) -> TriMesh:
        """The half model's cut, z = 0 over the LIGGGHTS box, in squares of 4 ball diameters."""
        xlo, xhi, ylo, yhi, *_ = self.domain()
        return plane((xlo, ylo), (xhi, yhi), 4 * self.case.particles.diameter)

    def write_meshes(self, meshes: dict[str, TriMesh]) -> dict[str, Path]:
        """Each wall mesh as DIR/wall_<name>.stl (on rank 0); their paths."""
        paths = {k: self.out / f"wall_{k}.stl" for k in meshes}
        if self.root:
            for k, m in meshes.items():
                m.write_stl(paths[k])
        self.comm.Barrier()
        return paths

    def bore_mesh(self) -> TriMesh:
        """The rigid tube bore (m)."""
        tube = self.case.tube
        return tube_wall(tube.bore_radius, Centreline(tube.straight_length), tube.wall_segments)

    def fill(self):
        """Place the balls shrunk to a loose packing, then grow them to full size in LIGGGHTS."""
        case, tube, p = self.case, self.case.tube, self.case.particles
        n = case.particle_count
        r = p.diameter / 2
        ri, length = tube.bore_radius, tube.straight_length
        r_ins = min(r, (INSERT_FRACTION * ri ** 2 * length / case.mirror / n * 3 / 4) ** (1 / 3))
        self.say(f"fill: inserting {n} balls of diameter {2 * r_ins * 1e3:.3f} mm, "
                 f"growing to {p.diameter * 1e3:.3f} mm")
        try:
            x = random_cylinder_packing(n // 2 if case.mirrored else n, r_ins, ri, 0.0, length, case.dem.seed,
                                        half=case.mirrored or case.half)
        except ValueError as e:
            raise SceneError(f"particles: {e} in the bore; lower particles.fill_fraction or "
                             "particles.count") from None
        if case.mirrored:
            x = np.r_[x, x * [1.0, 1.0, -1.0]]
        self.place(x, 2 * r_ins)
        for k in range(1, GROW_STAGES + 1):
            d = 2 * (r_ins + (r - r_ins) * k / GROW_STAGES)
            self.dem.lmp.command(f"set group all diameter {d!r} density {p.density!r}")
            self.dem.run(GROW_STEPS)

    def place(self, x: np.ndarray, diameter: float):
        """Balls of ``diameter`` at the centres ``x`` (n, 3), at rest."""
        self.dem.lmp.commands("\n".join(f"create_atoms {BALL} single {p[0]!r} {p[1]!r} {p[2]!r} units box"
                                        for p in x))
        if self.dem.lmp.natoms != len(x):
            raise SceneError(f"particles: LIGGGHTS created {self.dem.lmp.natoms} of {len(x)} balls")
        self.dem.lmp.command(f"set group all diameter {diameter!r} density {self.case.particles.density!r}")

    def measure(self) -> dict:
        """Contacts, wall forces and the unbalanced ratio of the present state."""
        pairs, walls = self.dem.contacts()
        net = self.dem.net_forces()
        self.ratio = unbalanced_ratio(net, [pairs.force, walls.force])
        return {"pairs": pairs, "walls": walls, "ratio": self.ratio}

    def settle(self, label: str, min_time: float = 0.0, max_time: float | None = None) -> dict:
        """Run until the unbalanced ratio is below ``dem.settle_tolerance`` (after ``min_time``)."""
        case = self.case
        max_time = case.dem.max_settle_time if max_time is None else max_time
        if self.accelerator is not None:
            return self.accelerated_settle(label, max_time)
        steps = case.dem.check_every
        t = 0.0
        while True:
            self.dem.run(steps)
            t += steps * case.timestep
            state = self.measure()
            ke = self.dem.lmp.compute_scalar("ke")
            self.say(f"{label}: t = {t * 1e3:8.3f} ms  unbalanced ratio = {state['ratio']:.3e}  "
                     f"KE = {ke:.3e} J  contacts = {len(state['pairs'])} + {len(state['walls'])} wall")
            if not math.isfinite(state["ratio"]):
                raise SceneError(f"{label}: the unbalanced ratio is {state['ratio']} (no contact forces)")
            if t >= min_time and state["ratio"] < case.dem.settle_tolerance:
                state["converged"] = True
                return state
            if t >= max_time:
                self.say(f"{label}: max time {max_time * 1e3:g} ms reached above tolerance "
                         f"{case.dem.settle_tolerance:g}")
                state["converged"] = False
                return state

    def accelerated_settle(self, label: str, max_time: float) -> dict:
        """Dynamics and static solves (orchestrator.accelerator) to accelerator.tolerance."""
        acc = self.accelerator
        first = len(acc.stages)
        try:
            if self.faults.due("accelerator", self.increments_done + 1):
                raise RuntimeError("injected fault (ORCHESTRATOR_FAULT)")
            result = acc.relax(max(1, round(max_time / self.case.timestep)), label)
        except (SceneError, KeyboardInterrupt):
            raise
        except Exception as e:
            raise Divergence("accelerator failed", f"{label}: {type(e).__name__}: {e}") from e
        if self.root:
            for row in acc.stages[first:]:
                self.history.append({"increment": self.increments_done, **row}, group="accelerator")
        state = self.measure()
        self.say(f"{label}: unbalanced ratio {state['ratio']:.3e} after {result['steps']} LIGGGHTS steps "
                 f"and {sum(r['kind'] == 'solve' for r in acc.stages[first:])} solves"
                 + ("" if result["converged"] else f", above tolerance {acc.settings.tolerance:g}"))
        state["converged"] = result["converged"]
        return state

    def check(self, label: str, state: dict):
        """Raise :class:`Divergence` if the relaxed state ``state`` is not usable: NaN or
        Inf in the balls' positions or velocities, balls lost from LIGGGHTS' box, a pair or
        wall overlap above dem.max_overlap × the ball radius. Faults planned for this
        increment (orchestrator.faults) are injected first."""
        k, dem = self.increments_done + 1, self.dem
        if self.faults.due("nan", k):
            v = dem.velocities()
            v[0] = np.nan
            dem.set_velocities(v)
        if self.faults.due("lost", k):
            x = dem.positions()
            x[0] = [self.domain()[1] + self.case.particles.diameter, 0.0, 0.0]
            dem.set_positions(x)
            dem.run(1)
        if self.faults.due("overlap", k):
            x = dem.positions()
            x[1] = x[0] + [0.0, 0.0, 1.4 * self.case.particles.diameter / 2]
            dem.set_positions(x)
            state.update(self.measure())
        if dem.lmp.natoms < self.balls:
            raise Divergence("particles lost", f"{label}: {self.balls - dem.lmp.natoms} of {self.balls} balls left "
                                               "LIGGGHTS' box")
        if not (np.isfinite(dem.positions()).all() and np.isfinite(dem.velocities()).all()):
            raise Divergence("non-finite state", f"{label}: NaN or Inf in the balls' positions or velocities")
        overlaps = np.r_[state["pairs"].overlap, state["walls"].overlap, 0.0]
        largest = overlaps.max() / (self.case.particles.diameter / 2)
        if largest > self.case.dem.max_overlap:
            raise Divergence("overlap above limit", f"{label}: an overlap of {largest:.3g} × the ball radius "
                                                    f"(dem.max_overlap = {self.case.dem.max_overlap:g})")

    def inject_solver_faults(self, k: int):
        """The faults that end the solver process (faults.py): a LIGGGHTS ERROR, a crash."""
        if self.faults.due("liggghts", k):
            self.dem.lmp.command("fix injected all no_such_fix_style")
        if self.faults.due("segfault", k):
            os.kill(os.getpid(), signal.SIGSEGV)

    # --- increments --------------------------------------------------------------

    def solve_increments(self):
        """Increments to the full stroke, each of ``step`` (load.stroke / load.increments).
        A checkpointed scene cuts an increment that diverges back (:meth:`cut_back`) and
        grows the step again by 1.5 after each success, as ABAQUS does; elsewhere a
        divergence ends the run."""
        if self.case.scene == "settle":
            return
        from tqdm import tqdm

        load = self.case.load
        nominal = load.stroke / load.increments
        mm = 1e3
        bar = tqdm(total=round(load.stroke * mm, 6), initial=round(self.stroke * mm, 6), unit="mm",
                   desc=self.case.scene, disable=not self.root,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} mm [{elapsed}<{remaining}"
                              "{postfix}]")
        cuts = 0
        while self.stroke < load.stroke * (1 - 1e-9):
            k = self.increments_done + 1
            target = min(self.stroke + self.step, load.stroke)
            if load.stroke - target < 1e-6 * nominal:
                target = load.stroke
            try:
                self.solve_increment(k, target)
            except Divergence as e:
                if not self.checkpointed:
                    raise
                cuts += 1
                self.cut_back(k, target, e, cuts)
                continue
            cuts = 0
            bar.set_postfix_str(f"increment {k}, forming force {self.last_row['piston_force']:.4g} N", refresh=False)
            bar.n = round(target * mm, 6)      # the stroke itself, not a float sum that can pass the total
            bar.refresh()
            self.stroke = target
            self.step = min(nominal, 1.5 * self.step)
            self.increment_done(k)
        bar.close()

    def cut_back(self, k: int, target: float, error: Divergence, cuts: int):
        """Increment k towards ``target`` (m) diverged: back to the last checkpoint, the step
        halved, the cutback in history group ``cutbacks``; a SceneError naming the cause
        once load.max_cutbacks are exceeded in a row."""
        load = self.case.load
        row = {"increment": k, "stroke_from": self.stroke, "stroke_to": target, "cause": error.cause,
               "message": str(error), "in_a_row": cuts}
        self.say(f"cutback: increment {k} ({self.stroke * 1e3:.3f} → {target * 1e3:.3f} mm): {error}")
        if cuts > load.max_cutbacks:
            point = checkpoint.latest(self.out, arrays=False)
            raise SceneError(f"{error.cause} in increment {k} at stroke {self.stroke * 1e3:.3f} mm after "
                             f"{load.max_cutbacks} cutbacks ({error}); last good checkpoint: increment "
                             f"{point.increment} in {point.folder}")
        point = checkpoint.latest(self.out)
        step, cutbacks = self.step / 2, self.cutbacks + [row]
        self.close()
        self.resume(point)
        self.step, self.cutbacks = step, cutbacks
        if self.root:
            self.history.append(row, group="cutbacks")

    def increment_done(self, k: int):
        """Count increment k as done and write summary.json as it stands (status "running"),
        so a run that is killed (out of memory, say) keeps what it reached; then the
        checkpoint of increment k."""
        self.increments_done = k
        summary = self.summary("running")      # collective: every rank takes part
        if self.root:
            write_json(self.out / "summary.json", summary)
        if self.checkpointed:
            t = time.perf_counter()
            values, arrays = self.checkpoint_state()
            checkpoint.write(self.out, k, json.loads(self.case.json()), values, arrays, self.dem.write_restart,
                             [self.out / name for name in self.outputs], self.comm)
            self.say(f"checkpoint: increment {k} in {self.out / checkpoint.FOLDER} ({time.perf_counter() - t:.2f} s)")

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """What a resumed run needs besides LIGGGHTS' restart file: values (JSON) and arrays."""
        stages = [] if self.accelerator is None else self.accelerator.stages
        return {"increments_done": self.increments_done, "stroke": self.stroke, "step": self.step,
                "cutbacks": self.cutbacks, "balls": self.balls, "last_row": self.last_row, "ratio": self.ratio,
                "dem_time_s": self.dem.run_time, **self.clocks(), "accelerator_stages": stages}, {}

    def clocks(self) -> dict:
        """Wall time and this process's CPU time since the run began (s), resumes included."""
        return {"elapsed_s": time.perf_counter() - self.t0, "cpu_time_s": time.process_time() - self.cpu0}

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        """The scene's values of :meth:`checkpoint_state` (before :meth:`open`)."""
        self.increments_done, self.ratio = values["increments_done"], values["ratio"]
        self.stroke, self.step, self.cutbacks = values["stroke"], values["step"], values["cutbacks"]
        self.balls, self.last_row = values["balls"], values["last_row"]
        self.t0 = time.perf_counter() - values["elapsed_s"]
        self.cpu0 = time.process_time() - values["cpu_time_s"]

    def resume(self, point: checkpoint.Point):
        """Instead of :meth:`initialise`: the state of the checkpoint ``point``, the outputs
        as they were then (LIGGGHTS' logs until then kept as liggghts.*.K)."""
        self.restore_state(point.values, point.arrays)
        k = point.increment
        if self.root:
            checkpoint.restore_outputs(point, self.out, list(self.outputs))
            for name in ("liggghts.log", "liggghts.screen"):
                kept = [self.out / f"{name}.{k}{'' if n == 0 else f'-{n}'}" for n in range(1000)]
                if (self.out / name).is_file():
                    os.replace(self.out / name, next(p for p in kept if not p.exists()))
        self.comm.Barrier()
        load = self.case.load
        self.open(self.case.tube.straight_length - self.stroke, point)
        self.dem.run_time = point.values["dem_time_s"]
        if self.accelerator is not None:
            self.accelerator.stages = point.values["accelerator_stages"]
        self.say(f"resume: from the checkpoint of increment {k} ({point.folder}), stroke "
                 f"{self.stroke * 1e3:.3f} of {load.stroke * 1e3:.3f} mm, {self.dem.lmp.natoms} balls")

    def solve_increment(self, k: int, stroke: float) -> dict:
        """The piston advances to ``stroke`` (m), the filler relaxes, the state is checked
        and recorded."""
        case, load = self.case, self.case.load
        self.inject_solver_faults(k)
        self.move_piston(stroke - self.stroke)
        label = f"increment {k} (stroke {stroke * 1e3:.4g} mm)"
        state = self.settle(label, min_time=load.relax_time, max_time=max(load.relax_time, case.dem.max_settle_time))
        self.check(label, state)
        self.record(stroke, state)
        return state

    def move_piston(self, distance: float, speed: float | None = None):
        """Move the piston ``distance`` (m) down the tube at ``speed`` (m/s; default load.piston_speed)."""
        case, lmp = self.case, self.dem.lmp
        speed = case.load.piston_speed if speed is None else speed
        if not self.piston_fix:
            # One move/mesh fix for the whole stroke, its velocity a variable: set to the
            # piston speed while moving and to 0 while relaxing (a removed move/mesh fix
            # would leave the wall's velocity behind).
            lmp.commands("variable piston_vx equal 0\nvariable zero equal 0\n"
                         "fix piston all move/mesh mesh wall_piston linear/variable v_piston_vx v_zero v_zero")
            self.piston_fix = True
        moves = max(1, round(abs(distance) / (speed * case.timestep)))
        lmp.command(f"variable piston_vx equal {-distance / (moves * case.timestep)!r}")
        self.dem.run(moves)
        lmp.command("variable piston_vx equal 0")

    def whole(self, force: np.ndarray) -> np.ndarray:
        """A force (3,) on the modelled part as the whole tube's: a half model's x and y
        doubled and z (the mirror half's opposite) dropped."""
        return force * ([2.0, 2.0, 0.0] if self.case.half else 1.0)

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
        row = {"stroke": stroke, "piston_force": piston[0], "bottom_force": -bottom[0],
               "wall_axial_force": self.whole(force_on_wall.sum(axis=0))[0], "unbalanced_ratio": state["ratio"],
               "pair_contacts": len(state["pairs"]), "wall_contacts": len(walls),
               "wall_pressure": pressure, "converged": state["converged"],
               **self.clocks(), "dem_time_s": self.dem.run_time}
        self.say(f"  stroke {stroke * 1e3:.4f} mm: piston force {piston[0]:.4g} N, "
                 f"bottom force {-bottom[0]:.4g} N, wall mean pressure {pressure.mean():.4g} Pa")
        if self.root:
            self.history.append(row, bin_centres=0.5 * (edges[1:] + edges[:-1]))
        self.last_row = row

    # --- finalise ----------------------------------------------------------------

    def summary(self, status: str = "ok", reason: str | None = None) -> dict:
        dem = self.dem
        pairs, walls = dem.contact_counts() if dem is not None else (0, 0)
        return {
            "status": status, "reason": reason,
            "case": str(self.case_path), "scene": self.case.scene,
            "accelerator": self.case.accelerator.mode,
            "particles": dem.lmp.natoms if dem is not None else 0,
            "contacts": {"pair": pairs, "wall": walls, "total": pairs + walls},
            "increments_done": self.increments_done,
            "wall_time_s": time.perf_counter() - self.t0,
            "cpu_time_s": time.process_time() - self.cpu0,
            "dem_time_s": dem.run_time if dem is not None else 0.0,
            "final_unbalanced_ratio": self.ratio,
            "unbalanced_ratio_definition": "mean over particles of |net force| / mean |contact force| "
                                           "(pair and wall contacts), as YADE's unbalancedForce",
            "mpi_ranks": self.comm.size,
            "accelerator_stages": self.accelerator_summary(),
            "cutbacks": {"count": len(self.cutbacks), "causes": sorted({c["cause"] for c in self.cutbacks}),
                         "max_in_a_row": self.case.load.max_cutbacks},
            "model": model_block(self.case),
        }

    def accelerator_summary(self) -> dict | None:
        """Counts and times of the accelerator's stages (history.h5, group accelerator)."""
        if self.accelerator is None:
            return None
        stages = self.accelerator.stages
        solves = [r for r in stages if r["kind"] == "solve"]
        return {"total": len(stages), "solves": len(solves),
                "solves_kept": sum(not r["reverted"] for r in solves),
                "solve_time_s": sum(r["solve_time_s"] for r in solves),
                "newton_iterations": sum(r["newton_iterations"] for r in solves),
                "settings": self.accelerator.settings_block(),
                "tangential_history": ("eq. 3.2 moves centres only: LIGGGHTS' tangential history is kept "
                                       "and enters the load" if self.case.accelerator.mode == "eq3.2" else
                                       "eq. 3.1 writes the tangential increments into LIGGGHTS' history "
                                       "(one undamped step)" if self.case.accelerator.write_history else
                                       "eq. 3.1 with write_history = false: history frozen")}

    def close(self):
        """Close LIGGGHTS (a cutback reopens it from a checkpoint)."""
        self.dem.lmp.close()

    def finalise(self):
        summary = self.summary()
        if self.root:
            if self.case.scene == "compress":
                from orchestrator.plots import plot_compress
                plot_compress(self.out / "history.h5", self.out / "compress.png")
            write_json(self.out / "summary.json", summary)
            self.say(f"wrote {self.out / 'summary.json'}")
        self.dem.lmp.close()
        return summary


class SceneError(RuntimeError):
    """A scene that cannot go on, with a message for the user."""


class Divergence(SceneError):
    """An increment gone wrong in a way a smaller one may avoid; ``cause`` names it."""

    def __init__(self, cause: str, detail: str):
        super().__init__(f"{cause}: {detail}")
        self.cause = cause
