"""The dolfinx tube beside LIGGGHTS' filler: what the coupled scenes (bulge, elbow) add
to their DEM scene, through the FEM adapter (:class:`adapters.fem.Fem`). Units: SI."""
from __future__ import annotations

import contextlib
import time
from pathlib import Path

import numpy as np

from adapters.fem import Fem
from orchestrator import summary
from orchestrator.progress import phase
from orchestrator.scenes.filler import Divergence


class Coupled:
    """A mixin before a :class:`orchestrator.scenes.filler.FillerScene` subclass."""

    checkpointed = True
    outputs = ("history.h5", "tube.xdmf", "tube.h5")
    fem: Fem
    fem_time = 0.0
    fem_iterations = 0
    fem_phases: dict[str, float] = {}    # s per Newton phase (fem.solid.PHASES), replaced, never mutated

    def open_tube(self, point=None):
        """The FEM tube of the case, new or as of the checkpoint ``point``, and its fields file."""
        self.fem = Fem(self.case, self.comm)
        self.out.mkdir(parents=True, exist_ok=True)
        if point is not None:
            self.fem.restart({k[4:]: v for k, v in point.arrays.items() if k.startswith("fem.")})
        self.fem.open_output(self.out / "tube.xdmf", append=point is not None)

    @phase("fem")
    def advance_tube(self, stroke: float | None, t0: float, again: bool = False) -> dict:
        """The FEM increment to ``stroke`` (m; None: the punch held) under the loads set,
        begun at ``t0`` (perf_counter), or ``again`` (adapters.fem.Fem.advance); its
        counts and time, or a Divergence with its last residuals."""
        if self.faults.due("fem", self.attempt):
            self.fem.poison_loads()
        inc = self.fem.advance(stroke, again)
        stroke = self.fem.stroke if stroke is None else stroke
        if not inc.converged:
            last = inc.reports[-1] if inc.reports else None
            history = "" if last is None else \
                f"; last attempt's residuals (N): {', '.join(f'{r:.3g}' for r in last.history)}"
            raise Divergence("FEM Newton did not converge",
                             f"the increment to stroke {stroke * 1e3:.3f} mm ({inc.cutbacks} FEM cutbacks, stopped at "
                             f"{inc.stroke:.3f} mm){history}")
        if not self.fem.finite():
            raise Divergence("non-finite state", f"NaN or Inf in the tube's displacement at stroke {stroke * 1e3:.3f} mm")
        dt = time.perf_counter() - t0
        self.fem_time += dt
        self.fem_iterations += inc.newton_iterations
        self.fem_phases = {k: self.fem_phases.get(k, 0.0) + sum(r.phases[k] for r in inc.reports)
                           for k in inc.reports[0].phases} if inc.reports else self.fem_phases
        return {"newton_iterations": inc.newton_iterations, "cutbacks": inc.cutbacks, "time_s": dt}

    @phase("record")
    def record_tube(self, k: int, fem: dict):
        self.fem.write_output(float(k))
        self.say(f"  FEM: {fem['newton_iterations']} Newton iterations, {fem['time_s']:.2f} s, "
                 f"wall force {np.linalg.norm(fem['forces'].sum(axis=0)):.4g} N resultant")
        if self.root:
            self.history.append({"increment": k, "fem_newton_iterations": fem["newton_iterations"],
                                 "fem_time_s": fem["time_s"]}, group="fem")

    def finish_tube(self, title: str) -> Path:
        """Close the tube's fields file; plot the mapped nodal wall pressure of the last
        increment into plots/wall_pressure.png. Returns the plots folder."""
        from orchestrator.plots import plot_wall_pressure

        self.fem.close_output()
        plots = self.out / "plots"
        points, forces, areas = self.fem.nodal_wall_loads()      # collective
        if self.root:
            plots.mkdir(exist_ok=True)
            plot_wall_pressure(points, forces, areas, plots / "wall_pressure.png", title)
        return plots

    @contextlib.contextmanager
    def outputs_closed(self):
        """The tube's fields file closed while a checkpoint copies it, then reopened."""
        self.fem.close_output()
        try:
            yield
        finally:
            self.fem.open_output(self.out / "tube.xdmf", append=True)

    def close(self):
        self.fem.close_output()
        super().close()

    def checkpoint_state(self) -> tuple[dict, dict[str, np.ndarray]]:
        values, arrays = super().checkpoint_state()
        values.update(fem_time=self.fem_time, fem_iterations=self.fem_iterations, fem_phases=self.fem_phases)
        arrays.update({f"fem.{k}": v for k, v in self.fem.checkpoint().items()})
        return values, arrays

    def restore_state(self, values: dict, arrays: dict[str, np.ndarray]):
        super().restore_state(values, arrays)
        self.fem_time, self.fem_iterations = values["fem_time"], values["fem_iterations"]
        self.fem_phases = values.get("fem_phases", {})     # none in a checkpoint of an earlier version

    def summary(self, status: str) -> dict:
        out = super().summary(status)
        fem = getattr(self, "fem", None)
        if fem is None:
            return out
        out["model"] = summary.coupled_model(self.case, out["model"], fem.modelled, fem.setup.model)
        out.update(fem_dofs=fem.dofs, fem_time_s=self.fem_time, fem_newton_iterations=self.fem_iterations,
                   fem_phases_s={**self.fem_phases, "other": self.fem_time - sum(self.fem_phases.values())})
        return out
