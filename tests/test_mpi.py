"""Two MPI ranks: the FEM side of a coupled run (tests/mpi_tube.py under mpirun) against
the same tube on one rank, the whole wall every rank sees, the loads on the nodes, one
FEM increment and its checkpoint agreeing to round-off; and the accelerator on a
domain-decomposed LIGGGHTS packing (tests/mpi_accelerator.py)."""
from __future__ import annotations

import json

import pytest

from conftest import ROOT, mpirun

pytestmark = [pytest.mark.mpi]


@pytest.fixture(scope="module")
def two_ranks():
    r = mpirun(2, ROOT / "tests" / "mpi_tube.py")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def test_every_rank_sees_the_whole_inner_wall(two_ranks):
    """In the same order as on one rank: a wall contact's triangle id means the same
    triangle whatever the partition (a checkpoint's contacts stay valid on resume)."""
    n, n_serial = two_ranks["wall_nodes"]
    assert n == n_serial and two_ranks["wall_node_distance"] < 1e-12
    assert two_ranks["wall_triangles_equal"] and two_ranks["wall_view_same_on_every_rank"]


def test_wall_and_plug_loads_reach_the_same_nodes(two_ranks):
    assert two_ranks["load_node_distance"] < 1e-12
    assert two_ranks["load_difference"] < 1e-12 and two_ranks["load_sums_difference"] < 1e-12


def test_one_fem_increment_equals_the_serial_one(two_ranks):
    """Its solution, reactions and energy account (the predictor's work from nodal forces
    whose ghost entries are partial sums)."""
    assert two_ranks["converged"] == [True, True] and two_ranks["max_plastic_strain"] > 1e-4
    assert two_ranks["newton_iterations"][0] == two_ranks["newton_iterations"][1]
    assert two_ranks["displacement_difference"] < 1e-9 and two_ranks["force_difference"] < 1e-9
    assert two_ranks["deformed_wall_difference"] < 1e-9
    assert two_ranks["energy_difference"] < 1e-9 and two_ranks["predictor_work"][0] != 0


def test_the_filler_network_term_solves_as_on_one_rank(two_ranks):
    """The filler's network stiffness as a non-local Newton term (contacts on each rank's
    triangles, their motions summed over the ranks): the same deformed wall as on one
    rank, to the GMRES tolerance."""
    d = two_ranks["network"]
    assert d["converged"] == [True, True] and min(d["gmres"]) > 0
    assert d["wall_difference"] < 1e-6


def test_wall_thickness_is_gathered_at_the_same_nodes(two_ranks):
    finite, finite_serial = two_ranks["thickness_nodes"]
    assert finite == finite_serial > 0 and two_ranks["thickness_same_nodes"]
    assert two_ranks["thickness_difference"] < 1e-9


@pytest.mark.parametrize("way", ["restart_from_two_ranks", "restart_on_two_ranks"])
def test_a_checkpoint_restarts_on_another_partition(two_ranks, way):
    """A checkpoint written on 2 ranks restarts a tube on 1, and one written on 1 a tube
    on 2 (a new partition): displacement, internal variables and forming force as saved."""
    d = two_ranks[way]
    assert d["displacement"] < 1e-14 and d["state"] < 1e-14 and d["forming_force"] < 1e-9


def test_the_accelerator_relaxes_a_packing_on_two_ranks(tmp_path):
    """As tests/test_accelerator.py's random packing in serial: LIGGGHTS' ratio ≤ 1e-6."""
    r = mpirun(2, ROOT / "tests" / "mpi_accelerator.py", tmp_path)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert d["ranks"] == 2 and d["solves"] > 0 and d["ratio_before"] > 1e-6
    assert d["ratio"] <= 1e-6 and d["same_on_every_rank"]


def test_the_network_solve_on_two_ranks_is_the_solve_on_one(tmp_path):
    """The solve split between both ranks: the lattice's analytic solution to round-off
    with one symbolic analysis; on the elbow's bed (floppy modes, refactorised with the
    regularisation) the same step as the solve on one rank, to the factorisations'
    round-off, on every rank, each rank's factorisation (its part) under 3/4 of the whole."""
    r = mpirun(2, ROOT / "tests" / "mpi_solve.py")
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    d = json.loads(r.stdout.strip().splitlines()[-1])
    assert d["ranks"] == 2 and d["lattice_error"] < 1e-9 and d["lattice_sideways"] < 1e-12
    assert d["lattice_symbolic"] == 1
    assert d["bed_regularised"][0] == d["bed_regularised"][1] > 0
    assert d["bed_difference"] < 1e-6 and d["same_on_every_rank"]
    assert 0 < d["bed_gflop"][0] < 0.75 * d["bed_gflop"][1]     # each rank factorises its part only
    assert abs(d["bed_ratio"][0] - d["bed_ratio"][1]) < 1e-6 * d["bed_ratio"][1]
