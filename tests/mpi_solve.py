"""Run under ``mpirun -np 2`` by tests/test_mpi.py: the accelerator's network solve split
between both ranks against the same solve on each rank alone, on the cubic lattice of
tests/test_equilibrium.py (its analytic solution) and on the elbow's bed with floppy modes
(the regularised refactorisation). Rank 0 prints one JSON line. SI units."""
from __future__ import annotations

import dataclasses
import json
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from orchestrator.accelerator.equilibrium import Settings, solve  # noqa: E402
from test_equilibrium import D0, KN, elbow_bed, lattice  # noqa: E402


def main():
    comm = MPI.COMM_WORLD
    out = {"ranks": comm.size}
    nx = 5
    net, grid = lattice(nx, 3, 4)
    f = 0.1 * KN * D0
    force = np.zeros((net.n, 3))
    force[:, 0] = -f
    shared = solve(net, force, settings=Settings(comm=comm))
    k = grid[:, 0]
    expected = -f / KN * (k + 1) * (nx - k) / 2
    out["lattice_error"] = float(np.abs(shared.du[:, 0] - expected).max() / np.abs(expected).max())
    out["lattice_sideways"] = float(np.abs(shared.du[:, 1:]).max() / (f / KN))
    out["lattice_symbolic"] = shared.symbolic
    net, force = elbow_bed()
    settings = Settings(geometric=False, max_newton=3, comm=comm)
    both, alone = solve(net, force, settings=settings), solve(net, force, settings=dataclasses.replace(settings, comm=None))
    out["bed_difference"] = float(np.abs(both.du - alone.du).max() / np.abs(alone.du).max())
    out["bed_regularised"] = [both.regularised, alone.regularised]
    out["bed_ratio"] = [both.model_ratio, alone.model_ratio]
    out["bed_gflop"] = [max(comm.allgather(both.factor_gflop)), alone.factor_gflop]
    same = comm.allgather(both.du.tobytes())
    out["same_on_every_rank"] = all(s == same[0] for s in same)
    if comm.rank == 0:
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
