"""The tube model against analytic solutions, on the coarser meshes of ``make test``
(``make validate-fem`` runs the finer ones), the tip-driven tube of the limit-point
benchmark and its CalculiX route in the elastic range. Units mm, N, MPa."""
from __future__ import annotations

import json
import math
from pathlib import Path

import pytest

from orchestrator.studies import fem_benchmarks as benchmarks
from orchestrator.studies.validate_fem import BENCHMARKS

# limit_point takes minutes even on its coarse variant: make validate-fem runs it, not make test
FAST = [name for name in BENCHMARKS if "limit_point" not in name]


@pytest.mark.parametrize("name", FAST)
def test_benchmark_within_tolerance(name):
    record = getattr(benchmarks, name)(fine=False)
    assert record["passed"], record


def timoshenko_tip_force(travel: float) -> float:
    """Tip force (N) of the limit-point tube (D 30, t 0.3, L 150 mm, E 200 GPa, ν 0.3),
    elastic, for a small tip ``travel`` (mm), its tip rotation free: δ / (L³/3EI + L/κGA)."""
    ro, ri, E, nu, L = 15.0, 14.7, 200e3, 0.3, 150.0
    inertia, area = math.pi * (ro ** 4 - ri ** 4) / 4, math.pi * (ro ** 2 - ri ** 2)
    return travel / (L ** 3 / (3 * E * inertia) + L / (0.531 * E / (2 * (1 + nu)) * area))


def test_the_calculix_route_bends_as_timoshenko(tmp_path):
    """The reference's own route (orchestrator.studies.limit_point_reference: the deck,
    ccx, the .dat reader), elastic, on a coarse mesh: a small tip travel against Timoshenko."""
    from orchestrator.studies.limit_point_reference import run
    r = run(16, 1, 10, tmp_path, travel=0.05, increment=0.002, max_increment=0.002)
    assert r["curve"]["travel_mm"] == [0.05]
    assert r["curve"]["force_N"][-1] == pytest.approx(timoshenko_tip_force(0.05), rel=0.01)


@pytest.mark.parametrize("volumetric_degree", [None, 2])
def test_rigid_tip_cantilever_elastic(volumetric_degree):
    """The tip section tied to a rigid body (fem.rigid.RigidSection, axial motion and
    rotation free, solved with u): a small elastic tip travel against Timoshenko, the force
    δ / (L³/3EI + L/κGA), and the tip rotation F L² / 2EI; full and selective integration."""
    r = benchmarks.tip_driven_cantilever(around=32, along=16, travel=0.05, first_step=0.05, max_step=0.05,
                                         volumetric_degree=volumetric_degree)
    force = r["force_N"][-1]
    assert force == pytest.approx(timoshenko_tip_force(0.05), rel=0.02)
    ro, ri, E, L = 15.0, 14.7, 200e3, 150.0
    assert -r["tip_pose"][2] == pytest.approx(force * L ** 2 / (2 * E * math.pi * (ro ** 4 - ri ** 4) / 4), rel=0.03)
    assert r["newton_iterations"] <= 4


def test_selective_integration_keeps_the_uniaxial_return_map():
    """Selective integration (the pressure at 2 × 2 × 2 points, fem.solid.Solid) on a
    homogeneous load–unload–reverse cycle: the reaction stress still matches the 1D return
    map to round-off (the split of the stress loses nothing where the strain is uniform)."""
    record = benchmarks.uniaxial_hardening(fine=False, volumetric_degree=2)
    assert record["passed"], record


def test_the_options_study_takes_a_stored_option_from_its_data_file(tmp_path, monkeypatch):
    """limit_point_options reruns nothing already in its data file: the stored option comes
    back with its loads and its errors against the reference, and the other options stay."""
    from orchestrator.studies import limit_point_options as study

    def not_again(**options):
        raise AssertionError(f"ran {options} again")

    monkeypatch.setattr(benchmarks, "tip_driven_cantilever", not_again)
    stored = json.loads(study.OUT.read_text())
    out = tmp_path / "options.json"
    out.write_text(json.dumps(stored))
    assert study.main(["--only", "selective_32_g0.625", "--out", str(out), "--work", str(tmp_path / "work")]) == 0
    again, reference = json.loads(out.read_text()), json.loads(study.TWO_THROUGH.read_text())["reference"]
    assert again["options"].keys() == stored["options"].keys() and again["reference"] == reference
    for name, r in stored["options"].items():
        assert again["options"][name]["F10_N"] == r["F10_N"]
        assert again["options"][name]["errors"] == pytest.approx(study.errors(r, reference))


def test_the_benchmark_runs_the_element_the_rule_asks_for_and_the_options_study_measured():
    """limit_point's element is cases/elbow-fine.toml's and the rule's (SOFTENING_ELEMENT
    along, SOFTENING_THROUGH through the wall, selective) and the stored option
    selective_32_t2_g0.3125, whose loads docs/validation.md quotes for the benchmark."""
    from orchestrator.case import SOFTENING_ELEMENT, SOFTENING_THROUGH, load_case
    from orchestrator.studies import limit_point_options as study
    fine = load_case(Path(__file__).resolve().parents[1] / "cases" / "elbow-fine.toml")
    assert benchmarks.LIMIT_POINT_ELEMENT == study.OPTIONS["selective_32_t2_g0.3125"]
    assert (fine.fem.fine_along, fine.fem.through) == (SOFTENING_ELEMENT[0], SOFTENING_THROUGH)
    stored = json.loads(study.OUT.read_text())["options"]["selective_32_t2_g0.3125"]
    assert stored["options"] == json.loads(json.dumps(benchmarks.LIMIT_POINT_ELEMENT))


def test_the_dimpled_options_are_the_plain_ones_on_the_dimpled_blank(capsys):
    """Each dimpled option is its plain option with the CalculiX series' own DIMPLE; a plain
    option asked of the dimpled problem is refused (exit 2, naming --only), before any run."""
    from orchestrator.studies import limit_point_options as study
    from orchestrator.studies.limit_point_reference import DIMPLE

    for name, options in study.DIMPLED_OPTIONS.items():
        assert options == study.OPTIONS[name.removesuffix("_dimple")] | {"dimple": DIMPLE}
    with pytest.raises(SystemExit) as e:
        study.main(["--dimpled", "--only", "full_32x50"])
    assert e.value.code == 2 and "--only" in capsys.readouterr().err
