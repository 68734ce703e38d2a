"""``make bench-solve``: the accelerator's network solve spread over the run's ranks
(the network split among the ranks LIGGGHTS runs on,
:mod:`orchestrator.accelerator.decomposition`) against the same solve on one rank alone
(what a serial run does), side by side in one run under
``mpirun -np 2 python3 -m orchestrator bench-solve``.

The packing is the bench's frictionless 10k in the smooth bore
(:mod:`orchestrator.studies.bench`, its restart in runs/bench-accel/), prepared by the
same command on one process (``python3 -m orchestrator bench-solve`` without mpirun
prepares it, as ``make bench-accel`` would, and stops), under the bench's distributed load:
the bore shrunk by 0.5 × the mean pair overlap. The network is pulled once
(:meth:`orchestrator.accelerator.Accelerator.pull`); then the push's solve (its settings,
:meth:`~orchestrator.accelerator.Accelerator.solve_settings`) alternately on rank 0 alone
(the others waiting, as the one process of a serial run) and on all ranks, ``--repeats``
times each. Rank 0 writes
runs/bench-solve/results.json (every solve's wall time, factorisation time, counts, and
the largest difference of the two routes' steps) and prints the ratio of the medians.
Units: SI, s."""
from __future__ import annotations

import argparse
import dataclasses
import json
import statistics
import time
from pathlib import Path

import numpy as np
from mpi4py import MPI
from petsc4py import PETSc  # noqa: F401  (initialised on every rank at once, before rank 0 solves alone)

from orchestrator.accelerator.equilibrium import solve
from orchestrator.case import parse_case
from orchestrator.output import write_json
from orchestrator.scenes.compress import CompressScene
from orchestrator.studies import bench

PACKING, BORE, LOAD = "frictionless-10k", "smooth", "shrink-0.5"
OUT = bench.ROOT / "runs" / "bench-solve"


def timed_solve(state, settings, modes) -> tuple[dict, np.ndarray]:
    """One network solve of the pulled ``state``, on the ranks of ``settings.comm``, or
    (None) on rank 0 alone while the others wait, as in a serial run: rank 0's record and
    step (n, 3) m (None on the other ranks)."""
    comm = MPI.COMM_WORLD
    comm.Barrier()
    record = None
    if settings.comm is not None or comm.rank == 0:
        t = time.perf_counter()
        sol = solve(state.network, state.force, state.torque, settings, modes)
        wall = time.perf_counter() - t
        record = ({"ranks": 1 if settings.comm is None else settings.comm.size, "wall_s": wall,
                   "factor_s": sol.factor_time_s, "factor_gflop": sol.factor_gflop,
                   "factorisations": sol.factorisations, "symbolic": sol.symbolic,
                   "newton_iterations": sol.newton_iterations, "status": sol.status,
                   "model_ratio": sol.model_ratio}, sol.du)
    comm.Barrier()
    return record if comm.rank == 0 else (None, None)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="bench-solve", description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=3, help="solves per route (default 3)")
    ap.add_argument("--packings", type=Path, default=bench.OUT, help="where the prepared packing is kept")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    if not 1 <= a.repeats <= 100:
        ap.error(f"--repeats = {a.repeats}: allowed 1..100")
    comm = MPI.COMM_WORLD
    say = (lambda s: print(s, flush=True)) if comm.rank == 0 else (lambda s: None)
    meta = a.packings / f"{PACKING}-{BORE}.json"
    if comm.size == 1:
        a.packings.mkdir(parents=True, exist_ok=True)
        prepared = bench.prepare(PACKING, BORE, a.packings, say)
        say(f"bench-solve: {PACKING} in the {BORE} bore prepared (ratio {prepared['ratio']:.2e}, kept in "
            f"{a.packings}); the comparison runs under mpirun -np 2")
        return 0
    if not meta.is_file():
        say(f"bench-solve: no prepared packing {meta}: run `python3 -m orchestrator bench-solve` on one process first")
        return 1
    prepared = json.loads(meta.read_text())
    case = parse_case(bench.case_for(PACKING, BORE, mode="eq3.2"))
    scene = CompressScene(case, bench.BASE_CASE, a.out / "scene")
    scene.start_from(a.packings / f"{PACKING}-{BORE}.restart", prepared["piston_at"])
    scene.set_bore(case.tube.bore_radius - bench.LOADS[LOAD][1] * prepared["mean_overlap"])
    acc = scene.accelerator
    t = time.perf_counter()
    state = acc.pull()
    say(f"bench-solve: {state.network.n} balls, {state.contacts} contacts pulled in {time.perf_counter() - t:.2f} s "
        f"on {comm.size} ranks, ratio {state.ratio:.3g}")
    shared = acc.solve_settings(case.accelerator.geometric)
    alone = dataclasses.replace(shared, comm=None)
    modes = acc.rigid_modes(state)
    rows, steps = [], {}
    for k in range(a.repeats):
        for settings in (alone, shared):
            row, du = timed_solve(state, settings, modes)
            if comm.rank == 0:
                rows.append(row)
                steps[row["ranks"]] = du
                say(f"bench-solve: solve {k + 1} on {row['ranks']} rank(s): {row['wall_s']:.3f} s (factorisations "
                    f"{row['factorisations']}, {row['factor_s']:.3f} s, rank 0's {row['factor_gflop']:.2f} Gflop), "
                    f"{row['status']}, model ratio "
                    f"{row['model_ratio']:.3g}")
    scene.close()
    if comm.rank == 0:
        median = {r: statistics.median(x["wall_s"] for x in rows if x["ranks"] == r) for r in (1, comm.size)}
        difference = float(np.abs(steps[1] - steps[comm.size]).max() / max(np.abs(steps[1]).max(), 1e-300))
        result = {"packing": PACKING, "bore": BORE, "load": LOAD, "ranks": comm.size, "balls": state.network.n,
                  "contacts": state.contacts, "prepared_ratio": prepared["ratio"], "solves": rows,
                  "median_wall_s": {str(r): v for r, v in median.items()},
                  "ratio": median[comm.size] / median[1], "step_difference": difference}
        write_json(a.out / "results.json", result)
        say(f"bench-solve: median {median[1]:.3f} s on one rank, {median[comm.size]:.3f} s on {comm.size} ranks: "
            f"{result['ratio']:.2f}× the time (target ≤ 0.7); the steps agree to {difference:.1e} of the largest")
    return 0
