"""The FEM blank's mesh along the tube: equal or graded elements (meshes.blank), and the
elbow case's grading (orchestrator.case: fem.fine_along, fem.fine_length)."""
from __future__ import annotations

import hashlib
import json
import tomllib
from pathlib import Path

import numpy as np
import pytest

from meshes.blank import Blank, build, dimple, stations
from orchestrator.case import parse_case

ROOT = Path(__file__).resolve().parents[1]


def test_the_grading_is_the_one_the_calculix_reference_ran():
    """The element boundaries of each stored run of the limit-point study (the decks'
    SHA-256 in orchestrator/studies/data/limit_point.json, and in its two-through series)
    come again from stations(): the runs stay reusable, and the benchmark's mesh is the
    reference's."""
    from orchestrator.studies.limit_point_reference import DATA, LENGTH, TWO_THROUGH, deck
    data = json.loads(DATA.read_text())
    two = json.loads(TWO_THROUGH.read_text())
    for r in data["runs"][:3] + [data["through_check"]] + two["runs"]:
        bounds = stations(LENGTH, r["element_along_mm"], r["fine_length_mm"])
        text = deck(r["around"], r["through"], bounds, travel=r["reached_mm"])
        assert len(bounds) - 1 == r["along"]
        assert hashlib.sha256(text.encode()).hexdigest() == r["deck_sha256"]


@pytest.mark.parametrize("at", ["start", "end"])
def test_stations_are_fine_at_one_end_and_grow_to_the_coarsest(at):
    x = stations(110.0, 0.625, 70.7, growth=1.2, coarsest=3.0, at=at)
    h = np.diff(x) if at == "start" else np.diff(x)[::-1]       # from the fine end
    fine = int(np.ceil(70.7 / 0.625))
    assert x[0] == 0.0 and x[-1] == pytest.approx(110.0, abs=1e-12)
    assert np.allclose(h[:fine], 0.625) and h[fine] > 0.625
    assert np.all(h[fine:] <= 3.0 + 1e-12) and np.all(h[fine + 1:] / h[fine:-1] <= 1.2 + 1e-12)


def test_a_graded_blank_has_its_element_boundaries_on_the_nodes():
    bounds = tuple(stations(30.0, 0.5, 10.0, coarsest=2.0, at="end"))
    blank = Blank(15.0, 0.3, 30.0, around=16, half=True, bounds=bounds)
    mesh, _ = build(blank)
    x = np.unique(mesh.geometry.x[:, 0].round(9))
    assert blank.along == len(bounds) - 1 and np.allclose(x, bounds, atol=1e-8)
    assert np.allclose(blank.element_lengths, np.diff(bounds))


def test_bounds_that_do_not_rise_from_0_to_the_length_are_refused():
    with pytest.raises(ValueError, match="blank.bounds: must rise from 0 to length = 30"):
        Blank(15.0, 0.3, 30.0, bounds=(0.0, 20.0, 10.0, 30.0))


def test_a_dimpled_blank_is_the_calculix_deck_s_dimple():
    """The seeded imperfection (meshes.blank.dimple) moves the blank's nodes as the
    CalculiX deck's: outward by |depth| at its centre on the −y crown, the wall's
    thickness kept, nothing on the +y side or far along; a dimple as deep as the wall is
    refused, naming the field."""
    from orchestrator.studies.limit_point_reference import mesh

    depth, at, width = -0.03, 6.5, 1.5
    plain = Blank(15.0, 0.3, 20.0, around=16, through=2, along=40, half=True)
    dimpled = Blank(15.0, 0.3, 20.0, around=16, through=2, along=40, half=True, dimple=(depth, at, width))
    x0, x1 = build(plain)[0].geometry.x, build(dimpled)[0].geometry.x
    radial = np.hypot(x1[:, 1], x1[:, 2]) - np.hypot(x0[:, 1], x0[:, 2])
    crown = np.isclose(x0[:, 0], at) & (x0[:, 1] < -14.0) & np.isclose(x0[:, 2], 0.0, atol=1e-9)
    assert crown.sum() == 3 and np.allclose(radial[crown], -depth, atol=1e-12)
    assert np.all(np.abs(radial[x0[:, 1] >= 0]) < 1e-12)
    assert np.all(np.abs(radial[np.abs(x0[:, 0] - at) > 6 * width]) < 1e-12)
    nodes, _ = mesh(16, 2, np.array([0.0, at, 2 * at]))
    moved = np.hypot(*dimple(nodes, depth, at, width)[:, 1:].T) - np.hypot(*nodes[:, 1:].T)
    assert abs(moved.max() + depth) < 1e-12 and moved.max() == pytest.approx(radial.max(), abs=1e-12)
    with pytest.raises(ValueError, match="blank.dimple"):
        Blank(15.0, 0.3, 20.0, dimple=(0.3, at, width))


def elbow(**fem):
    data = tomllib.loads((ROOT / "cases" / "elbow.toml").read_text())
    data["fem"].update(fem)
    return parse_case(data)


def test_the_elbow_is_fine_over_the_stroke_and_graded_behind():
    """fem.fine_along over the front stroke (the material that passes the bend), rounded up
    to whole elements, then ×1.2 towards the rear up to fem.along's length."""
    case = elbow(fine_along="0.625 mm")
    h = np.diff(case.fem_stations)[::-1] * 1e3          # mm, from the front end
    fine = int(np.ceil(case.load.stroke / 0.625e-3 - 1e-9))
    assert np.allclose(h[:fine], 0.625) and fine * 0.625e-3 >= case.load.stroke
    assert h.max() <= 110.0 / case.fem.along + 1e-9 and case.fem_along == len(h)


@pytest.mark.parametrize("fem, message", [
    (dict(fine_along="4 mm"), "fem.fine_along = 4 mm: allowed 0.295 mm"),
    (dict(fine_along="0.1 mm"), "fem.fine_along = 0.1 mm: allowed 0.295 mm"),
    (dict(fine_length="50 mm"), "fem.fine_length: needs fem.fine_along"),
])
def test_a_bad_fine_zone_names_the_field(fem, message):
    from orchestrator.case import CaseError
    with pytest.raises((CaseError, ValueError), match=message):
        elbow(**fem)


def test_a_fine_zone_is_for_the_elbow_only():
    from orchestrator.case import CaseError
    data = tomllib.loads((ROOT / "cases" / "bulge.toml").read_text())
    data.setdefault("fem", {})["fine_along"] = "1 mm"
    with pytest.raises((CaseError, ValueError), match="fem.fine_along, fem.fine_length: for the elbow scene"):
        parse_case(data)


def test_the_fine_elbow_case_is_the_default_on_the_mesh_the_rule_asks_for():
    """cases/elbow-fine.toml differs from cases/elbow.toml only in its FEM blank, and meets
    the softening branch's rule (no warning): 0.3125 mm over the stroke, two through the wall,
    selective, 247 along."""
    from orchestrator.case import load_case, softening_resolution
    fine, default = load_case(ROOT / "cases" / "elbow-fine.toml"), load_case(ROOT / "cases" / "elbow.toml")
    assert softening_resolution(fine)["warning"] is None and softening_resolution(default)["warning"]
    assert fine.fem_along == 247 and fine.fem.through == 2 and fine.fem.element == "selective"
    for section in ("tube", "die", "particles", "dem", "load", "coupling"):
        assert getattr(fine, section) == getattr(default, section), section
