"""Case files: the shipped cases validate; each bad case exits 2 naming the field."""
from __future__ import annotations

import copy
import tomllib

import pytest

from orchestrator.case import load_case, parse_case, quantity, softening_resolution
from tests.conftest import ROOT, cli, write_case

BASE = tomllib.loads((ROOT / "cases" / "compress.toml").read_text())


def edit(section, key, value):
    def apply(d):
        if section is None:
            d[key] = value
        elif value is None:
            del d[section][key]
        else:
            d.setdefault(section, {})[key] = value
    return apply


def both_fill_and_count(d):
    d["particles"]["count"] = 100


def no_stiffness(d):
    del d["particles"]["kn"], d["particles"]["kt"]


BAD = {
    "negative diameter": (edit("particles", "diameter", "-1.58 mm"), "particles.diameter"),
    "particle larger than bore": (edit("particles", "diameter", "20 mm"), "particles.diameter"),
    "missing unit": (edit("tube", "outer_diameter", "30"), "tube.outer_diameter"),
    "number without unit": (edit("tube", "straight_length", 12), "tube.straight_length"),
    "timestep above critical": (edit("dem", "timestep", "1e-3 s"), "dem.timestep"),
    "unknown key": (edit("tube", "colour", "red"), "tube.colour"),
    "unknown section": (edit(None, "solver", {"x": 1}), "solver"),
    "wall thickness 0": (edit("tube", "wall_thickness", "0 mm"), "tube.wall_thickness"),
    "wall thickness above radius": (edit("tube", "wall_thickness", "20 mm"), "wall_thickness"),
    "negative friction": (edit("particles", "friction", -0.1), "particles.friction"),
    "bend angle above 180": (edit("tube", "bend_angle", "200 deg"), "tube.bend_angle"),
    "density with wrong unit": (edit("particles", "density", "7300 kg"), "particles.density"),
    "kn with wrong unit": (edit("particles", "kn", "2e5 N"), "particles.kn"),
    "unreadable quantity": (edit("tube", "outer_diameter", "thirty mm"), "tube.outer_diameter"),
    "missing diameter": (edit("particles", "diameter", None), "particles.diameter"),
    "unknown scene": (edit(None, "scene", "fly"), "scene"),
    "unknown accelerator mode": (edit("accelerator", "mode", "fast"), "accelerator.mode"),
    "unknown element": (edit("fem", "element", "reduced"), "fem.element"),
    "operating pressure with kn": (edit("particles", "operating_pressure", "2 MPa"), "operating_pressure"),
    "unknown coupling scheme": (edit("coupling", "scheme", "implicit"), "coupling.scheme"),
    "strong coupling of a DEM-only scene": (edit("coupling", "scheme", "strong"), "coupling.scheme"),
    "coupling force tolerance 0": (edit("coupling", "force_tolerance", 0.0), "coupling.force_tolerance"),
    "measured springs of the network tangent": (lambda d: d.setdefault("coupling", {}).update(
        springs="measured", tangent="network"), "coupling.springs"),
    "fill fraction and count": (both_fill_and_count, "fill_fraction"),
    "fill fraction too high": (edit("particles", "fill_fraction", 0.8), "particles.fill_fraction"),
    "no stiffness": (no_stiffness, "kn"),
    "stroke longer than half the tube": (edit("load", "stroke", "10 mm"), "load.stroke"),
    "zero increments": (edit("load", "increments", 0), "load.increments"),
    "slide longer than the box allows": (edit("load", "slide", "3 mm"), "load.slide"),
    "slide of a coupled scene's tube": (lambda d: d.update(scene="bulge"), "load.slide"),
    "friction not a number": (edit("particles", "wall_friction", "high"), "particles.wall_friction"),
    "too few wall segments": (edit("tube", "wall_segments", 3), "tube.wall_segments"),
    "eq3.1 without friction": (lambda d: (d["particles"].update(friction=0.0, wall_friction=0.0),
                                          d.setdefault("accelerator", {}).update(mode="eq3.1")), "eq3.1"),
    "accelerator window too short": (edit("accelerator", "window", 2), "accelerator.window"),
    "unknown linear solver": (edit("accelerator", "linear_solver", "magic"), "accelerator.linear_solver"),
    "accelerator tolerance 0": (edit("accelerator", "tolerance", 0.0), "accelerator.tolerance"),
    "fem elements around not in quarters": (edit("fem", "around", 30), "fem.around"),
    "fem five elements through the wall": (edit("fem", "through", 5), "fem.through"),
    "fem poisson ratio 0.5": (edit("fem", "poisson_ratio", 0.5), "fem.poisson_ratio"),
    "fem young modulus with wrong unit": (edit("fem", "young_modulus", "200 GPa m"), "fem.young_modulus"),
    "elbow without a bend": (edit(None, "scene", "elbow"), "tube.bend_angle"),
    "elbow stroke past the blank": (lambda d: (d.update(scene="elbow"), d["tube"].update(bend_angle="90 deg", bend_radius="45 mm"),
                                               d["load"].update(stroke="20 mm")), "load.stroke"),
    "elbow stroke past the die's exit": (lambda d: (d.update(scene="elbow"), d["tube"].update(
        bend_angle="10 deg", bend_radius="45 mm", straight_length="40 mm"), d.setdefault("die", {}).update(exit_length="1 mm"),
        d["load"].update(stroke="12 mm")), "die.exit_length"),
    "fem elements too long for their width": (lambda d: d.update(scene="bulge", fem={"around": 256, "along": 1}),
                                              "fem.along"),
    "fem elements far finer than the balls": (lambda d: d.update(scene="bulge", fem={"around": 512}), "fem.around"),
    "fem elements far coarser than the balls": (lambda d: (d.update(scene="bulge", fem={"around": 8, "along": 2}),
                                                           d["particles"].update(diameter="0.4 mm")), "fem.around"),
    "negative die clearance": (edit("die", "clearance", "-1 mm"), "die.clearance"),
    "die penalty with wrong unit": (edit("die", "penalty", "1e13 N/m^2"), "die.penalty"),
    "filler stiffness negative": (edit("fem", "filler_stiffness", "-1 N/m^3"), "fem.filler_stiffness"),
    "follow fraction 0": (edit("load", "follow_fraction", 0.0), "load.follow_fraction"),
    "unknown symmetry": (edit(None, "symmetry", "quarter"), "symmetry"),
    "half model of a DEM-only scene": (edit(None, "symmetry", "half"), "symmetry"),
}


@pytest.mark.parametrize("name", BAD)
def test_bad_case_exits_2_naming_the_field(name, tmp_path):
    change, field = BAD[name]
    data = copy.deepcopy(BASE)
    change(data)
    path = write_case(tmp_path / "bad.toml", data)
    r = cli("validate", path)
    assert r.returncode == 2, r.stdout + r.stderr
    assert field in r.stderr
    assert "Traceback" not in r.stderr


def test_run_refuses_bad_case_before_any_solver(tmp_path):
    data = copy.deepcopy(BASE)
    data["particles"]["diameter"] = "-1 mm"
    path = write_case(tmp_path / "bad.toml", data)
    out = tmp_path / "out"
    r = cli("run", path, "--out", out)
    assert r.returncode == 2 and "particles.diameter" in r.stderr
    assert not out.exists()


def test_run_refuses_an_output_folder_it_cannot_write(tmp_path):
    locked = tmp_path / "locked"
    locked.write_text("a file, not a folder")
    r = cli("run", write_case(tmp_path / "ok.toml", BASE), "--out", locked / "out")
    assert r.returncode == 2 and "--out" in r.stderr and "Traceback" not in r.stderr


@pytest.mark.parametrize("name, wildcard", [("kn*100", "*"), ("run%2", "%")])
def test_run_refuses_an_output_folder_liggghts_would_rename(name, wildcard, tmp_path):
    """LIGGGHTS replaces * and % in restart file names (the step, the rank): a checkpoint
    of runs/kn*100 went to runs/kn84350100."""
    r = cli("run", write_case(tmp_path / "ok.toml", BASE), "--out", tmp_path / name)
    assert r.returncode == 2 and "--out" in r.stderr and repr(wildcard) in r.stderr
    assert not (tmp_path / name).exists()


def test_not_toml_and_missing_file(tmp_path):
    (tmp_path / "x.toml").write_text("scene = [unclosed\n")
    r = cli("validate", tmp_path / "x.toml")
    assert r.returncode == 2 and "not valid TOML" in r.stderr
    r = cli("validate", tmp_path / "nothing.toml")
    assert r.returncode == 2 and "no such case file" in r.stderr


@pytest.mark.parametrize("case", sorted((ROOT / "cases").glob("*.toml")), ids=lambda p: p.stem)
def test_shipped_cases_validate(case):
    r = cli("validate", case)
    assert r.returncode == 0, r.stderr


def test_units_convert_to_si():
    assert quantity("30 mm", "m") == pytest.approx(0.03)
    assert quantity("193 GPa", "Pa") == pytest.approx(193e9)
    assert quantity("7.8 g/cm^3", "kg/m^3") == pytest.approx(7800)
    assert quantity("90 deg", "rad") == pytest.approx(1.5707963267948966)


def test_case_derived_values():
    case = load_case(ROOT / "cases" / "settle.toml")
    p = case.particles
    assert case.timestep == pytest.approx(0.2 * (p.mass / max(p.kn, 2.5 * p.kt)) ** 0.5)
    assert case.particle_count == round(0.55 * 3.141592653589793 * 0.0147 ** 2 * 0.012
                                        / (3.141592653589793 * 0.00158 ** 3 / 6))


@pytest.mark.parametrize("flag", ["validate", "run", "dem-script"])
def test_help_on_every_subcommand(flag):
    r = cli(flag, "--help")
    assert r.returncode == 0 and "usage:" in r.stdout


def test_the_fem_element_reaches_the_tube():
    """fem.element picks the P2 hex's integration (fem.solid.ELEMENTS) and fem.through the
    elements through the wall, through the FEM adapter."""
    from adapters.fem import tube_setup
    from fem.solid import ELEMENTS

    data = tomllib.loads((ROOT / "cases" / "elbow-small.toml").read_text())
    assert tube_setup(load_case(ROOT / "cases" / "elbow-small.toml")).element == "full"
    data["fem"]["element"] = "selective"
    setup = tube_setup(parse_case(data))
    assert setup.element == "selective" and ELEMENTS[setup.element][1] == 2
    assert setup.blank.through == 1
    data["fem"]["through"] = 2
    assert tube_setup(parse_case(data)).blank.through == 2


def test_an_elbow_too_coarse_for_the_softening_branch_is_warned_naming_fem_along():
    """Past its limit point the tube needs elements along of the benchmark's 0.3125 mm
    (0.0857 of the wrinkle half-wavelength 1.728 √(r t) = 3.65 mm at D 30, t 0.3) over the
    stroke, two elements through the wall and selective integration: a uniform 3 mm mesh
    with full integration, one through, is warned naming fem.along, fem.element and
    fem.through, a fine zone shorter than the stroke naming fem.fine_length; none with
    fem.fine_along = 0.3125 mm, fem.through = 2 and selective integration."""
    data = tomllib.loads((ROOT / "cases" / "elbow.toml").read_text())
    data["fem"].update(element="full", through=1)
    data["fem"].pop("fine_along", None)
    coarse = softening_resolution(parse_case(data))
    assert abs(coarse["half_wavelength_mm"] - 3.647) < 1e-3 and abs(coarse["limit_mm"] - 0.3125) < 1e-9
    assert "fem.along = 36 (3.06 mm along)" in coarse["warning"] and 'fem.element = "full"' in coarse["warning"]
    assert "fem.through = 1" in coarse["warning"]
    data["fem"].update(fine_along="0.3125 mm", fine_length="40 mm", element="selective", through=2)
    short = softening_resolution(parse_case(data))
    assert short["warning"].startswith("fem.fine_length = 40 mm, less than the stroke 70.7 mm")
    del data["fem"]["fine_length"]
    fine = softening_resolution(parse_case(data))
    assert fine["warning"] is None and fine["element_along_mm"] <= fine["limit_mm"]


def test_bench_solve_refuses_a_repeat_count_out_of_range():
    r = cli("bench-solve", "--repeats", "0")
    assert r.returncode == 2 and "--repeats = 0: allowed 1..100" in r.stderr and "Traceback" not in r.stderr
