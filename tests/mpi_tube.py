"""Run under ``mpirun -np 2`` by tests/test_mpi.py: the push-bending tube on a partitioned
mesh against the same tube on one rank (built on MPI.COMM_SELF on every rank, the
independent answer). Compared, with nodes and triangles matched by their reference
coordinates: the whole inner wall every rank sees (nodes and triangles in the same
order as on one rank, deformed points, wall thickness), the particles' wall loads and the front plug's load on the nodes, and
one FEM increment in the die under them (displacement, punch, die and plug forces).
Rank 0 prints one JSON line of the differences. Units: mm, N."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
from mpi4py import MPI
from scipy.spatial import cKDTree

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from fem.die import Die  # noqa: E402
from fem.material import Steel  # noqa: E402
from fem.tube import Tube, TubeSetup  # noqa: E402
from meshes.blank import Blank  # noqa: E402
from meshes.tube import Centreline  # noqa: E402

LENGTH, RADIUS = 40.0, 15.0


def setup() -> TubeSetup:
    """A 40 mm blank at its die's bend, finite-strain J2 with a low yield stress (so one
    increment leaves plastic strain), a 3 mm leading plug, the elbow's stiffness predictor."""
    line = Centreline(LENGTH, 45.0, math.pi / 2, 30.0)
    steel = Steel(young=2e5, poisson=0.3, yield_stress=20.0, strength=1200.0, exponent=0.4)
    return TubeSetup(Blank(RADIUS, 0.3, LENGTH, around=16, along=12), steel, "finite_strain_j2",
                     die=Die(line, radius=RADIUS + 0.01, friction=0.05, penalty=1e4), front_plug=3.0,
                     foundation=100.0)


def match(points: np.ndarray, reference: np.ndarray) -> tuple[np.ndarray, float]:
    """For each of ``points`` the index of the same point in ``reference``, and the
    largest distance between matched points."""
    distance, index = cKDTree(reference).query(points)
    return index, float(distance.max())


def owned_values(tube: Tube, values: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Reference coordinates and values (n, 3) of the nodes this rank owns, ghost
    contributions of a nodal array added to their owners first."""
    from dolfinx import fem, la

    f = fem.Function(tube.solid.V)
    f.x.array[:] = values
    f.x.scatter_reverse(la.ScatterMode.add)
    n = tube.solid.V.dofmap.index_map.size_local
    return tube.X[:n], f.x.array.reshape(-1, 3)[:n]


def loads(tube: Tube, rng_seed: int):
    """400 contact forces on the wall's triangles (by id: the same triangles in any
    partition) and a front plug load."""
    rng = np.random.default_rng(rng_seed)
    tri = rng.integers(len(tube.wall.triangles), size=400)
    w = rng.random((400, 3))
    w /= w.sum(axis=1, keepdims=True)
    X = np.einsum("kj,kjd->kd", w, tube.wall.points()[tube.wall.triangles[tri]])
    radial = np.c_[np.zeros(400), X[:, 1:]] / RADIUS
    tube.set_wall_forces(tri, w, 2.0 * radial * rng.random((400, 1)) + 0.2 * rng.normal(size=(400, 3)))
    tube.add_front_forces(np.array([LENGTH, 0.0, 0.0]), np.array([-50.0, 3.0, 1.0]), np.array([2.0, -1.0, 40.0]))


def owned_everywhere(tube: Tube) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The whole tube on every rank, from each rank's owned part: node positions and
    displacements (n, 3), and the internal variables (cells, nq, 9) by input cell index."""
    comm, n = tube.mesh.comm, tube.solid.V.dofmap.index_map.size_local
    cells = tube.mesh.topology.index_map(3).size_local
    state = tube.solid.state.plastic.reshape(cells + tube.mesh.topology.index_map(3).num_ghosts, tube.solid.nq, 9)
    parts = comm.allgather((tube.X[:n], tube.solid.u.x.array.reshape(-1, 3)[:n],
                            tube.mesh.topology.original_cell_index[:cells], state[:cells]))
    X, u, index, plastic = (np.concatenate(p) for p in zip(*parts))
    order = np.argsort(index)
    return X, u, index[order], plastic[order]


def restart_difference(saved: dict, comm: MPI.Comm, original: Tube) -> dict:
    """A new tube on ``comm`` restarted from the checkpoint arrays ``saved`` of
    ``original``: the largest differences from the original of displacement (relative),
    internal variables and forming force (relative)."""
    tube = Tube(setup(), comm)
    tube.restart(saved)
    tube.solid.update_stress(with_tangent=False)
    (X, u, _, plastic), (X0, u0, _, plastic0) = owned_everywhere(tube), owned_everywhere(original)
    nodes, _ = match(X, X0)
    f, f0 = tube.forming_force(), original.forming_force()
    return {"displacement": float(np.abs(u - u0[nodes]).max() / np.abs(u0).max()),
            "state": float(np.abs(plastic - plastic0).max()), "forming_force": abs(f - f0) / abs(f0)}


def network_difference(comm: MPI.Comm) -> dict:
    """A linear elastic half tube under a pressure of 1 MPa as one force per wall
    triangle, the filler's stiffness a network term (fem.tube.FillerNetwork: springs of
    50 N/mm³ × area at the triangles' centres, the uniform mode softened to 0.2), on
    ``comm`` and on one rank: the largest difference of the deformed wall (relative to
    its largest motion) and the GMRES iterations."""
    out = {}
    for name, c in (("serial", MPI.COMM_SELF), ("ranks", comm)):
        tube = Tube(TubeSetup(Blank(RADIUS, 0.3, 30.0, around=16, along=6, half=True),
                              Steel(young=2e5, poisson=0.3), "linear_elastic", filler_tangent=True), c)
        corners = tube.wall.points()[tube.wall.triangles]
        area = 0.5 * np.linalg.norm(np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0]), axis=1)
        centres = corners.mean(axis=1)
        radial = centres * [0, 1, 1] / np.linalg.norm(centres[:, 1:], axis=1, keepdims=True)
        third = np.full((len(area), 3), 1 / 3)
        tube.set_wall_forces(np.arange(len(area)), third, area[:, None] * radial)
        k = 50.0 * area
        tube.set_filler_tangent(np.arange(len(area)), k, area, anchored=True,
                                network=(third, radial, lambda r: k * r - 0.8 * k * (k @ r) / k.sum()))
        inc = tube.advance(0.0)
        out[name] = (inc.converged, sum(r.linear_iterations for r in inc.reports),
                     tube.wall.points(tube.solid.u) - tube.wall.points())
    motion = np.abs(out["serial"][2]).max()
    return {"converged": [out["serial"][0], out["ranks"][0]], "gmres": [out["serial"][1], out["ranks"][1]],
            "wall_difference": float(np.abs(out["ranks"][2] - out["serial"][2]).max() / motion)}


def main():
    world = MPI.COMM_WORLD
    serial, par = Tube(setup(), MPI.COMM_SELF), Tube(setup(), world)
    out = {"ranks": world.size}

    out["wall_nodes"] = [len(par.wall.points()), len(serial.wall.points())]
    out["wall_node_distance"] = float(np.abs(par.wall.points() - serial.wall.points()).max())
    out["wall_triangles_equal"] = bool(np.array_equal(par.wall.triangles, serial.wall.triangles))

    loads(serial, 3)
    loads(par, 3)
    x, f = owned_values(par, par.loads)
    xs, fs = owned_values(serial, serial.loads)
    nodes, out["load_node_distance"] = match(x, xs)
    out["load_difference"] = float(np.abs(f - fs[nodes]).max() / np.abs(fs).max())
    sums = world.allreduce(np.r_[f.sum(axis=0), np.cross(x, f).sum(axis=0)])
    serial_sums = np.r_[fs.sum(axis=0), np.cross(xs, fs).sum(axis=0)]
    out["load_sums_difference"] = float(np.abs(sums - serial_sums).max() / np.abs(serial_sums).max())

    for tube in (serial, par):
        tube.increment = tube.advance(0.5)
    out["converged"] = [serial.increment.converged, par.increment.converged]
    out["max_plastic_strain"] = float(serial.solid.state.eps_p.max())
    out["newton_iterations"] = [serial.increment.newton_iterations, par.increment.newton_iterations]
    n = par.solid.V.dofmap.index_map.size_local
    x, u = par.X[:n], par.solid.u.x.array.reshape(-1, 3)[:n]
    nodes, _ = match(x, serial.X)
    us = serial.solid.u.x.array.reshape(-1, 3)
    out["displacement_difference"] = world.allreduce(float(np.abs(u - us[nodes]).max()), op=MPI.MAX) / \
        float(np.abs(us).max())
    pairs = [(serial.forming_force(), par.forming_force())]
    pairs += list(zip(serial.die_reaction(), par.die_reaction())) + list(zip(serial.plug_reaction(),
                                                                              par.plug_reaction()))
    out["force_difference"] = max(abs(a - b) for a, b in pairs) / max(abs(a) for a, _ in pairs)
    out["forming_force"] = [pairs[0][0], pairs[0][1]]
    energy, energy_serial = par.energy(), serial.energy()
    out["energy_difference"] = max(abs(energy[k] - energy_serial[k]) for k in energy) / \
        max(abs(v) for v in energy_serial.values())
    out["predictor_work"] = [energy_serial["predictor_work"], energy["predictor_work"]]
    out["deformed_wall_difference"] = float(np.abs(par.wall.points(par.solid.u)
                                                   - serial.wall.points(serial.solid.u)).max())
    t, ts = par.wall_thickness_at_wall(), serial.wall_thickness_at_wall()
    out["thickness_nodes"] = [int(np.isfinite(t).sum()), int(np.isfinite(ts).sum())]
    out["thickness_same_nodes"] = bool(np.array_equal(np.isnan(t), np.isnan(ts)))
    out["thickness_difference"] = float(np.nanmax(np.abs(t - ts)))
    out["restart_from_two_ranks"] = restart_difference(world.bcast(par.checkpoint(), root=0), MPI.COMM_SELF, par)
    out["restart_on_two_ranks"] = restart_difference(serial.checkpoint(), world, serial)
    out["network"] = network_difference(world)
    same = world.allgather(par.wall.points(par.solid.u).tobytes())
    out["wall_view_same_on_every_rank"] = all(s == same[0] for s in same)
    if world.rank == 0:
        print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
