"""The ball filler in LIGGGHTS: what every scene does with it. LIGGGHTS opened with the
case's contact model, the balls placed and grown, relaxed (by damped dynamics or the
accelerator) and checked; the hooks the run lifecycle (:mod:`orchestrator.stage`) calls.

A scene subclass gives the walls (:meth:`FillerScene.domain`, its own ``write_walls``),
``start`` (initialise), ``reopen`` (from a checkpoint) and ``increment``. Units: SI.
"""
from __future__ import annotations

import contextlib
import math
import os
import signal
from pathlib import Path

import numpy as np
from mpi4py import MPI

from adapters.constants import SYMMETRY_WALL
from adapters.dem import Dem, contact_properties, from_restart, new_box, unbalanced_ratio
from adapters.liggghts import Liggghts
from meshes.tube import TriMesh, plane
from orchestrator import summary
from orchestrator.accelerator import Accelerator
from orchestrator.case import Case
from orchestrator.faults import Faults
from orchestrator.output import History
from orchestrator.packing import random_cylinder_packing
from orchestrator.progress import Progress, phase

INSERT_FRACTION = 0.3    # volume fraction at which the shrunk balls are placed
GROW_STAGES = 40         # diameter growth in this many equal steps
GROW_STEPS = 60          # LIGGGHTS steps per growth stage


class SceneError(RuntimeError):
    """A scene that cannot go on, with a message for the user."""


class Divergence(SceneError):
    """An increment gone wrong in a way a smaller one may avoid; ``cause`` names it."""

    def __init__(self, cause: str, detail: str):
        super().__init__(f"{cause}: {detail}")
        self.cause = cause


def friction_mobilisation(axial: float, normal: float, friction: float) -> float:
    """How much of its Coulomb limit the bore's friction carries: |wall axial force| /
    (μ_w × wall normal force), 0 to 1 (N, N, -); NaN without a normal force or friction.
    A steadily pushed column slides along the wall at 1; a column that sprang back
    after the piston stopped carries little. With the sum of the contacts' tangential
    force magnitudes as ``axial``, the share of their Coulomb limit the contacts use."""
    limit = friction * normal
    return abs(axial) / limit if limit > 0 else math.nan


def tube_spin(x: np.ndarray, rotations: bool) -> np.ndarray | None:
    """The spin of the whole packing about the straight tube's axis (x), in ΔU's layout:
    without tangential springs (eq. 3.2) no round wall resists it, so it is excluded (a
    half model's symmetry plane resists it: no mode there)."""
    if rotations:
        return None
    return np.stack([np.zeros(len(x)), -x[:, 2], x[:, 1]], 1).reshape(1, -1)


class FillerScene:
    """Balls in LIGGGHTS behind the walls a subclass writes.

    ``checkpointed`` scenes write a checkpoint after every increment and can be resumed;
    ``outputs`` are the growing outputs a checkpoint keeps a copy of; ``driven`` scenes
    have increments (a piston or a punch)."""

    checkpointed = False
    driven = True
    outputs = ("history.h5",)

    def __init__(self, case: Case, case_path: Path, out: Path, progress: Progress | None = None,
                 comm: MPI.Comm = MPI.COMM_WORLD):
        self.case, self.case_path, self.out, self.comm = case, case_path, Path(out), comm
        self.contact = case.contact_model
        self.progress = progress or Progress(step=case.load.stroke / case.load.increments)
        self.root = comm.rank == 0
        self.history = History(self.out / "history.h5") if self.root else None
        self.balls = 0                     # LIGGGHTS' ball count after the fill
        self.last_row: dict | None = None
        self.faults = Faults()
        self.ratio = float("nan")
        self.dem: Dem | None = None
        self.accelerator: Accelerator | None = None
        self.relaxations: list[dict] = []   # every settle's label, final ratio and whether it reached the tolerance

    def say(self, text: str):
        if self.root:
            print(text, flush=True)

    @property
    def attempt(self) -> int:
        """The increment being solved (the faults planned for it are due)."""
        return self.progress.increments_done + 1

    # --- LIGGGHTS ------------------------------------------------------------------

    def domain(self) -> tuple[float, ...]:
        """LIGGGHTS' box (xlo, xhi, ylo, yhi, zlo, zhi) in m."""
        raise NotImplementedError

    def open_dem(self, walls: dict[str, Path], point=None, restart: Path | None = None, bore: float | None = None):
        """LIGGGHTS with the case's contact model, the contact computes, the walls (and a
        smooth bore of radius ``bore``, m) and, if the case asks for it, the accelerator;
        no particles yet, or those of the checkpoint ``point`` or of a LIGGGHTS
        ``restart`` file."""
        case, p, model = self.case, self.case.particles, self.contact
        lmp = Liggghts(self.comm, log=self.out / "liggghts.log", screen=self.out / "liggghts.screen")
        self.dem = Dem(lmp, wall_model="model hooke/stiffness tangential history",
                       wall_keywords="limitForce on", workdir=self.out)
        self.dem.run_template(
            "setup.in", processors="* * *", skin=0.2 * p.diameter,
            box=from_restart(point.dem) if point is not None else from_restart(restart) if restart is not None
            else new_box(*self.domain()),
            **contact_properties(model.kn, model.kt, model.gamma, model.gamma_wall, model.friction,
                                 model.wall_friction),
            timestep=model.timestep, gravity=case.dem.gravity, thermo=case.dem.check_every)
        self.dem.set_drag(model.drag)
        if case.accelerator.mode != "off":
            self.accelerator = Accelerator(self.dem, model, case.accelerator, say=self.say,
                                           modes=None if case.half else tube_spin)
        self.dem.define_pair_computes()
        if bore is not None:      # before the walls: after a restart nothing may come between their compute and a run
            self.dem.set_cylinder("tube", bore, model.kn)
        self.dem.set_walls(walls)
        if restart is not None:
            self.dem.refresh()
        if point is not None:
            # The run 0 every increment ends with (measure): it takes up the restart
            # file's last per-atom data (pair contact histories), without which LIGGGHTS
            # refuses the next wall update's reset_timestep.
            self.dem.refresh()
            self.dem.run_time = point.values["dem_time_s"]
            if self.accelerator is not None:
                self.accelerator.stages = point.values["accelerator_stages"]

    def symmetry_plane(self) -> TriMesh:
        """The half model's cut, z = 0 over the LIGGGHTS box, in squares of 4 ball diameters."""
        xlo, xhi, ylo, yhi, *_ = self.domain()
        return plane((xlo, ylo), (xhi, yhi), 4 * self.case.particles.diameter)

    def write_meshes(self, meshes: dict[str, TriMesh]) -> dict[str, Path]:
        """Each wall mesh as DIR/wall_<name>.stl (on rank 0), a half model's symmetry
        plane added; their paths."""
        if self.case.half:
            meshes = {**meshes, SYMMETRY_WALL: self.symmetry_plane()}
        paths = {k: self.out / f"wall_{k}.stl" for k in meshes}
        if self.root:
            for k, m in meshes.items():
                m.write_stl(paths[k])
        self.comm.Barrier()
        return paths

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
            self.dem.set_size(2 * (r_ins + (r - r_ins) * k / GROW_STAGES), p.density)
            self.dem.run(GROW_STEPS)

    def place(self, x: np.ndarray, diameter: float):
        """Balls of ``diameter`` at the centres ``x`` (n, 3), at rest."""
        try:
            self.dem.add_balls(x, diameter, self.case.particles.density)
        except RuntimeError as e:
            raise SceneError(f"particles: {e}") from None

    # --- relaxation ----------------------------------------------------------------

    def measure(self) -> dict:
        """Contacts, wall forces and the unbalanced ratio of the present state."""
        pairs, walls = self.dem.contacts()
        net = self.dem.net_forces()
        self.ratio = unbalanced_ratio(net, [pairs.force, walls.force])
        return {"pairs": pairs, "walls": walls, "ratio": self.ratio}

    @property
    def tolerance(self) -> float:
        """The unbalanced ratio a relaxation aims at: the accelerator's, else dem.settle_tolerance."""
        return self.case.accelerator.tolerance if self.accelerator is not None else self.case.dem.settle_tolerance

    @phase("relax")
    def settle(self, label: str, min_time: float = 0.0, max_time: float | None = None) -> dict:
        """Relax until the unbalanced ratio is below :attr:`tolerance` (after ``min_time``),
        at most ``max_time`` (default dem.max_settle_time); the outcome is kept in
        :attr:`relaxations`, and with dem.require_relaxed one that did not reach the
        tolerance stops the run."""
        max_time = self.case.dem.max_settle_time if max_time is None else max_time
        state = self.accelerated_settle(label, max_time) if self.accelerator is not None else \
            self.damped_settle(label, min_time, max_time)
        self.relaxations.append({"label": label, "ratio": state["ratio"], "converged": state["converged"],
                                 "steps": state["steps"]})
        if not state["converged"] and self.case.dem.require_relaxed:
            raise SceneError(f"{label}: the relaxation ended at unbalanced ratio {state['ratio']:.3g}, above its "
                             f"tolerance {self.tolerance:g} (dem.require_relaxed = true)")
        return state

    def damped_settle(self, label: str, min_time: float, max_time: float) -> dict:
        """LIGGGHTS' damped dynamics, the ratio checked every dem.check_every steps."""
        case, dt = self.case, self.contact.timestep
        steps, least, most = case.dem.check_every, round(min_time / dt), round(max_time / dt)
        done = 0
        while True:
            self.dem.run(steps)
            done += steps
            t = done * dt
            state = self.measure()
            ke = self.dem.kinetic_energy()
            self.say(f"{label}: t = {t * 1e3:8.3f} ms ({done} steps)  unbalanced ratio = {state['ratio']:.3e}  "
                     f"KE = {ke:.3e} J  contacts = {len(state['pairs'])} + {len(state['walls'])} wall")
            if not math.isfinite(state["ratio"]):
                raise SceneError(f"{label}: the unbalanced ratio is {state['ratio']} (no contact forces)")
            if done >= least and state["ratio"] < case.dem.settle_tolerance:
                state.update(converged=True, steps=done)
                return state
            if done >= most:
                self.say(f"{label}: max time {max_time * 1e3:g} ms reached above tolerance "
                         f"{case.dem.settle_tolerance:g}")
                state.update(converged=False, steps=done)
                return state

    def accelerated_settle(self, label: str, max_time: float) -> dict:
        """Dynamics and static solves (orchestrator.accelerator) to accelerator.tolerance."""
        acc = self.accelerator
        first = len(acc.stages)
        try:
            if self.faults.due("accelerator", self.attempt):
                raise RuntimeError("injected fault (ORCHESTRATOR_FAULT)")
            result = acc.relax(max(1, round(max_time / self.contact.timestep)), label)
        except (SceneError, KeyboardInterrupt):
            raise
        except Exception as e:
            raise Divergence("accelerator failed", f"{label}: {type(e).__name__}: {e}") from e
        if self.root:
            for row in acc.stages[first:]:
                self.history.append({"increment": self.progress.increments_done, **row}, group="accelerator")
        state = self.measure()
        self.say(f"{label}: unbalanced ratio {state['ratio']:.3e} after {result['steps']} LIGGGHTS steps "
                 f"and {sum(r['kind'] == 'solve' for r in acc.stages[first:])} solves"
                 + ("" if result["converged"] else f", above tolerance {acc.settings.tolerance:g}"))
        state.update(converged=result["converged"], steps=result["steps"])
        return state

    def relax(self, label: str, least: float | None = None) -> dict:
        """An increment's relaxation: at least ``least`` (s; default load.relax_time), at
        most dem.max_settle_time (or load.relax_time, if longer), then checked (:meth:`check`)."""
        load = self.case.load
        least = load.relax_time if least is None else least
        state = self.settle(label, min_time=least, max_time=max(load.relax_time, self.case.dem.max_settle_time))
        self.check(label, state)
        return state

    def check(self, label: str, state: dict):
        """Raise :class:`Divergence` if the relaxed state ``state`` is not usable: NaN or
        Inf in the balls' positions or velocities, balls lost from LIGGGHTS' box, a pair or
        wall overlap above dem.max_overlap × the ball radius. Faults planned for this
        increment (orchestrator.faults) are injected first."""
        k, dem = self.attempt, self.dem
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

    def whole(self, force: np.ndarray) -> np.ndarray:
        """A force (3,) on the modelled part as the whole tube's: a half model's x and y
        doubled and z (the mirror half's opposite) dropped."""
        return force * ([2.0, 2.0, 0.0] if self.case.half else 1.0)

    # --- the lifecycle's hooks -------------------------------------------------------

    def initialise(self):
        """The scene's start-up (:meth:`start`); the balls it ends with are the ones
        :meth:`check` counts from then on."""
        self.start()
        self.balls = self.dem.lmp.natoms

    def start(self):
        """Walls, LIGGGHTS, the fill and its settle (and what the scene does before its
        first increment)."""
        raise NotImplementedError

    def reopen(self, point):
        """Instead of :meth:`start`: the solvers as of the checkpoint ``point``."""
        raise NotImplementedError

    def increment(self, k: int, stroke: float) -> dict:
        """Increment k to the stroke ``stroke`` (m); its history row. Raises Divergence."""
        raise NotImplementedError

    def headline(self) -> str:
        """The last increment's result for the progress bar."""
        raise NotImplementedError

    def results(self) -> dict:
        """The run's headline results for summary.json (SI, named with their units)."""
        return {}

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        """What a resumed run needs besides LIGGGHTS' restart file: values (JSON) and arrays."""
        stages = [] if self.accelerator is None else self.accelerator.stages
        return {"balls": self.balls, "last_row": self.last_row, "ratio": self.ratio, "dem_time_s": self.dem.run_time,
                "accelerator_stages": stages, "relaxations": self.relaxations}, {}

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        """The scene's values of :meth:`checkpoint_state` (before :meth:`reopen`)."""
        self.ratio, self.balls, self.last_row = values["ratio"], values["balls"], values["last_row"]
        self.relaxations = values["relaxations"]

    @contextlib.contextmanager
    def outputs_closed(self):
        """The growing outputs closed while a checkpoint copies them."""
        yield

    def write_restart(self, path: Path):
        self.dem.write_restart(path)

    def close(self):
        """Close LIGGGHTS (a cutback reopens it from a checkpoint)."""
        self.dem.lmp.close()

    def finish(self):
        """Plots and files of the finished run (rank 0 only where a subclass says)."""

    def summary(self, status: str) -> dict:
        """The scene's part of summary.json for a run ending (or going on) with ``status``."""
        dem = self.dem
        pairs, walls = dem.contact_counts() if dem is not None else (0, 0)
        return {
            "accelerator": self.case.accelerator.mode,
            "particles": dem.lmp.natoms if dem is not None else 0,
            "contacts": {"pair": pairs, "wall": walls, "total": pairs + walls},
            "dem_time_s": dem.run_time if dem is not None else 0.0,
            "final_unbalanced_ratio": self.ratio,
            "unbalanced_ratio_definition": "mean over particles of |net force| / mean |contact force| "
                                           "(pair and wall contacts), as YADE's unbalancedForce",
            "accelerator_stages": None if self.accelerator is None else summary.accelerator_stages(
                self.accelerator.stages, self.accelerator.settings_block(), self.case.accelerator.mode,
                self.case.accelerator.write_history),
            "model": summary.dem_model(self.case, self.contact),
            "relaxation": summary.relaxation(self.relaxations, self.tolerance),
            "results": self.results() if self.last_row is not None else {},
        }
