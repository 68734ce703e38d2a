"""Legacy ASCII VTK files for ParaView: the balls (points with radius and net force)
and the pair contact-force network (a line per contact with its normal force). Units: SI."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _points(f, x: np.ndarray):
    f.write(f"POINTS {len(x)} double\n")
    np.savetxt(f, x, fmt="%.9g")


def write_particles(path: Path, x: np.ndarray, radius: np.ndarray, net_force: np.ndarray):
    """Ball centres (n, 3) m as vertices with point data radius (n,) m and net_force (n, 3) N."""
    n = len(x)
    with open(path, "w") as f:
        f.write("# vtk DataFile Version 3.0\nballs\nASCII\nDATASET POLYDATA\n")
        _points(f, x)
        f.write(f"VERTICES {n} {2 * n}\n")
        np.savetxt(f, np.c_[np.ones(n, int), np.arange(n)], fmt="%d")
        f.write(f"POINT_DATA {n}\nSCALARS radius double 1\nLOOKUP_TABLE default\n")
        np.savetxt(f, radius, fmt="%.9g")
        f.write("VECTORS net_force double\n")
        np.savetxt(f, net_force, fmt="%.9g")


def write_network(path: Path, x_i: np.ndarray, x_j: np.ndarray, force: np.ndarray):
    """Pair contacts as lines between the centres x_i, x_j (k, 3) m, with cell data
    force (k, 3) N and its magnitude."""
    k = len(x_i)
    with open(path, "w") as f:
        f.write("# vtk DataFile Version 3.0\ncontact network\nASCII\nDATASET POLYDATA\n")
        _points(f, np.concatenate([x_i, x_j]) if k else np.zeros((0, 3)))
        f.write(f"LINES {k} {3 * k}\n")
        np.savetxt(f, np.c_[np.full(k, 2), np.arange(k), np.arange(k) + k], fmt="%d")
        f.write(f"CELL_DATA {k}\nSCALARS force_magnitude double 1\nLOOKUP_TABLE default\n")
        np.savetxt(f, np.linalg.norm(force, axis=1) if k else np.zeros(0), fmt="%.9g")
        f.write("VECTORS force double\n")
        np.savetxt(f, force, fmt="%.9g")
