"""Elastic-plastic stainless steel at quadrature points: stress update and its tangent.

Units: mm, N, MPa. Models, chosen by the scene (see :func:`choose_model`):

- ``linear_elastic``: small strain, Hooke (the validation benchmarks of linear theory);
- ``elastic``: hyperelastic, Kirchhoff stress τ = ½K(J² − 1) I + μ dev b̄ (the elastic
  part of Simo's model; no yield stress in the scene);
- ``small_strain_j2``: linear kinematics, J2 with radial return;
- ``finite_strain_j2``: Simo's multiplicative J2 in b̄e (Simo & Hughes 1998, box 9.1),
  the state being C̄p⁻¹ = F̄⁻¹ b̄e F̄⁻ᵀ in the reference frame, so it survives the large
  rotations of push-bending.

Isotropic hardening is Swift's σy(ε̄p) = K (ε0 + ε̄p)^n with ε0 = (σ0/K)^(1/n), so that
σy(0) = σ0; n = 0 is perfectly plastic. The return map solves its scalar equation by
Newton to round-off.

Everything is vectorised over points: F (k, 3, 3) → first Piola–Kirchhoff P (k, 3, 3).
The consistent tangent dP/dF is the exact derivative of that update, in closed form at
the points that stay elastic and at those where the return map is active; the complex
step of the update (Im P(F + ih E_ij)/h, no cancellation) is the independent route the
tests check both closed forms against.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

STEP = 1e-30            # complex-step size (any tiny value: no subtraction, no round-off)
RETURN_TOLERANCE = 1e-13  # relative, on the yield function
RETURN_ITERATIONS = 30


@dataclass(frozen=True)
class Steel:
    """Elastic constants and Swift hardening. ``yield_stress`` None: elastic only."""
    young: float = 200e3                # MPa
    poisson: float = 0.3
    yield_stress: float | None = None   # σ0, MPa
    strength: float = 0.0               # Swift K, MPa (0 with n = 0: perfectly plastic)
    exponent: float = 0.0               # Swift n

    def __post_init__(self):
        checks = [("young", self.young > 0, "> 0"), ("poisson", -1 < self.poisson < 0.5, "in (-1, 0.5)"),
                  ("yield_stress", self.yield_stress is None or self.yield_stress > 0, "> 0 or absent"),
                  ("exponent", 0 <= self.exponent < 1, "in [0, 1)"),
                  ("strength", self.exponent == 0 or self.yield_stress is None or self.strength > self.yield_stress,
                   "> yield_stress when exponent > 0")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"material.{name} = {getattr(self, name)!r}: must be {allowed}")

    @property
    def shear(self) -> float:
        return self.young / (2 * (1 + self.poisson))

    @property
    def bulk(self) -> float:
        return self.young / (3 * (1 - 2 * self.poisson))

    def flow_stress(self, eps_p):
        """σy(ε̄p) (MPa); works on real or complex arrays."""
        if self.exponent == 0:
            return self.yield_stress + 0 * eps_p
        e0 = (self.yield_stress / self.strength) ** (1 / self.exponent)
        return self.strength * (e0 + eps_p) ** self.exponent

    def flow_work(self, eps_p):
        """∫₀^ε̄p σy dε̄p (MPa = N·mm/mm³): the plastic work per unit reference volume, exact."""
        if self.yield_stress is None:
            return 0 * eps_p
        if self.exponent == 0:
            return self.yield_stress * eps_p
        n = self.exponent
        e0 = (self.yield_stress / self.strength) ** (1 / n)
        return self.strength / (n + 1) * ((e0 + eps_p) ** (n + 1) - e0 ** (n + 1))

    def hardening(self, eps_p):
        """dσy/dε̄p (MPa)."""
        if self.exponent == 0:
            return 0 * eps_p
        e0 = (self.yield_stress / self.strength) ** (1 / self.exponent)
        return self.strength * self.exponent * (e0 + eps_p) ** (self.exponent - 1)


MODELS = ("linear_elastic", "elastic", "small_strain_j2", "finite_strain_j2")
FINITE = ("elastic", "finite_strain_j2")      # state: C̄p⁻¹, the identity when virgin


def choose_model(steel: Steel, large_rotations: bool) -> str:
    """Only what the scene needs: no plasticity without a yield stress; finite strain
    where rotations are large (push-bending), small strain otherwise."""
    if steel.yield_stress is None:
        return "elastic" if large_rotations else "linear_elastic"
    return "finite_strain_j2" if large_rotations else "small_strain_j2"


@dataclass
class State:
    """Internal variables per point: ``plastic`` (k, 3, 3) is C̄p⁻¹ (finite strain) or the
    plastic strain εp (small strain); ``eps_p`` (k,) the equivalent plastic strain."""
    plastic: np.ndarray
    eps_p: np.ndarray

    @classmethod
    def initial(cls, k: int, model: str) -> "State":
        plastic = np.tile(np.eye(3), (k, 1, 1)) if model in FINITE else np.zeros((k, 3, 3))
        return cls(plastic, np.zeros(k))

    def copy(self) -> "State":
        return State(self.plastic.copy(), self.eps_p.copy())


def _dev(a):
    return a - np.trace(a, axis1=1, axis2=2)[:, None, None] / 3 * np.eye(3)


def _det_inv(F):
    """det F (k,) and F⁻¹ (k, 3, 3) of 3×3 matrices by cofactors (real or complex; the
    rows' cross products are the columns of the adjugate)."""
    adjugate_t = np.cross(F[:, [1, 2, 0]], F[:, [2, 0, 1]])
    J = np.einsum("kj,kj->k", F[:, 0], adjugate_t[:, 0])
    return J, np.swapaxes(adjugate_t, 1, 2) / J[:, None, None]


def _norm(a):
    """Frobenius norm, complex-analytic (no conjugate)."""
    return np.sqrt(np.einsum("kij,kij->k", a, a))


def _radial_return(steel: Steel, s_trial, eps_p, two_mu):
    """Δγ ≥ 0 with |s_tr| − two_mu Δγ − √(2/3) σy(ε̄p + √(2/3) Δγ) = 0 where the trial
    state is plastic; returns (Δγ, plastic mask)."""
    c = np.sqrt(2 / 3)
    size = _norm(s_trial)
    f_trial = size - c * steel.flow_stress(eps_p)
    plastic = f_trial.real > RETURN_TOLERANCE * c * steel.yield_stress
    dg = np.zeros_like(size)
    if not plastic.any():
        return dg, plastic
    s, e, m = size[plastic], eps_p[plastic], two_mu[plastic] if np.ndim(two_mu) else two_mu
    g = np.zeros_like(s)
    for _ in range(RETURN_ITERATIONS):
        f = s - m * g - c * steel.flow_stress(e + c * g)
        g = g + f / (m + 2 / 3 * steel.hardening(e + c * g))
        if np.all(np.abs(f.real) <= RETURN_TOLERANCE * c * steel.yield_stress):
            break
    dg[plastic] = g
    return dg, plastic


def update(steel: Steel, model: str, F: np.ndarray, state: State,
           volumetric: bool = True) -> tuple[np.ndarray, State]:
    """First Piola–Kirchhoff stress P (k, 3, 3) at deformation gradients F from the
    committed ``state``, and the trial state to commit if the increment is accepted.
    ``volumetric`` False: without the pressure part (K/2 (J² − 1) F⁻ᵀ, or K tr ε I), which
    selective integration takes at other points (:class:`fem.solid.Solid`)."""
    K_vol = steel.bulk if volumetric else 0.0
    K, mu = steel.bulk, steel.shear
    eye = np.eye(3)
    if model in ("small_strain_j2", "linear_elastic"):
        eps = 0.5 * (F + np.swapaxes(F, 1, 2)) - eye
        tr = np.trace(eps, axis1=1, axis2=2)
        s_trial = 2 * mu * (_dev(eps) - state.plastic)
        plastic_strain, eps_p = state.plastic, state.eps_p
        if model == "small_strain_j2":
            dg, _ = _radial_return(steel, s_trial, state.eps_p, 2 * mu)
            n = s_trial / np.where(_norm(s_trial) == 0, 1.0, _norm(s_trial))[:, None, None]
            plastic_strain = state.plastic + dg[:, None, None] * n
            eps_p = state.eps_p + np.sqrt(2 / 3) * dg
            s_trial = s_trial - 2 * mu * dg[:, None, None] * n
        sigma = K_vol * tr[:, None, None] * eye + s_trial
        return sigma, State(plastic_strain, eps_p)
    J, Finv = _det_inv(F)
    Fbar = F * (J ** (-1 / 3))[:, None, None]
    be = Fbar @ state.plastic @ np.swapaxes(Fbar, 1, 2)
    Ie = np.trace(be, axis1=1, axis2=2) / 3
    s = mu * _dev(be)
    eps_p = state.eps_p
    if model == "finite_strain_j2":
        mu_bar = mu * Ie
        dg, _ = _radial_return(steel, s, state.eps_p, 2 * mu_bar)
        size = _norm(s)
        n = s / np.where(size == 0, 1.0, size)[:, None, None]
        s = s - 2 * mu_bar[:, None, None] * dg[:, None, None] * n
        eps_p = state.eps_p + np.sqrt(2 / 3) * dg
        be = s / mu + Ie[:, None, None] * eye
    tau = (0.5 * K_vol * (J ** 2 - 1))[:, None, None] * eye + s
    P = tau @ np.swapaxes(Finv, 1, 2)
    plastic = Finv @ be @ np.swapaxes(Finv, 1, 2) * (J ** (2 / 3))[:, None, None] \
        if model == "finite_strain_j2" else state.plastic
    return P, State(plastic, eps_p)


def stored_energy(steel: Steel, model: str, F: np.ndarray, state: State, volumetric: bool = True) -> np.ndarray:
    """Elastic energy per unit reference volume (k,) (MPa = N·mm/mm³) at deformation
    gradients F (k, 3, 3) with the committed ``state``: the potential whose derivative is
    :func:`update`'s elastic stress, ½K tr(ε)² + μ|dev ε − εp|² (small strain) or
    ¼K(J² − 1) − ½K ln J + ½μ(tr b̄e − 3 (det b̄e)^⅓) (finite strain; the return map
    keeps tr b̄e, so det b̄e drifts from 1 and the energy is taken from the stress-free
    state of the present C̄p⁻¹, where b̄e = (det b̄e)^⅓ I). ``volumetric`` False: without
    the K terms (see :func:`update`)."""
    K, mu = steel.bulk if volumetric else 0.0, steel.shear
    if model in ("small_strain_j2", "linear_elastic"):
        eps = 0.5 * (F + np.swapaxes(F, 1, 2)) - np.eye(3)
        e = _dev(eps) - state.plastic
        return 0.5 * K * np.trace(eps, axis1=1, axis2=2) ** 2 + mu * np.einsum("kij,kij->k", e, e)
    J = np.linalg.det(F)
    Fbar = F * (J ** (-1 / 3))[:, None, None]
    be = Fbar @ state.plastic @ np.swapaxes(Fbar, 1, 2)
    free = 3 * np.cbrt(np.linalg.det(state.plastic))      # tr b̄e where τ = 0 (det b̄e = det C̄p⁻¹)
    return 0.25 * K * (J ** 2 - 1) - 0.5 * K * np.log(J) + 0.5 * mu * (np.trace(be, axis1=1, axis2=2) - free)


def _finite_trial(F: np.ndarray, state: State):
    """J (k,), F⁻ᵀ, J^(−2/3) (k, 1, 1), M = F C̄p⁻¹ and the trial b̄ = J^(−2/3) M Fᵀ of the
    finite-strain models, as the tangents use them."""
    J, Finv = _det_inv(F)
    c = (J ** (-2 / 3))[:, None, None]
    M = F @ state.plastic
    return J, np.swapaxes(Finv, 1, 2), c, M, c * M @ np.swapaxes(F, 1, 2)


def elastic_tangent(steel: Steel, model: str, F: np.ndarray, state: State, volumetric: bool = True,
                    shear: np.ndarray | None = None) -> np.ndarray:
    """A = dP/dF (k, 3, 3, 3, 3) of :func:`update` where no point yields: Hooke's
    K δij δkl + 2μ (sym − ⅓ δij δkl) (small strain), or with b̄ = J^(−2/3) F C̄p⁻¹ Fᵀ,
    τ = ½K(J² − 1) I + μ dev b̄ and P = τ F⁻ᵀ (finite strain):
    ∂P_ij/∂F_kl = ∂τ_ia/∂F_kl (F⁻ᵀ)_aj − τ_ia (F⁻ᵀ)_al (F⁻ᵀ)_kj, where
    ∂b̄_ia/∂F_kl = −⅔ (F⁻ᵀ)_kl b̄_ia + J^(−2/3) (δik M_al + δak M_il), M = F C̄p⁻¹:
    outer products of 3 × 3 matrices per point. ``shear`` (k,) MPa: μ per point in place
    of steel.shear (the deviatoric part is linear in μ; :func:`plastic_tangent`)."""
    K, eye = (steel.bulk if volumetric else 0.0), np.eye(3)
    if model not in FINITE:
        sym = 0.5 * (np.einsum("ik,jl->ijkl", eye, eye) + np.einsum("il,jk->ijkl", eye, eye))
        vol = np.einsum("ij,kl->ijkl", eye, eye)
        mu = steel.shear if shear is None else shear[:, None, None, None, None]
        return np.broadcast_to(K * vol + 2 * mu * (sym - vol / 3), F.shape + (3, 3)).copy()
    mu = steel.shear if shear is None else shear[:, None, None]
    J, H, c, M, b = _finite_trial(F, state)
    tau = (0.5 * K * (J ** 2 - 1))[:, None, None] * eye + mu * _dev(b)
    dtr = -2 / 3 * np.trace(b, axis1=1, axis2=2)[:, None, None] * H + 2 * c * M     # ∂ tr b̄ / ∂F
    outer = lambda x, y, pattern: np.einsum(pattern, x, y)  # noqa: E731
    return (outer(H, (K * J ** 2)[:, None, None] * H - mu / 3 * dtr, "kij,kml->kijml")
            + outer(-2 / 3 * mu * b @ H, H, "kij,kml->kijml")
            + outer(mu * c * M - tau @ H, H, "kil,kmj->kijml")
            + np.einsum("im,klj->kijml", eye, mu * c * np.swapaxes(M, 1, 2) @ H))


def plastic_tangent(steel: Steel, model: str, F: np.ndarray, state: State, volumetric: bool = True) -> np.ndarray:
    """A = dP/dF (k, 3, 3, 3, 3) of :func:`update` where every point's return map is
    active. The update scales the trial deviator, s = β s_tr with β = 1 − 2μ̄Δγ/q,
    q = |s_tr|, so A is the elastic tangent with the shear modulus βμ
    (:func:`elastic_tangent`) plus (s_tr F⁻ᵀ) ⊗ ∂β/∂F. From the return equation
    q − 2μ̄Δγ − √⅔ σy(ε̄p + √⅔ Δγ) = 0, with D = 2μ̄ + ⅔ σy':
    ∂β = −2 [(Δγ/q)(1 − 2μ̄/D) ∂μ̄ + μ̄ (1/(qD) − Δγ/q²) ∂q]; finite strain
    μ̄ = μ tr b̄/3, ∂q/∂F = −⅔ q F⁻ᵀ + 2μ J^(−2/3) n F C̄p⁻¹ (n = s_tr/q); small strain
    μ̄ = μ, ∂q/∂F = 2μ n, F⁻ᵀ the identity."""
    mu = steel.shear
    if model in FINITE:
        _, H, c, M, b = _finite_trial(F, state)
        s_trial, tr = mu * _dev(b), np.trace(b, axis1=1, axis2=2)
        mu_bar = mu * tr / 3
        dmu = mu / 3 * (-2 / 3 * tr[:, None, None] * H + 2 * c * M)
    else:
        H = np.eye(3)
        s_trial = 2 * mu * (_dev(0.5 * (F + np.swapaxes(F, 1, 2))) - state.plastic)
        mu_bar, dmu = np.full(len(F), mu), 0.0
    q = _norm(s_trial)
    n = s_trial / q[:, None, None]
    dg, _ = _radial_return(steel, s_trial, state.eps_p, 2 * mu_bar)
    D = 2 * mu_bar + 2 / 3 * steel.hardening(state.eps_p + np.sqrt(2 / 3) * dg)
    dq = -2 / 3 * q[:, None, None] * H + 2 * mu * c * n @ M if model in FINITE else 2 * mu * n
    beta = 1 - 2 * mu_bar * dg / q
    col = lambda x: x[:, None, None]  # noqa: E731
    dbeta = -2 * (col(dg / q * (1 - 2 * mu_bar / D)) * dmu + col(mu_bar * (1 / (q * D) - dg / q ** 2)) * dq)
    return (elastic_tangent(steel, model, F, state, volumetric, shear=beta * mu)
            + np.einsum("kij,kml->kijml", s_trial @ H, dbeta))


def complex_step_tangent(steel: Steel, model: str, F: np.ndarray, state: State, volumetric: bool = True) -> np.ndarray:
    """A = dP/dF (k, 3, 3, 3, 3) of :func:`update` by the complex step, Im P(F + ih E_kl)/h:
    the reference the closed forms are tested against."""
    A = np.empty(F.shape + (3, 3))
    for k in range(3):
        for l in range(3):
            Fc = F.astype(complex)
            Fc[:, k, l] += 1j * STEP
            A[:, :, :, k, l] = update(steel, model, Fc, state, volumetric)[0].imag / STEP
    return A


def tangent(steel: Steel, model: str, F: np.ndarray, state: State,
            volumetric: bool = True) -> tuple[np.ndarray, np.ndarray, State]:
    """(P, A = dP/dF (k, 3, 3, 3, 3) with A[:, i, j, k, l] = ∂P_ij/∂F_kl, trial state);
    ``volumetric`` as in :func:`update`. Closed form where the point stays elastic
    (:func:`elastic_tangent`), that of the return map where it yields (:func:`plastic_tangent`)."""
    P, trial = update(steel, model, F, state, volumetric)
    yields = trial.eps_p != state.eps_p
    A = np.empty(F.shape + (3, 3))
    for part, of in ((~yields, elastic_tangent), (yields, plastic_tangent)):
        if part.any():
            A[part] = of(steel, model, F[part], State(state.plastic[part], state.eps_p[part]), volumetric)
    return P, A, trial
