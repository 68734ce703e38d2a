"""How far a run has come: what the run lifecycle (:mod:`orchestrator.stage`) owns and
the scenes read. Units: SI (m, s)."""
from __future__ import annotations

import contextlib
import functools
import time
from dataclasses import dataclass, field


@dataclass
class Progress:
    """Increments done, the stroke they reached, the next increment's stroke, the
    cutbacks so far and the run's clocks (resumes included): its wall and CPU time, and
    the wall time by phase of the run (:meth:`phase`)."""
    stroke: float = 0.0                  # m, reached by the increments done
    step: float = 0.0                    # m, the next increment's stroke
    increments_done: int = 0
    cutbacks: list[dict] = field(default_factory=list)
    t0: float = field(default_factory=time.perf_counter)
    cpu0: float = field(default_factory=time.process_time)   # this process's CPU: the cost when runs share the cores
    phases: dict[str, float] = field(default_factory=dict)   # s of wall time by phase, each without its nested ones
    _open: list = field(default_factory=list, repr=False)    # [name, since] of the phases entered, innermost last

    @contextlib.contextmanager
    def phase(self, name: str):
        """Count the wall time spent inside to ``name`` in :attr:`phases`, less the time of
        the phases entered inside it (counted to theirs)."""
        now = time.perf_counter()
        if self._open:
            outer = self._open[-1]
            self.phases[outer[0]] = self.phases.get(outer[0], 0.0) + now - outer[1]
        self._open.append([name, now])
        try:
            yield
        finally:
            now = time.perf_counter()
            inner = self._open.pop()
            self.phases[inner[0]] = self.phases.get(inner[0], 0.0) + now - inner[1]
            if self._open:
                self._open[-1][1] = now

    def profile(self) -> dict:
        """:attr:`phases` (s) with the rest of the wall time as ``other``."""
        return {**self.phases, "other": self.clocks()["elapsed_s"] - sum(self.phases.values())}

    def clocks(self) -> dict:
        """Wall time and this process's CPU time since the run began (s)."""
        return {"elapsed_s": time.perf_counter() - self.t0, "cpu_time_s": time.process_time() - self.cpu0}

    def values(self) -> dict:
        """What a checkpoint keeps (JSON)."""
        return {"increments_done": self.increments_done, "stroke": self.stroke, "step": self.step,
                "cutbacks": self.cutbacks, "phases": dict(self.phases), **self.clocks()}

    def restore(self, values: dict):
        """Back to a checkpoint's :meth:`values`; the clocks go on from their times then."""
        self.increments_done, self.stroke = values["increments_done"], values["stroke"]
        self.step, self.cutbacks = values["step"], values["cutbacks"]
        self.phases = dict(values.get("phases", {}))      # none in a checkpoint of an earlier version
        self.t0 = time.perf_counter() - values["elapsed_s"]
        self.cpu0 = time.process_time() - values["cpu_time_s"]


def phase(name: str):
    """A method of an object that holds a :class:`Progress` as ``progress``, its wall time
    counted to the phase ``name``."""
    def wrap(method):
        @functools.wraps(method)
        def timed(self, *args, **kwargs):
            with self.progress.phase(name):
                return method(self, *args, **kwargs)
        return timed
    return wrap
