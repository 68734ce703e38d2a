"""The coupled elbow's energy account: the punch's work against what the tube and the
filler store and dissipate. Units: SI (J, N, m).

Work in: the punch, on the tube (FEM, trapezoid rule over its sub-steps) and on the
filler through its face (trapezoid over the coupling increments).

Where it goes:

- tube: elastic energy, the die's and the leading plug's penalty springs, plastic work
  ∫∫σy dε̄p, die friction (all from the FEM, :meth:`fem.tube.Tube.energy`), less the
  stiffness predictor's work (a numerical device, reported on its own);
- filler: the change of its contact springs' energy (normal ½ Fn δ, tangential
  ½ |Ft|²/kt) and its kinetic energy;
- filler dissipation (contact damping, ``fix viscous``, sliding): LIGGGHTS 3.8 does not
  tally it for hooke/stiffness, so it is the closure of the filler's own balance, the
  work done on it (the punch face's, the tube wall's) less what it stores. The wall's
  work is taken as LIGGGHTS sees it: −½ (L_k + L_k+1) · Δu_k+1, L_k being the filler's
  nodal forces on the wall of DEM state k and Δu the wall's motion between the states.

So the residual (work in − stored − dissipated) is the sum of two errors that can be
told apart: the FEM's (its trapezoid work against exact state energies, which shrinks
with the increment) and the staggered coupling's mismatch, the FEM's work of the filler
loads (ramped from L_k−1 to L_k over increment k+1) less the DEM's (L_k to L_k+1). A
negative filler dissipation is energy made by the DEM (a timestep, an overlap or a
coupling that pumps energy in)."""
from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np


def contact_energy(overlap: np.ndarray, force_normal: np.ndarray, force_tangential: np.ndarray,
                   kt: np.ndarray | float) -> float:
    """Energy (J) of linear contact springs: ½ |Fn| δ + ½ |Ft|² / kt, forces (k, 3) N,
    overlaps δ (k,) m, tangential stiffness kt N/m (at rest the damping adds nothing)."""
    fn = np.linalg.norm(force_normal, axis=1)
    ft = np.linalg.norm(force_tangential, axis=1)
    return float(0.5 * np.sum(fn * overlap) + 0.5 * np.sum(ft ** 2 / kt))


def kinetic_energy(mass: np.ndarray, velocity: np.ndarray, radius: np.ndarray, spin: np.ndarray) -> float:
    """½ m v² + ½ (2/5 m r²) ω² of solid spheres (J)."""
    inertia = 0.4 * mass * radius ** 2
    return float(0.5 * np.sum(mass * np.sum(velocity ** 2, axis=1)) + 0.5 * np.sum(inertia * np.sum(spin ** 2, axis=1)))


def balance(tube: dict, punch_face_work: float, wall_work: float, filler_change: float, kinetic: float) -> dict:
    """The account (J) from the tube's terms (:meth:`fem.tube.Tube.energy`, already in J),
    the punch face's and the tube wall's work on the filler, the change of the filler's
    spring energy and its kinetic energy. ``relative_residual`` is over the punch's work."""
    punch = tube["punch_work"] + punch_face_work
    dissipation = punch_face_work + wall_work - filler_change - kinetic
    stored = tube["elastic"] + tube["penalty"] + filler_change + kinetic
    dissipated = tube["plastic"] + tube["die_friction"] + dissipation
    residual = punch + tube["predictor_work"] - stored - dissipated
    return {"punch_work_J": punch, "tube_punch_work_J": tube["punch_work"], "punch_face_work_J": punch_face_work,
            "predictor_work_J": tube["predictor_work"], "tube_elastic_J": tube["elastic"],
            "penalty_J": tube["penalty"], "plastic_J": tube["plastic"], "die_friction_J": tube["die_friction"],
            "filler_elastic_change_J": filler_change, "filler_kinetic_J": kinetic,
            "filler_dissipation_J": dissipation, "fem_residual_J": tube["residual"],
            "coupling_mismatch_J": tube["load_work"] + wall_work, "residual_J": residual,
            "relative_residual": residual / punch if punch > 0 else float("nan")}


@dataclass
class Account:
    """The filler's side of the account over a coupled run (J, N, m, whole tube): the
    punch face's work (trapezoid on its force over the increments) and the tube wall's,
    from the state bending starts from (``filler_initial``, ``tube_initial``)."""
    filler_initial: float                # J, the filler's spring energy then
    punch_face_force: float              # N, the punch face's push of the last DEM state
    tube_initial: dict                   # J, the tube's terms then
    punch_face_work: float = 0.0
    wall_work: float = 0.0

    def step(self, start: float, stroke: float, push: float, wall_work: float):
        """An increment from stroke ``start`` to ``stroke`` (m) that ends with the punch
        face pushing ``push`` (N), the wall having done ``wall_work`` (J) on the filler's
        nodal forces."""
        self.punch_face_work += 0.5 * (self.punch_face_force + push) * (stroke - start)
        self.punch_face_force = push
        self.wall_work -= wall_work

    def balance(self, tube: dict, springs: float, kinetic: float) -> dict:
        """:func:`balance` since bending began, from the tube's terms now (J), the filler's
        spring and kinetic energy now (J)."""
        change = {k: v - self.tube_initial[k] for k, v in tube.items()}
        return balance(change, self.punch_face_work, self.wall_work, springs - self.filler_initial, kinetic)

    def values(self) -> dict:
        return asdict(self)
