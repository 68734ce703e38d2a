"""How far a run has come: what the run lifecycle (:mod:`orchestrator.stage`) owns and
the scenes read. Units: SI (m, s)."""
from __future__ import annotations

import time
from dataclasses import dataclass, field


@dataclass
class Progress:
    """Increments done, the stroke they reached, the next increment's stroke, the
    cutbacks so far and the run's clocks (resumes included)."""
    stroke: float = 0.0                  # m, reached by the increments done
    step: float = 0.0                    # m, the next increment's stroke
    increments_done: int = 0
    cutbacks: list[dict] = field(default_factory=list)
    t0: float = field(default_factory=time.perf_counter)
    cpu0: float = field(default_factory=time.process_time)   # this process's CPU: the cost when runs share the cores

    def clocks(self) -> dict:
        """Wall time and this process's CPU time since the run began (s)."""
        return {"elapsed_s": time.perf_counter() - self.t0, "cpu_time_s": time.process_time() - self.cpu0}

    def values(self) -> dict:
        """What a checkpoint keeps (JSON)."""
        return {"increments_done": self.increments_done, "stroke": self.stroke, "step": self.step,
                "cutbacks": self.cutbacks, **self.clocks()}

    def restore(self, values: dict):
        """Back to a checkpoint's :meth:`values`; the clocks go on from their times then."""
        self.increments_done, self.stroke = values["increments_done"], values["stroke"]
        self.step, self.cutbacks = values["step"], values["cutbacks"]
        self.t0 = time.perf_counter() - values["elapsed_s"]
        self.cpu0 = time.process_time() - values["cpu_time_s"]
