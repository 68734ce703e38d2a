"""Run under ``mpirun -np 2`` by tests/test_mpi.py: eq. 3.2 on the frictionless random
packing of tests/test_accelerator.py, LIGGGHTS domain-decomposed on 2 ranks; the
accelerator solves the gathered network on each rank alike. Rank 0 prints one JSON line:
LIGGGHTS' own unbalanced ratio after it, the solves, and whether every rank holds the same
positions. SI units."""
from __future__ import annotations

import json
import sys
from pathlib import Path

from mpi4py import MPI

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from tests.boxes import random_box  # noqa: E402

R = 0.79e-3


def main():
    box = random_box(Path(sys.argv[1]), 120, 8e-3, R, grow=1.1, gravity=9.81)
    box.dem.run(1000)
    acc = box.accelerator("eq3.2", trigger="paper", tolerance=1e-9, window=40)
    result = acc.relax(max_steps=1000)
    solves = [s for s in acc.stages if s["kind"] == "solve"]
    same = MPI.COMM_WORLD.allgather(box.dem.positions().tobytes())
    if MPI.COMM_WORLD.rank == 0:
        print(json.dumps({"ranks": MPI.COMM_WORLD.size, "ratio": result["ratio"], "solves": len(solves),
                          "ratio_before": solves[0]["ratio_before"] if solves else None,
                          "same_on_every_rank": all(s == same[0] for s in same)}), flush=True)
    box.dem.lmp.close()


if __name__ == "__main__":
    main()
