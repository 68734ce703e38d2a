"""The filler's contact model derived from the case (orchestrator.contact): the Hertz
stiffness at a bed's operating force against Hertz's own law; LIGGGHTS' linear contacts
keep their dynamics in steps when the stiffness changes. Units SI."""
from __future__ import annotations

import copy
import json
import math
import tomllib

import pytest

from orchestrator.case import parse_case
from orchestrator.case.quantities import quantity
from orchestrator.contact import COORDINATION, ContactModel, hertz_at_force, operating_force
from tests.conftest import ROOT, SMALL_CASE, cli, write_case

E, NU, D = 150e9, 0.26, 1.62e-3       # cast-iron balls of the default elbow (E assumed, typical 100-170 GPa)


def test_the_hertz_tangent_is_the_slope_of_hertz_law_at_the_force():
    """F(δ) = 4/3 E* √R* δ^(3/2) for two equal balls: kn at F equals dF/dδ there
    (central difference), and kt is Mindlin's share of it."""
    e_eff, r_eff = E / (2 * (1 - NU ** 2)), D / 4
    law = lambda delta: 4 / 3 * e_eff * math.sqrt(r_eff) * delta ** 1.5  # noqa: E731
    force = 5.0
    delta = (force / (4 / 3 * e_eff * math.sqrt(r_eff))) ** (2 / 3)
    h = 1e-6 * delta
    kn, kt = hertz_at_force(E, NU, D, force)
    assert kn == pytest.approx((law(delta + h) - law(delta - h)) / (2 * h), rel=1e-8)
    assert kt / kn == pytest.approx(2 * (1 - NU) / (2 - NU))


def test_the_operating_force_of_a_simple_cubic_bed_is_pressure_times_d_squared():
    """A simple cubic lattice (φ = π/6, six contacts per ball) under p: each contact
    carries a cube face's force, p d²."""
    assert operating_force(2e6, D, math.pi / 6, coordination=6) == pytest.approx(2e6 * D ** 2, rel=1e-12)


def test_a_case_at_an_operating_pressure_gets_the_stiffness_of_real_balls():
    """The default elbow's balls as cast iron at 1 and 3.4 MPa of filler pressure: kn
    within the 2.6-7.8e6 N/m that Hertz gives at the 2-10 N those pressures put on a
    contact, rising as p^(1/3); the summary's words name where it came from."""
    data = tomllib.loads((ROOT / "cases" / "elbow.toml").read_text())
    assert (quantity(data["particles"]["youngs_modulus"], "Pa"), data["particles"]["poisson_ratio"]) == (E, NU)
    stiffness = {}
    for p in (1e6, 3.4e6):
        d = copy.deepcopy(data)
        d["particles"]["operating_pressure"] = f"{p} Pa"
        case = parse_case(d)
        contact = ContactModel.from_sections(case.particles, case.dem)
        stiffness[p] = contact.kn
        assert 2.6e6 < contact.kn < 7.8e6
        assert contact.stiffness.startswith("Hertz tangent") and "operating_pressure" in contact.stiffness
        assert f"{COORDINATION:g} contacts per ball" in contact.stiffness
    assert stiffness[3.4e6] / stiffness[1e6] == pytest.approx(3.4 ** (1 / 3), rel=1e-9)


def settle_in_steps(folder, kn: float, viscous) -> dict:
    """The small settle without gravity at ``kn`` = kt, its length in steps and its drag
    ``viscous`` (a case value): the run's summary."""
    data = copy.deepcopy(SMALL_CASE)
    data["particles"].update(kn=f"{kn} N/m", kt=f"{kn} N/m")
    data["dem"].update(gravity="0 m/s^2", max_settle_time="2000 steps", check_every=500, settle_tolerance=1e-9,
                       viscous_damping=viscous)
    folder.mkdir()
    r = cli("run", write_case(folder / "case.toml", data), "--out", folder / "out")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return json.loads((folder / "out" / "summary.json").read_text())


def test_a_relaxation_counted_in_steps_is_the_same_at_a_stiffer_filler(tmp_path):
    """Linear contacts without gravity have no scale of their own in steps: at 16 × kn the
    step is 1/4, the damping rates 4 × (contact dashpots from ζ, the drag counted per step),
    and LIGGGHTS' trajectory in steps is the same to rounding (powers of 2 scale exactly),
    so the relaxation costs the same steps and ends at the same unbalanced ratio. The drag
    given in 1/s instead is a quarter per step at 16 × kn, and the relaxation differs."""
    base = settle_in_steps(tmp_path / "kn", 2e5, "2e-4 /step")
    stiff = settle_in_steps(tmp_path / "kn16", 3.2e6, "2e-4 /step")
    per_second = settle_in_steps(tmp_path / "kn16-per-s", 3.2e6, f"{2e-4 / base['model']['timestep_s']!r} /s")
    assert stiff["model"]["timestep_s"] == pytest.approx(base["model"]["timestep_s"] / 4, rel=1e-12)
    assert base["relaxation"]["steps"] == stiff["relaxation"]["steps"] == 2000
    assert stiff["final_unbalanced_ratio"] == pytest.approx(base["final_unbalanced_ratio"], rel=1e-9)
    assert abs(per_second["final_unbalanced_ratio"] / base["final_unbalanced_ratio"] - 1) > 1e-3
