"""The strongly coupled elbow increment (coupling.scheme = "strong"): the half model of the
small elbow (tests/test_elbow.py) through one increment of 1.25 mm, FEM and LIGGGHTS
iterated on the filler's network stiffness. Units: SI, the FEM in mm."""
from __future__ import annotations

import numpy as np
import pytest

from adapters.fem import MM
from orchestrator.accelerator.stiffness import condensed_stiffness
from orchestrator.case import parse_case
from tests.test_elbow import ROOT, STEP_MM, small_elbow

pytestmark = [pytest.mark.slow]


@pytest.fixture(scope="module", params=[("none", "network", 1.0, "fixed"), ("aitken", "local", 0.0, "measured")],
                ids=["last-solve-network", "aitken-local-measured"])
def strong(tmp_path_factory, request):
    """The scene after one strongly coupled increment (at most 3 FEM solves), its summary:
    the filler relaxed against the last FEM solve's wall with the network's condensed
    stiffness in the FEM, or against Aitken's relaxation of it with the local springs
    scaled by the filler's measured answer and the interface iterations relaxed to the
    tolerance only (as the default elbow)."""
    from orchestrator.scenes import elbow
    from orchestrator.stage import Stage

    acceleration, tangent, relax, springs = request.param
    data = small_elbow()
    data.update(symmetry="half", coupling={"scheme": "strong", "max_iterations": 3, "acceleration": acceleration,
                                           "tangent": tangent, "relax_fraction": relax, "springs": springs})
    data["load"].update(stroke=f"{STEP_MM} mm", increments=1)
    stage = Stage(parse_case(data), ROOT / "cases" / "elbow-small.toml", tmp_path_factory.mktemp("strong"))
    condensations = []
    with pytest.MonkeyPatch.context() as patch:       # count the column's condensations
        patch.setattr(elbow, "condensed_stiffness",
                      lambda *a, **k: condensations.append(1) or condensed_stiffness(*a, **k))
        stage.initialise()
        stage.scene.increment(1, STEP_MM * MM)
    stage.increment_done(1)
    stage.scene.column_condensations = len(condensations)
    return stage.scene, stage.finalise()


def test_the_interface_iterations_bring_the_fem_and_the_dem_together(strong):
    """Each FEM solve after the first starts from the DEM's forces and the filler's network
    stiffness: the mismatch between the DEM's wall forces and those the FEM carried falls
    to below 0.6 of its first value (0.24 measured with the last solve's wall), and the
    summary reports what it reached."""
    scene, summary = strong
    record = scene.interfaces[-1]
    mismatches = record["mismatches"]
    assert len(mismatches) >= 2 and mismatches[-1] < 0.6 * mismatches[0], mismatches
    interface = summary["interface"]
    assert interface["iterations_per_increment"] == [len(mismatches)]
    assert interface["largest_force_mismatch"] == pytest.approx(mismatches[-1])
    assert (interface["warning"] is None) == record["converged"]
    assert summary["status"].startswith("completed")
    assert ("interface not converged" in summary["status"]) == (not record["converged"])
    assert summary["model"]["coupling"].startswith("strong")
    assert scene.column[0] > 0 and scene.column[1] > 0     # the filler column's stiffness and force on the front plug


def test_the_measured_springs_are_scaled_within_their_bounds(strong):
    """coupling.springs = "measured": after the increment's re-solves the local springs'
    scale is the filler's answers' product within SPRING_SCALE, no longer 1, in the
    summary and its model; "fixed" keeps 1."""
    from orchestrator.scenes.elbow import SPRING_SCALE

    scene, summary = strong
    scale = summary["interface"]["spring_scale"]
    assert scale == scene.spring_scale == scene.interfaces[-1]["spring_scale"]
    if scene.case.coupling.springs == "fixed":
        assert scale == 1.0 and "local springs as derived" in summary["model"]["coupling"]
        return
    assert scene.interfaces[-1]["iterations"] >= 2
    assert SPRING_SCALE[0] <= scale <= SPRING_SCALE[1] and scale != 1.0
    assert "scaled by the filler's measured answer" in summary["model"]["coupling"]


def test_the_summary_splits_the_increments_work_into_first_and_later_iterations(strong):
    """Each interface iteration's relaxation steps are the relaxation's own record, and the
    summary's first/later split sums the increment's Newton iterations and steps."""
    scene, summary = strong
    record, interface = scene.interfaces[-1], summary["interface"]
    relaxations = [r["steps"] for r in scene.relaxations if r["label"].startswith("increment 1")]
    assert record["relax_steps"] == relaxations
    assert len(record["newton_iterations"]) == record["iterations"] and record["newton_iterations"][0] > 0
    for key in ("newton_iterations", "relax_steps"):
        assert interface[key] == {"first": record[key][0], "later": sum(record[key][1:])}


def test_the_column_is_condensed_once_per_load_change(strong):
    """The column's network condensation, which within an increment only caps its secant,
    is made once per load change, not per FEM solve: at the preload's first anchored solve
    (if it has one), after the preload and after the increment; the increment's last one is the column the
    next increment starts from."""
    scene, _ = strong
    preload = scene.precompression["tube_solves"]        # its anchored solves: all but the last
    assert preload + scene.interfaces[-1]["iterations"] > 3
    assert scene.column_condensations == 2 + (preload > 1)
    assert scene.column[0] == scene.column_network

def test_an_interface_iteration_relaxes_at_least_its_share_of_relax_time(strong):
    """The increment's first relaxation lasts at least load.relax_time, each interface
    iteration's at least coupling.relax_fraction of it (by default all of it); at 0 an
    iteration may end at its first check below the tolerance, and the summary's model
    says which."""
    scene, summary = strong
    dt, fraction = scene.contact.timestep, scene.case.coupling.relax_fraction
    least = round(scene.case.load.relax_time / dt)
    first, *later = [r for r in scene.relaxations if r["label"].startswith("increment 1")]
    assert first["steps"] >= least and later
    assert all(r["steps"] >= round(fraction * least) for r in later)
    if fraction == 0:
        assert min(r["steps"] for r in later) < least
    shown = fraction * scene.case.load.relax_time * 1e3
    assert f"at least {shown:.3g} ms in each iteration" in summary["model"]["coupling"]


def test_the_strongly_coupled_tube_is_in_equilibrium_with_its_filler(strong):
    """Punch + die + leading plug + the DEM's dead loads + the filler's network stiffness
    sum to zero along the punch axis, to the Newton tolerance: the tube ends as its last
    FEM solve left it, also where the quasi-Newton moved the wall the filler relaxed
    against."""
    scene, _ = strong
    tube = scene.fem.tube
    terms = np.array([tube.forming_force(), tube.die_reaction()[0], tube.plug_reaction()[0],
                      tube.solid.point_forces.reshape(-1, 3)[:, 0].sum(), tube.foundation_force()[0]])
    assert np.abs(terms).max() > 10
    assert abs(terms.sum()) < 1e-4 * np.abs(terms).max(), terms
