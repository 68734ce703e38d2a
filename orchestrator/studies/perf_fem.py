"""``make perf-fem`` (``python3 -m orchestrator perf-fem``): time per Newton iteration of the tube model (run it serial and under
``mpirun -np N``; the numbers are side by side in runs/perf-fem/).

The load is representative of a coupled increment: finite-strain J2 stainless, an
internal pressure that presses the tube into the die (entry straight of an elbow die),
the punch held. Meshes: ``elbow`` (the default elbow's blank: 64 around, elements about
as long as wide) and ``paper`` (the paper's resolution: 5 elements per 1.58 mm ball
diameter along the tube). Half models. Units mm, N, MPa.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import ufl
from mpi4py import MPI

from fem.die import Die
from fem.tube import Tube, TubeSetup
from meshes.blank import INNER, Blank
from meshes.tube import Centreline
from orchestrator.studies.fem_benchmarks import STAINLESS

MESHES = {"elbow": Blank(15.0, 0.3, 110.0, around=64, along=72, half=True),
          "paper": Blank(15.0, 0.3, 190.0, around=64, along=600, half=True)}


def measure(name: str, iterations: int) -> dict:
    comm = MPI.COMM_WORLD
    blank = MESHES[name]
    t0 = time.perf_counter()
    die = Die(Centreline(2 * blank.length, 45.0, 0.0), blank.outer_radius + 0.01)
    tube = Tube(TubeSetup(blank, STAINLESS, "finite_strain_j2", die))
    tube.solid.add_residual(3.0 * ufl.dot(ufl.FacetNormal(tube.mesh), tube.solid.v) * tube.solid.ds(INNER))
    setup_s = time.perf_counter() - t0
    report = tube.solid.newton(max_iterations=iterations)
    dofs = tube.solid.V.dofmap.index_map.size_global * 3
    return {"mesh": name, "ranks": comm.size, "dofs": dofs, "setup_s": setup_s,
            "newton_iterations": report.iterations, "time_per_iteration_s": report.time_s / max(report.iterations, 1),
            "phase_per_iteration_s": {k: v / max(report.iterations, 1) for k, v in report.phases.items()},
            "residuals": report.history}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator perf-fem", description=__doc__.splitlines()[0])
    ap.add_argument("--mesh", choices=list(MESHES), nargs="+", default=list(MESHES))
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--out", type=Path, default=Path("runs/perf-fem"))
    a = ap.parse_args(argv)
    comm = MPI.COMM_WORLD
    for name in a.mesh:
        r = measure(name, a.iterations)
        if comm.rank == 0:
            a.out.mkdir(parents=True, exist_ok=True)
            (a.out / f"{name}-np{comm.size}.json").write_text(json.dumps(r, indent=1))
            phases = ", ".join(f"{k} {v:.2f}" for k, v in r["phase_per_iteration_s"].items())
            print(f"{name}: {r['dofs']} dofs on {r['ranks']} rank(s): {r['time_per_iteration_s']:.2f} s per Newton "
                  f"iteration ({phases}; {r['newton_iterations']} timed), setup {r['setup_s']:.1f} s", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
