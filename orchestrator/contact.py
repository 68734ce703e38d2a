"""The filler's contact model, derived once from the case: the one place that turns the
case into kn, kt, damping, friction and the time step. LIGGGHTS' properties
(:func:`adapters.dem.contact_properties`), the accelerator and the energy account all
read this object. Units: SI (N/m, kg, s, 1/s).

Linear spring–dashpot contacts (LIGGGHTS ``hooke/stiffness``). Damping: the normal
dashpot is ``damping`` × critical for the pair (reduced mass m/2) and for a ball on a
wall (mass m); ``viscous`` is a global drag F = −c m v (LIGGGHTS ``fix viscous``).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from adapters.constants import SYMMETRY_STIFFNESS


def hertz_stiffness(young: float, poisson: float, diameter: float, mass: float, velocity: float) -> tuple[float, float]:
    """(kn, kt) N/m of equal balls from E (Pa) and ν: Hertz linearised at the impact
    velocity ``velocity`` (m/s), kn = 16/15 √R* E* (15 m* V² / (16 √R* E*))^(1/5), and
    kt = kn·2(1−ν)/(2−ν)."""
    r_eff, m_eff = diameter / 4, mass / 2
    e_eff = young / (2 * (1 - poisson ** 2))
    kn = 16 / 15 * math.sqrt(r_eff) * e_eff * (
        15 * m_eff * velocity ** 2 / (16 * math.sqrt(r_eff) * e_eff)) ** 0.2
    return kn, kn * 2 * (1 - poisson) / (2 - poisson)


COORDINATION = 5.0   # contacts per ball of the filler: 2 x 4,866 pairs over 1,945 balls in elbow-small's pressed bed
SOLID_FRACTION = 0.6  # the bed's, where the case gives a ball count instead of a fill fraction


def operating_force(pressure: float, diameter: float, solid_fraction: float,
                    coordination: float = COORDINATION) -> float:
    """The mean contact force (N) of a bed of equal balls under the mean pressure
    ``pressure`` (Pa): p = φ Z ⟨f⟩ / (π d²) (the stress of a contact network, σ = Σ f ⊗ l
    / V, with l = d and N Z / 2 contacts in N π d³ / (6 φ))."""
    return math.pi * diameter ** 2 * pressure / (solid_fraction * coordination)


def hertz_at_force(young: float, poisson: float, diameter: float, force: float) -> tuple[float, float]:
    """(kn, kt) N/m of equal balls from E (Pa) and ν: the Hertz tangent at the contact
    force ``force`` (N), kn = dF/dδ = (6 E*² R* F)^(1/3), E* = E / (2 (1 − ν²)), R* = d/4,
    and Mindlin's kt = kn·2(1−ν)/(2−ν)."""
    e_eff, r_eff = young / (2 * (1 - poisson ** 2)), diameter / 4
    kn = (6 * e_eff ** 2 * r_eff * force) ** (1 / 3)
    return kn, kn * 2 * (1 - poisson) / (2 - poisson)


def critical_timestep(mass: float, kn: float, kt: float) -> float:
    """sqrt(m / k) (s), k = max(kn, 2.5 kt): Verlet's limit for the stiffest mode of a chain
    of balls, the rotational mode of a sheared ball (2.5 kt) included. The margin holds for
    frictionless packings too, where it covers the dashpots: a ball's Z contacts damp it at
    about Z γ, and the explicit damping needs Z γ dt ≲ 2 (with ζ = 0.7 and dt = 0.2
    sqrt(m / kn) a 2k packing's ratio grew again after 3,000 steps; with this step it fell
    steadily to 3e-7)."""
    return math.sqrt(mass / max(kn, 2.5 * kt))


@dataclass(frozen=True)
class ContactModel:
    """Ball–ball and ball–wall contacts of one filler (walls take the balls' stiffness)."""
    kn: float                 # N/m
    kt: float                 # N/m (kn where the case gives none)
    friction: float           # ball–ball Coulomb coefficient
    wall_friction: float      # ball–wall Coulomb coefficient
    mass: float               # kg, one ball
    damping: float = 0.0      # normal dashpot, fraction of critical
    viscous: float = 0.0      # 1/s, global drag rate c
    timestep: float = 0.0     # s, the DEM time step
    stiffness: str = "given"  # where kn and kt come from, in words

    @classmethod
    def from_sections(cls, p, dem) -> "ContactModel":
        """The model of a case's ``particles`` and ``dem`` sections (:mod:`orchestrator.case`)."""
        if p.kn is not None:
            kn, kt = p.kn, p.kt if p.kt is not None else p.kn
            origin = "given (particles.kn, kt)"
        elif p.operating_pressure is not None:
            phi = p.fill_fraction if p.fill_fraction is not None else SOLID_FRACTION
            force = operating_force(p.operating_pressure, p.diameter, phi)
            kn, kt = hertz_at_force(p.youngs_modulus, p.poisson_ratio, p.diameter, force)
            origin = (f"Hertz tangent at the mean contact force {force:.3g} N of a bed at particles.operating_pressure "
                      f"{p.operating_pressure / 1e6:g} MPa (solid fraction {phi:g}, {COORDINATION:g} contacts per "
                      f"ball), E {p.youngs_modulus / 1e9:g} GPa, nu {p.poisson_ratio:g}; kt Mindlin's")
        else:
            kn, kt = hertz_stiffness(p.youngs_modulus, p.poisson_ratio, p.diameter, p.mass, p.characteristic_velocity)
            origin = f"Hertz linearised at the impact velocity {p.characteristic_velocity:g} m/s"
        step = dem.timestep if dem.timestep is not None else \
            dem.timestep_fraction * critical_timestep(p.mass, kn, kt)
        viscous = dem.viscous_damping
        viscous = viscous if isinstance(viscous, float) else viscous.si(step)   # counted per DEM step
        return cls(kn, kt, p.friction, p.wall_friction, p.mass, dem.damping, viscous, step, origin)

    @property
    def frictional(self) -> bool:
        """Friction anywhere: tangential springs and rotations are then modelled."""
        return self.friction > 0 or self.wall_friction > 0

    @property
    def critical_timestep(self) -> float:
        return critical_timestep(self.mass, self.kn, self.kt)

    @property
    def gamma(self) -> float:
        """Normal damping between balls (1/s, LIGGGHTS' gamman): 2 ζ √(kn / (m/2))."""
        return 2 * self.damping * math.sqrt(2 * self.kn / self.mass)

    @property
    def gamma_wall(self) -> float:
        """Normal damping of a ball on a wall (1/s): 2 ζ √(kn / m)."""
        return 2 * self.damping * math.sqrt(self.kn / self.mass)

    @property
    def drag(self) -> float:
        """``fix viscous``' coefficient c·m (kg/s); 0 without it."""
        return self.viscous * self.mass

    def walls(self, mesh: np.ndarray, symmetry: int | None) -> tuple[np.ndarray, np.ndarray]:
        """Stiffness factor and friction of wall contacts on meshes ``mesh`` (k,), where
        mesh ``symmetry`` (None: none) is a half model's symmetry plane: the ball's mirror
        image, SYMMETRY_STIFFNESS × kn and kt, frictionless."""
        on = mesh == (-1 if symmetry is None else symmetry)
        return np.where(on, SYMMETRY_STIFFNESS, 1.0), np.where(on, 0.0, self.wall_friction)
