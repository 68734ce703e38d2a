"""The stress update at quadrature points (no FEM): against a 1D return map, its own
finite differences, and objectivity. Units mm, N, MPa."""
from __future__ import annotations

import numpy as np
import pytest

from orchestrator.studies.fem_benchmarks import STAINLESS as STEEL, one_d_return_map, strain_cycle
from fem.material import State, Steel, complex_step_tangent, elastic_tangent, plastic_tangent, tangent, update



def uniaxial(steel: Steel, model: str, strains: np.ndarray) -> np.ndarray:
    """σ11 along an axial strain history with σ22 = σ33 = 0, by Newton on the lateral
    stretches with the complex-step tangent."""
    state = State.initial(1, model)
    lateral, out = 1.0, []
    for eps in strains:
        for _ in range(30):
            F = np.diag([1 + eps, lateral, lateral])[None]
            P, A, trial = tangent(steel, model, F, state)
            r = P[0, 1, 1]
            if abs(r) < 1e-11 * steel.yield_stress:
                break
            lateral -= r / (A[0, 1, 1, 1, 1] + A[0, 1, 1, 2, 2])
        state = trial
        out.append(P[0, 0, 0])
    return np.array(out)


def test_small_strain_j2_uniaxial_matches_1d_return_map():
    strains = strain_cycle(0.01, 40)
    np.testing.assert_allclose(uniaxial(STEEL, "small_strain_j2", strains), one_d_return_map(STEEL, strains),
                               rtol=0, atol=1e-8 * STEEL.yield_stress)


def test_finite_strain_j2_uniaxial_approaches_small_strain_at_small_strain():
    """At 0.3 % strain the kinematic difference is O(ε): below 1 % of the stress."""
    strains = strain_cycle(0.003, 20)
    small = uniaxial(STEEL, "small_strain_j2", strains)
    large = uniaxial(STEEL, "finite_strain_j2", strains)
    assert np.abs(large - small).max() < 0.01 * np.abs(small).max()


@pytest.mark.parametrize("model", ["elastic", "finite_strain_j2"])
def test_finite_strain_models_are_linear_elastic_at_small_strain(model):
    """From the virgin state, a strain of 1e-6 gives Hooke's stress to 1e-5 (the
    hyperelastic model once started with zero shear stiffness)."""
    rng = np.random.default_rng(4)
    eps = 1e-6 * rng.standard_normal((4, 3, 3))
    eps = 0.5 * (eps + np.swapaxes(eps, 1, 2))
    P, _ = update(STEEL, model, np.eye(3) + eps, State.initial(4, model))
    hooke, _ = update(STEEL, "linear_elastic", np.eye(3) + eps, State.initial(4, "linear_elastic"))
    np.testing.assert_allclose(P, hooke, rtol=0, atol=1e-5 * np.abs(hooke).max())


@pytest.mark.parametrize("model", ["elastic", "small_strain_j2", "finite_strain_j2"])
def test_complex_step_tangent_matches_finite_differences(model):
    rng = np.random.default_rng(0)
    F = np.eye(3) + 0.02 * rng.standard_normal((5, 3, 3))
    state = State.initial(5, model)
    _, state = update(STEEL, model, np.eye(3) + 0.01 * rng.standard_normal((5, 3, 3)), state)
    _, A, _ = tangent(STEEL, model, F, state)
    h = 1e-7
    for k, l in [(0, 0), (0, 1), (2, 1)]:
        dF = np.zeros((3, 3))
        dF[k, l] = h
        fd = (update(STEEL, model, F + dF, state)[0] - update(STEEL, model, F - dF, state)[0]) / (2 * h)
        np.testing.assert_allclose(A[:, :, :, k, l], fd, rtol=1e-5, atol=1e-6 * STEEL.young)


PERFECTLY_PLASTIC = Steel(young=STEEL.young, poisson=STEEL.poisson, yield_stress=250.0)


@pytest.mark.parametrize("model", ["linear_elastic", "elastic", "small_strain_j2", "finite_strain_j2"])
@pytest.mark.parametrize("volumetric", [True, False])
@pytest.mark.parametrize("steel", [STEEL, PERFECTLY_PLASTIC], ids=["swift", "perfectly_plastic"])
def test_the_closed_form_tangents_are_the_complex_step(model, volumetric, steel):
    """After a plastic history (C̄p⁻¹ ≠ I, εp ≠ 0), at points that stay elastic and at
    points that yield, the closed forms equal the complex step of the stress update to
    round-off; the tangent of the mix takes each point from its own form."""
    rng = np.random.default_rng(2)
    strain = 0.004 * rng.standard_normal((40, 3, 3))
    _, state = update(steel, model, np.eye(3) + strain, State.initial(40, model))
    F = np.eye(3) + 1.5 * strain + 1e-4 * rng.standard_normal((40, 3, 3))
    F[::2] = np.eye(3) + 0.9 * strain[::2]                # every other point unloads elastically
    _, A, trial = tangent(steel, model, F, state, volumetric)
    elastic = trial.eps_p == state.eps_p
    assert elastic[::2].all() and (model in ("linear_elastic", "elastic") or not elastic[1::2].any())
    reference = complex_step_tangent(steel, model, F, state, volumetric)
    at = State(state.plastic[elastic], state.eps_p[elastic])
    np.testing.assert_allclose(elastic_tangent(steel, model, F[elastic], at, volumetric), reference[elastic],
                               rtol=0, atol=1e-12 * steel.young)
    if model in ("small_strain_j2", "finite_strain_j2"):
        yields = State(state.plastic[~elastic], state.eps_p[~elastic])
        np.testing.assert_allclose(plastic_tangent(steel, model, F[~elastic], yields, volumetric),
                                   reference[~elastic], rtol=0, atol=1e-12 * steel.young)
    np.testing.assert_allclose(A, reference, rtol=0, atol=1e-12 * steel.young)


def test_finite_strain_j2_is_objective():
    """A rigid rotation superposed at every step rotates P and leaves ε̄p unchanged."""
    rng = np.random.default_rng(1)
    a, b = State.initial(3, "finite_strain_j2"), State.initial(3, "finite_strain_j2")
    stretch = np.eye(3) + 0.08 * np.array([[1, 0.3, 0], [0.3, -0.5, 0], [0, 0, -0.5]])
    for t in np.linspace(0.1, 1.0, 10):
        F = np.eye(3) + t * (stretch - np.eye(3)) + 0.001 * rng.standard_normal((3, 3))
        angle = 1.5 * t
        Q = np.array([[np.cos(angle), -np.sin(angle), 0], [np.sin(angle), np.cos(angle), 0], [0, 0, 1]])
        Pa, a = update(STEEL, "finite_strain_j2", np.broadcast_to(F, (3, 3, 3)).copy(), a)
        Pb, b = update(STEEL, "finite_strain_j2", np.broadcast_to(Q @ F, (3, 3, 3)).copy(), b)
        np.testing.assert_allclose(Pb, Q @ Pa, atol=1e-9 * STEEL.yield_stress)
    assert a.eps_p.min() > 0.01
    np.testing.assert_allclose(b.eps_p, a.eps_p, rtol=1e-12)


def test_bad_material_names_the_field():
    with pytest.raises(ValueError, match="material.poisson"):
        Steel(poisson=0.5)
    with pytest.raises(ValueError, match="material.strength"):
        Steel(yield_stress=230.0, strength=100.0, exponent=0.3)
