"""The energy account (orchestrator.energy, fem.material, fem.tube): each term against an
independent answer. Units: SI for the account, mm-N-MPa for the FEM."""
from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import quad

from fem.material import Steel, State, stored_energy, update
from orchestrator.energy import balance, contact_energy, kinetic_energy

STAINLESS = Steel(young=200e3, poisson=0.3, yield_stress=230.0, strength=1200.0, exponent=0.4)


@pytest.mark.parametrize("model", ["linear_elastic", "elastic", "small_strain_j2", "finite_strain_j2"])
def test_the_stored_energy_is_the_potential_of_the_stress(model):
    """dW/dF by central differences equals the stress of fem.material.update at a fixed
    (for J2: plastically deformed, committed) state, a yield stress out of reach so the
    update is elastic; W is 0 at rest and ≥ 0 near it."""
    rng = np.random.default_rng(3)
    state = State.initial(6, model)
    if model.endswith("j2"):
        _, state = update(STAINLESS, model, np.eye(3) + 0.02 * rng.standard_normal((6, 3, 3)), state)
    steel = Steel(young=200e3, poisson=0.3, yield_stress=1e9) if model.endswith("j2") else STAINLESS
    F = np.eye(3) + 0.01 * rng.standard_normal((6, 3, 3))
    P, _ = update(steel, model, F, state)
    h, dW = 1e-7, np.empty_like(F)
    for i in range(3):
        for j in range(3):
            E = np.zeros((3, 3))
            E[i, j] = h
            dW[:, i, j] = (stored_energy(steel, model, F + E, state) - stored_energy(steel, model, F - E, state)) / (2 * h)
    np.testing.assert_allclose(dW, P, atol=1e-6 * np.abs(P).max())
    np.testing.assert_allclose(stored_energy(steel, model, np.tile(np.eye(3), (6, 1, 1)), State.initial(6, model)), 0,
                               atol=1e-12)


def test_the_stored_energy_vanishes_where_a_plastic_state_is_unloaded():
    """After a large plastic step (det b̄e drifts from 1 in the return map), the energy at
    the stress-free configuration of that state is 0, not ½μ(tr b̄e − 3)."""
    F = np.array([[[1.08, 0.05, 0.0], [0.0, 0.95, 0.0], [0.0, 0.0, 0.97]]])
    _, state = update(STAINLESS, "finite_strain_j2", F, State.initial(1, "finite_strain_j2"))
    assert abs(np.linalg.det(state.plastic)[0] - 1) > 1e-6       # the drift the energy must allow for
    # Stress-free: b̄e = λ I, i.e. F̄ = λ^½ (C̄p⁻¹)^-½, with J = 1.
    w, v = np.linalg.eigh(state.plastic[0])
    free = v @ np.diag(w ** -0.5) @ v.T
    free /= np.cbrt(np.linalg.det(free))
    P, _ = update(Steel(young=200e3, poisson=0.3, yield_stress=1e9), "finite_strain_j2", free[None], state)
    assert np.abs(P).max() < 1e-8 * STAINLESS.young
    assert abs(stored_energy(STAINLESS, "finite_strain_j2", free[None], state)[0]) < 1e-10 * STAINLESS.yield_stress


@pytest.mark.parametrize("exponent", [0.0, 0.4])
def test_the_plastic_work_is_the_integral_of_the_flow_stress(exponent):
    steel = Steel(yield_stress=230.0, strength=1200.0 if exponent else 0.0, exponent=exponent)
    for e in (1e-4, 0.05, 0.6):
        assert steel.flow_work(e) == pytest.approx(quad(steel.flow_stress, 0, e, epsabs=0, epsrel=1e-12)[0], rel=1e-10)
    assert Steel().flow_work(0.3) == 0


def test_contact_and_kinetic_energy_by_hand():
    """Two springs (kn 2e5, kt 1e5 N/m): δ 1 µm with Fn 0.2 N, and δ 2 µm with Fn 0.4 N and
    Ft 0.03 N; one ball of 1 g at 2 m/s spinning at 10 rad/s, radius 1 mm."""
    overlap = np.array([1e-6, 2e-6])
    fn = np.array([[0.2, 0, 0], [0, 0.4, 0]])
    ft = np.array([[0, 0, 0], [0, 0, 0.03]])
    assert contact_energy(overlap, fn, ft, 1e5) == pytest.approx(0.5 * 0.2e-6 + 0.5 * 0.8e-6 + 0.5 * 0.03 ** 2 / 1e5)
    e = kinetic_energy(np.array([1e-3]), np.array([[2.0, 0, 0]]), np.array([1e-3]), np.array([[0, 0, 10.0]]))
    assert e == pytest.approx(0.5 * 1e-3 * 4 + 0.5 * 0.4 * 1e-3 * 1e-6 * 100)


def test_the_residual_is_the_fem_error_less_the_coupling_mismatch():
    """balance(): with the filler's dissipation its closure, work in − stored − dissipated
    is the tube's own residual less the staggered coupling's mismatch, for any terms."""
    rng = np.random.default_rng(5)
    tube = dict(zip(["punch_work", "load_work", "predictor_work", "elastic", "penalty", "plastic", "die_friction"],
                    rng.uniform(0.1, 2.0, 7)))
    tube["residual"] = (tube["punch_work"] + tube["load_work"] + tube["predictor_work"] - tube["elastic"]
                        - tube["penalty"] - tube["plastic"] - tube["die_friction"])
    b = balance(tube, punch_face_work=1.3, wall_work=-0.7, filler_change=0.2, kinetic=0.01)
    assert b["residual_J"] == pytest.approx(b["fem_residual_J"] - b["coupling_mismatch_J"], abs=1e-14)
    assert b["filler_dissipation_J"] == pytest.approx(1.3 - 0.7 - 0.2 - 0.01)
    assert b["relative_residual"] == pytest.approx(b["residual_J"] / (tube["punch_work"] + 1.3))


@pytest.fixture(scope="module")
def pushed_in_steps():
    """A plastic half tube (D 30, t 0.3, 30 mm) pushed 1 mm into the 90° die's bend with
    friction 0.05, a leading plug and the stiffness predictor, under wall forces that
    change every step: the tube's account after 2 and after 8 steps."""
    from fem.die import Die
    from fem.material import choose_model
    from fem.tube import Tube, TubeSetup
    from meshes.blank import Blank
    from meshes.tube import Centreline

    def push(steps: int) -> tuple[dict, Tube]:
        line = Centreline(30.0, 45.0, math.pi / 2, 30.0)
        tube = Tube(TubeSetup(Blank(15.0, 0.3, 30.0, around=16, along=6, half=True), STAINLESS,
                              choose_model(STAINLESS, large_rotations=True),
                              die=Die(line, radius=15.01, friction=0.05, penalty=1e4), front_plug=3.0, foundation=100.0))
        triangles = tube.wall.triangles
        centres = tube.wall.points()[triangles].mean(axis=1)
        radial = centres * [0, 1, 1] / np.linalg.norm(centres[:, 1:], axis=1, keepdims=True)
        rng = np.random.default_rng(1)
        for k, stroke in enumerate(np.arange(1, steps + 1) / steps):
            f = radial * (0.2 + 0.05 * k) * rng.uniform(0.5, 1.5, (len(triangles), 1))
            tube.set_wall_forces(np.arange(len(triangles)), np.full((len(triangles), 3), 1 / 3), f)
            assert tube.advance(float(stroke)).converged
        return tube.energy(), tube
    return {n: push(n) for n in (2, 8)}


@pytest.mark.slow
def test_the_tubes_account_closes_as_its_steps_shrink(pushed_in_steps):
    """The FEM's work in (punch, loads, predictor) against its exact state energies and
    dissipations: the residual is the trapezoid rule's error, under 1 % of the punch
    work at 8 steps per mm and smaller than at 2; the state energies agree between the two."""
    coarse, fine = pushed_in_steps[2][0], pushed_in_steps[8][0]
    assert fine["plastic"] > 5 * fine["elastic"] > 0 and fine["die_friction"] > 0 and fine["penalty"] > 0
    assert abs(fine["residual"]) < 0.01 * fine["punch_work"]
    assert abs(fine["residual"]) < abs(coarse["residual"])
    assert fine["plastic"] == pytest.approx(coarse["plastic"], rel=0.01)


@pytest.mark.slow
def test_the_die_friction_dissipation_is_mu_times_normal_force_times_slip(pushed_in_steps):
    """Over the last sub-step (slip since its start): ∫ μ p |s| dA against μ × the die's
    normal force × the punch's sub-step (the tube slides nearly as a whole behind the
    bend; the regularised friction is a little below μ p where the slip is small)."""
    tube = pushed_in_steps[8][1]
    c = tube.contact
    ratio = c.slip_dissipation() / (0.05 * c.normal_force() * tube._substep)
    assert 0.8 < ratio < 1.01        # 0.887 measured: the tube shortens, so its front slips less than the punch


def test_the_predictor_work_closes_the_account_of_a_linear_tube():
    """A linear elastic half tube (no die) fed 1 mm in 4 increments on the stiffness
    predictor of 100 N/mm³, under wall forces that change in size and pattern every
    increment. For a linear model the trapezoid rule over equilibrium states is exact, so
    the punch's, the loads' and the predictor's work equal the elastic energy to the
    Newton tolerance, while the predictor's work is a large part of it. (Taken along each
    sub-step's straight path from its newly predicted anchor, the predictor's work also
    counts ½ k Δp·Δu per sub-step, the anchor's own move, which no state of the tube holds.)"""
    from fem.tube import Tube, TubeSetup
    from meshes.blank import Blank

    tube = Tube(TubeSetup(Blank(15.0, 0.3, 30.0, around=16, along=6, half=True), Steel(young=200e3, poisson=0.3),
                          "linear_elastic", foundation=100.0))
    triangles = tube.wall.triangles
    centres = tube.wall.points()[triangles].mean(axis=1)
    radial = centres * [0, 1, 1] / np.linalg.norm(centres[:, 1:], axis=1, keepdims=True)
    rng = np.random.default_rng(2)
    for k in range(4):
        f = radial * (0.5 + 0.5 * k) * rng.uniform(-1.0, 2.0, (len(triangles), 1))
        tube.set_wall_forces(np.arange(len(triangles)), np.full((len(triangles), 3), 1 / 3), f)
        assert tube.advance(0.25 * (k + 1)).converged
    e = tube.energy()
    assert e["elastic"] > 0
    assert abs(e["predictor_work"]) > 0.1 * e["elastic"]
    assert abs(e["residual"]) < 1e-6 * e["elastic"]


@pytest.mark.slow
def test_the_account_takes_the_tangential_stiffness_of_the_contact_model(tmp_path):
    """A case that gives kn and no kt (kt = kn, orchestrator.contact): the elbow's account
    divides the tangential springs' force by that kt, not by the case's missing value."""
    import json
    import tomllib

    from tests.conftest import ROOT, cli, write_case

    data = tomllib.loads((ROOT / "cases" / "elbow-small.toml").read_text())
    del data["particles"]["kt"]
    data["load"].update(stroke="1 mm", increments=1, relax_time="0.25 ms")
    data["dem"].update(max_settle_time="1 ms")
    data["fem"].update(around=24, along=10)
    r = cli("run", write_case(tmp_path / "no-kt.toml", data), "--out", tmp_path / "out")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    summary = json.loads((tmp_path / "out" / "summary.json").read_text())
    assert summary["model"]["kt_N_per_m"] == summary["model"]["kn_N_per_m"] == 2e5
    assert summary["energy_balance"]["filler_elastic_change_J"] != 0
    assert math.isfinite(summary["energy_balance"]["relative_residual"])
