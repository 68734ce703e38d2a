"""The filler studies (``orchestrator filler-study``, orchestrator.studies.filler): their
plans are runnable cases that differ from the short elbow only where they say, the
material run's stiffness is the case's Hertz derivation, and the scheme verdict holds
each run to the targets. Solver-free (the runs themselves are ``make kn-sweep`` and
``make scheme-independence``)."""
from __future__ import annotations

import tomllib

import pytest

from orchestrator.case import dump_case, parse_case
from orchestrator.studies import filler
from orchestrator.studies.extremes import BASE
from orchestrator.studies.tradeoff import with_settings
from tests.conftest import cli

BASE_CASE = tomllib.loads(BASE.read_text())


def _case(settings: dict):
    return parse_case(tomllib.loads(dump_case(with_settings(BASE_CASE, settings))))


def test_a_setting_of_none_removes_the_key():
    data = with_settings(BASE_CASE, {"particles.kn": None, "particles.poisson_ratio": 0.26})
    assert "kn" not in data["particles"] and data["particles"]["poisson_ratio"] == 0.26
    assert BASE_CASE["particles"]["kn"] == "2e5 N/m"        # the base is not changed


def test_the_stiffness_plan_sweeps_kn_strongly_coupled_and_staggered_at_the_stiffest():
    cases = {label: _case(s) for label, s in filler.stiffness_plan()}
    base = parse_case(BASE_CASE)
    for label, case in cases.items():
        assert (case.load.stroke, case.load.increments, case.fem) == (base.load.stroke, base.load.increments, base.fem)
    kn = {label: case.contact_model.kn for label, case in cases.items()}
    assert [kn[f"kn={k}"] for k in ("2e5", "2e6", "2e7")] == [2e5, 2e6, 2e7]
    assert kn["kn=2e7,staggered"] == 2e7 and cases["kn=2e7,staggered"].coupling.scheme == "staggered"
    assert all(c.coupling.scheme == "strong" for label, c in cases.items() if label != "kn=2e7,staggered")
    assert 2.6e6 <= kn["material"] <= 7.8e6        # Hertz of steel or cast-iron balls at 2-10 N a contact


def test_the_scheme_plan_halves_and_doubles_the_tolerances_and_the_increment():
    cases = dict((label, _case(s)) for label, s in filler.scheme_plan())
    ref = cases["defaults"]
    assert ref.coupling.scheme == "strong" and ref.load.increments == 3
    assert cases["tolerances x0.5"].coupling.force_tolerance == ref.coupling.force_tolerance / 2
    assert cases["tolerances x0.5"].coupling.displacement_tolerance == ref.coupling.displacement_tolerance / 2
    assert cases["tolerances x2"].coupling.force_tolerance == ref.coupling.force_tolerance * 2
    assert cases["increment halved"].load.increments == 2 * ref.load.increments
    assert len({c.contact_model.kn for c in cases.values()}) == 1


def _row(label, force, ovality, completed=True):
    return {"label": label, "completed": completed, "forming_force_N": force, "final_max_ovality": ovality}


@pytest.mark.parametrize("force, ovality, completed, passed", [
    (1015.0, 0.0240, True, True),       # +1.5 %, +0.4 points
    (1030.0, 0.0200, True, False),      # +3 %
    (1000.0, 0.0260, True, False),      # +0.6 points
    (1000.0, 0.0200, False, False),     # did not complete
])
def test_the_scheme_verdict_holds_each_run_to_the_targets(force, ovality, completed, passed):
    verdict = filler.scheme_verdict([_row("defaults", 1000.0, 0.020), _row("other", force, ovality, completed)])
    assert verdict["passed"] is passed
    if completed:
        assert verdict["changes"][0]["force"] == pytest.approx(force / 1000 - 1)
        assert verdict["changes"][0]["ovality"] == pytest.approx(ovality - 0.020)


def test_a_bad_time_limit_is_refused_with_exit_2(tmp_path):
    r = cli("filler-study", "scheme", "--time-limit", "-5", "--out", tmp_path)
    assert r.returncode == 2 and "--time-limit -5" in r.stderr and "Traceback" not in r.stderr
    assert not any(tmp_path.iterdir())


def test_an_unknown_run_label_is_refused_with_exit_2(tmp_path):
    r = cli("filler-study", "stiffness", "--only", "kn=3e9", "--out", tmp_path)
    assert r.returncode == 2 and "no run 'kn=3e9'" in r.stderr and "material" in r.stderr
    assert not any(tmp_path.iterdir())


def test_the_relax_study_case_relaxes_exactly_its_steps_at_its_drag():
    """relax-study's case: the material's stiffness, strong, one increment of the stroke,
    and each relaxation exactly ``steps`` long (no tolerance ends it early) at the drag
    counted per step."""
    from orchestrator.studies.relaxation import case_with

    case = parse_case(tomllib.loads(dump_case(case_with(BASE_CASE, "1e-3 /step", 1900, 2e-3))))
    step = case.contact_model.timestep
    assert case.coupling.scheme == "strong" and case.contact_model.kn == _case(filler.MATERIAL).contact_model.kn
    assert (case.load.stroke, case.load.increments) == (2e-3, 1)
    assert case.load.relax_time == case.dem.max_settle_time == pytest.approx(1900 * step, rel=1e-12)
    assert case.contact_model.viscous * step == pytest.approx(1e-3, rel=1e-12)


@pytest.mark.parametrize("args, message", [(["--drag", "2 /step"], "dem.viscous_damping = '2 /step': allowed at most 1"),
                                           (["--steps", "0"], "--steps 0: must be at least 1"),
                                           (["--stroke", "12"], "--stroke 12: allowed 0 < stroke < 10 mm")])
def test_the_relax_study_refuses_bad_input_with_exit_2(tmp_path, args, message):
    r = cli("relax-study", *args, "--out", tmp_path / "out")
    assert r.returncode == 2 and message in r.stderr and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()
