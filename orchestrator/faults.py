"""Fault injection, for the reliability tests: the environment variable
ORCHESTRATOR_FAULT = "kind@k[,kind@k...]" makes the first attempt of increment k go wrong
("kind@k+": every attempt), in the real solvers:

- ``nan``: a ball's velocity set to NaN in LIGGGHTS after the relaxation;
- ``lost``: a ball moved out of LIGGGHTS' box and one step run (LIGGGHTS drops it);
- ``overlap``: a ball moved onto another, their centres 0.7 ball radii apart;
- ``fem``: NaN in the tube's nodal loads before the FEM increment;
- ``accelerator``: the accelerator's relaxation raises (an internal failure);
- ``liggghts``: a command LIGGGHTS refuses (its ERROR ends the process);
- ``segfault``: the solver process sends itself SIGSEGV (a crash inside a solver).
"""
from __future__ import annotations

import os

KINDS = ("nan", "lost", "overlap", "fem", "accelerator", "liggghts", "segfault")


def planned(spec: str | None = None) -> dict[tuple[str, int], bool]:
    """(kind, increment) → whether it repeats on every attempt, from ``spec`` (default
    the environment's ORCHESTRATOR_FAULT)."""
    spec = os.environ.get("ORCHESTRATOR_FAULT", "") if spec is None else spec
    out = {}
    for item in filter(None, (s.strip() for s in spec.split(","))):
        kind, _, at = item.partition("@")
        if kind not in KINDS or not at.rstrip("+").isdigit():
            raise ValueError(f"ORCHESTRATOR_FAULT: {item!r} is not kind@increment with kind one of "
                             f"{', '.join(KINDS)}")
        out[(kind, int(at.rstrip("+")))] = at.endswith("+")
    return out


class Faults:
    """The planned faults of one run; :meth:`due` tells a scene when to inject one."""

    def __init__(self, spec: str | None = None):
        self.plan = planned(spec)
        self.done: set[tuple[str, int]] = set()

    def due(self, kind: str, increment: int) -> bool:
        key = (kind, increment)
        if key not in self.plan or (key in self.done and not self.plan[key]):
            return False
        self.done.add(key)
        return True
