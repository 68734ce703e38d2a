"""The run lifecycle, as Kratos' ``AnalysisStage``: initialise (or resume) → increments
(cutback, checkpoint) → finalise. The stage owns the progress (:mod:`orchestrator.progress`),
the loop, the checkpoints and the summary; the scene (:mod:`orchestrator.scenes`) owns
the physics and is called through its hooks: ``initialise``, ``reopen``, ``increment``,
``checkpoint_state``/``restore_state``, ``finish``, ``summary``, ``close``.

Increments run to the full stroke, each of ``load.stroke / load.increments``. A
checkpointed scene's increment that diverges is cut back (the step halved, the run back
at the last checkpoint), the step growing again by 1.5 after each success, as ABAQUS
does; elsewhere a divergence ends the run. Units: SI.
"""
from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from mpi4py import MPI

from orchestrator import checkpoint
from orchestrator.case import Case
from orchestrator.output import write_json
from orchestrator.progress import Progress
from orchestrator.scenes.filler import Divergence, FillerScene, SceneError
from orchestrator.summary import shortfalls


def scene_class(name: str) -> type[FillerScene]:
    """The scene of a case's ``scene`` (the coupled ones import dolfinx)."""
    if name == "bulge":
        from orchestrator.scenes.bulge import BulgeScene
        return BulgeScene
    if name == "elbow":
        from orchestrator.scenes.elbow import ElbowScene
        return ElbowScene
    from orchestrator.scenes.compress import CompressScene
    return CompressScene


class Stage:
    """One run of a case into the folder ``out``."""

    def __init__(self, case: Case, case_path: Path, out: Path, comm: MPI.Comm = MPI.COMM_WORLD):
        self.case, self.case_path, self.out, self.comm = case, case_path, Path(out), comm
        self.root = comm.rank == 0
        self.progress = Progress(step=case.load.stroke / case.load.increments)
        self.scene = scene_class(case.scene)(case, case_path, out, self.progress, comm)

    def say(self, text: str):
        if self.root:
            print(text, flush=True)

    def run(self, resume: bool = False) -> dict:
        """The whole run; its summary. Raises SceneError where the scene cannot go on."""
        if resume:
            self.resume(checkpoint.latest(self.out))
        else:
            self.initialise()
        self.increments()
        return self.finalise()

    # --- initialise / resume -------------------------------------------------------

    def initialise(self):
        """The scene's start-up; a checkpointed scene then writes the checkpoint of
        increment 0, where a cutback or a resume of increment 1 begins."""
        self.scene.initialise()
        if self.scene.checkpointed:
            self.increment_done(0)

    def resume(self, point: checkpoint.Point):
        """Instead of :meth:`initialise`: the state of the checkpoint ``point``, the outputs
        as they were then (LIGGGHTS' logs until then kept as liggghts.*.K)."""
        self.progress.restore(point.values)
        self.scene.restore_state(point.values, point.arrays)
        k = point.increment
        if self.root:
            checkpoint.restore_outputs(point, self.out, list(self.scene.outputs))
            for name in ("liggghts.log", "liggghts.screen"):
                kept = [self.out / f"{name}.{k}{'' if n == 0 else f'-{n}'}" for n in range(1000)]
                if (self.out / name).is_file():
                    os.replace(self.out / name, next(p for p in kept if not p.exists()))
        self.comm.Barrier()
        self.scene.reopen(point)
        load = self.case.load
        self.say(f"resume: from the checkpoint of increment {k} ({point.folder}), stroke "
                 f"{self.progress.stroke * 1e3:.3f} of {load.stroke * 1e3:.3f} mm, {self.scene.dem.lmp.natoms} balls")

    # --- increments ----------------------------------------------------------------

    def increments(self):
        """Increments to the full stroke (the module docstring), with a progress bar."""
        if not self.scene.driven:
            return
        from tqdm import tqdm

        p, load = self.progress, self.case.load
        nominal = load.stroke / load.increments
        mm = 1e3
        bar = tqdm(total=round(load.stroke * mm, 6), initial=round(p.stroke * mm, 6), unit="mm",
                   desc=self.case.scene, disable=not self.root,
                   bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.2f}/{total:.2f} mm [{elapsed}<{remaining}"
                              "{postfix}]")
        cuts = 0
        while p.stroke < load.stroke * (1 - 1e-9):
            k = p.increments_done + 1
            target = min(p.stroke + p.step, load.stroke)
            if load.stroke - target < 1e-6 * nominal:
                target = load.stroke
            try:
                self.scene.increment(k, target)
            except Divergence as e:
                if not self.scene.checkpointed:
                    raise
                cuts += 1
                self.cut_back(k, target, e, cuts)
                continue
            cuts = 0
            bar.set_postfix_str(f"increment {k}, {self.scene.headline()}", refresh=False)
            bar.n = round(target * mm, 6)      # the stroke itself, not a float sum that can pass the total
            bar.refresh()
            p.stroke = target
            p.step = min(nominal, 1.5 * p.step)
            self.increment_done(k)
        bar.close()

    def cut_back(self, k: int, target: float, error: Divergence, cuts: int):
        """Increment k towards ``target`` (m) diverged: back to the last checkpoint, the step
        halved, the cutback in history group ``cutbacks``; a SceneError naming the cause
        once load.max_cutbacks are exceeded in a row."""
        p, load = self.progress, self.case.load
        row = {"increment": k, "stroke_from": p.stroke, "stroke_to": target, "cause": error.cause,
               "message": str(error), "in_a_row": cuts}
        self.say(f"cutback: increment {k} ({p.stroke * 1e3:.3f} → {target * 1e3:.3f} mm): {error}")
        if cuts > load.max_cutbacks:
            point = checkpoint.latest(self.out, arrays=False)
            raise SceneError(f"{error.cause} in increment {k} at stroke {p.stroke * 1e3:.3f} mm after "
                             f"{load.max_cutbacks} cutbacks ({error}); last good checkpoint: increment "
                             f"{point.increment} in {point.folder}")
        point = checkpoint.latest(self.out)
        step, cutbacks = p.step / 2, p.cutbacks + [row]
        self.scene.close()
        self.resume(point)
        p.step, p.cutbacks = step, cutbacks
        if self.root:
            self.scene.history.append(row, group="cutbacks")

    def increment_done(self, k: int):
        """Count increment k as done and write summary.json as it stands (status "running"),
        so a run that is killed (out of memory, say) keeps what it reached; then the
        checkpoint of increment k."""
        self.progress.increments_done = k
        with self.progress.phase("summary"):
            summary = self.summary("running")      # collective: every rank takes part
            if self.root:
                write_json(self.out / "summary.json", summary)
        if self.scene.checkpointed:
            t = time.perf_counter()
            with self.progress.phase("checkpoint"), self.scene.outputs_closed():
                values, arrays = self.scene.checkpoint_state()
                checkpoint.write(self.out, k, json.loads(self.case.json()), {**self.progress.values(), **values},
                                 arrays, self.scene.write_restart, [self.out / name for name in self.scene.outputs],
                                 self.comm)
            self.say(f"checkpoint: increment {k} in {self.out / checkpoint.FOLDER} ({time.perf_counter() - t:.2f} s)")

    # --- finalise ------------------------------------------------------------------

    def summary(self, status: str = "ok", reason: str | None = None) -> dict:
        """summary.json: how the run went (the stage's part) and what it found (the scene's). Collective."""
        p, clocks = self.progress, self.progress.clocks()
        out = {"status": status, "reason": reason, "case": str(self.case_path), "scene": self.case.scene,
               "increments_done": p.increments_done, "wall_time_s": clocks["elapsed_s"],
               "cpu_time_s": clocks["cpu_time_s"], "phases_s": p.profile(), "mpi_ranks": self.comm.size,
               "cutbacks": {"count": len(p.cutbacks), "causes": sorted({c["cause"] for c in p.cutbacks}),
                            "max_in_a_row": self.case.load.max_cutbacks}}
        out.update(self.scene.summary(status))
        if status == "ok":       # the scene's word for it ("completed"), qualified by what the run fell short of
            out["status"] = ", ".join([out["status"], *shortfalls(out)])
        return out

    def finalise(self) -> dict:
        """The scene's plots and files, summary.json, the solvers closed."""
        self.scene.finish()
        summary = self.summary()
        if self.root:
            write_json(self.out / "summary.json", summary)
            self.say(f"wrote {self.out / 'summary.json'}")
        self.scene.close()
        return summary

    def fail(self, error: SceneError) -> dict:
        """summary.json of a run the scene could not go on with (collective)."""
        summary = self.summary("failed", str(error))
        if self.root:
            print(f"error: {error}", file=sys.stderr)
            write_json(self.out / "summary.json", summary)
        return summary
