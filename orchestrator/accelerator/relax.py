"""The equilibrium accelerator: LIGGGHTS dynamics until the contact network stops
changing, then the static equilibrium of that network, pushed back and verified.

One relaxation (:meth:`Accelerator.relax`) alternates

1. *dynamics*: LIGGGHTS steps, the contact set compared every ``window / CHECKS`` steps;
2. once no contact was created or broken over ``window`` steps (the paper's trigger;
   ``trigger_fraction`` > 0 tolerates that share of the contacts changing per check),
   *solves*: velocities zeroed, contacts pulled (``run 0``), the incremental potential
   minimised (:mod:`orchestrator.accelerator.equilibrium`, eq. 3.2 or 3.1; with ``geometric`` the
   exact pair geometry first, then the paper's linearised network), positions pushed
   back, and LIGGGHTS' own recomputed forces (another ``run 0``) give the unbalanced
   ratio. A push LIGGGHTS finds no better is undone. Solves repeat until the ratio is
   below the tolerance, the contact set changes or a push is undone (back to 1.), or a
   solve gains less than a factor 2.

Unbalanced ratio: YADE's ``unbalancedForce``, the mean over particles of |net force|
over the mean |contact force| (pair and wall contacts) (:func:`adapters.dem.unbalanced_ratio`),
always taken at rest (:func:`static_ratio`), so damping forces never enter it.

Tangential history. LIGGGHTS keeps each contact's tangential spring as a history
vector, updated only by time steps. eq. 3.2 moves the centres directly: the history,
and so every tangential force, stays as it was; eq. 3.2 treats those forces as part of
the fixed load, so this is consistent. eq. 3.1 changes the tangential springs: the
move is written as one LIGGGHTS step with velocities Δu/Δt and spins Δθ/Δt (minus the
half-kick of the present forces), contact damping switched off for that step, so that
LIGGGHTS updates every history by exactly the relative tangential displacement and
applies its own Coulomb limit. ``write_history = False`` skips this (centres moved
directly, history frozen) to measure its effect.
Units: SI.
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np

from adapters.constants import SYMMETRY_WALL
from adapters.dem import Dem, PairContacts, WallContacts, unbalanced_ratio
from orchestrator.accelerator.equilibrium import EquilibriumError, LinearSolver, Settings, Solution, solve
from orchestrator.accelerator.network import Network, network_from_contacts
from orchestrator.case import AcceleratorSettings
from orchestrator.contact import ContactModel

CHECKS = 4            # contact-set comparisons per trigger window
INERTIA = 0.4         # solid sphere: I = 0.4 m R²
NAN = float("nan")
NEAR_SKIN = 0.1       # open pairs closer than this·R join the network, so the solve can close them
GEOMETRIC_NEWTON = 6  # Newton steps allowed with the exact geometry before the linear network is tried
MAX_STEP = 0.1        # a ball the solve would move more than this·R in a Newton step is held
# Every stage row has these fields (a dynamics check leaves the solver's at their defaults).
STAGE_FIELDS = {"kind": "", "status": "", "message": "", "steps": 0, "contacts": 0,
                "ratio_before": NAN, "ratio_after": NAN, "ratio_pushed": NAN, "network_changed": False,
                "contacts_created": 0, "contacts_broken": 0, "newton_iterations": 0,
                "active_set_changes": 0, "factorisations": 0, "cg_iterations": 0, "pinned": 0,
                "held_dofs": 0, "unstable": 0, "slipping": 0, "geometric": False, "reverted": False,
                "open_contacts": 0, "solve_time_s": 0.0, "factor_time_s": 0.0, "pull_time_s": 0.0,
                "verify_time_s": 0.0, "factor_memory_mb": 0,
                "model_ratio": NAN, "max_move_m": 0.0, "wall_time_s": 0.0, "elapsed_s": 0.0}


@dataclass
class Pulled:
    """The state a solve starts from: particles at rest, LIGGGHTS' forces for it."""
    x: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    network: Network
    keys: frozenset
    ratio: float


def contact_keys(pairs: PairContacts, walls: WallContacts) -> frozenset:
    """The contact set: (i, j), i < j, per pair (LIGGGHTS lists either order), and
    (particle, −1 − mesh) per particle–wall contact."""
    return frozenset(_pair_keys(pairs)) | frozenset(zip(walls.particle.tolist(), (-1 - walls.mesh).tolist()))


def _pair_keys(pairs: PairContacts) -> list[tuple[int, int]]:
    """(i, j) with i < j per pair contact (LIGGGHTS lists either order)."""
    return list(zip(np.minimum(pairs.i, pairs.j).tolist(), np.maximum(pairs.i, pairs.j).tolist()))


def _facet_keys(walls: WallContacts) -> list[tuple[int, int, int]]:
    """(particle, mesh, triangle) per wall contact."""
    return list(zip(walls.particle.tolist(), walls.mesh.tolist(), walls.triangle.tolist()))


def _absent(keys: list, present: list) -> np.ndarray:
    """Boolean mask of the ``keys`` not among ``present``."""
    known = set(present)
    return np.array([k not in known for k in keys], dtype=bool)


def static_ratio(dem: Dem) -> tuple[float, frozenset, PairContacts, WallContacts]:
    """Unbalanced ratio at rest (see :meth:`Accelerator.measure`), contact set and lists."""
    v, w = dem.velocities(), dem.angular_velocities()
    dem.set_velocities(np.zeros_like(v))
    dem.set_angular_velocities(np.zeros_like(w))
    pairs, walls = dem.contacts()
    ratio = unbalanced_ratio(dem.net_forces(), [pairs.force, walls.force])
    dem.set_velocities(v)
    dem.set_angular_velocities(w)
    return ratio, contact_keys(pairs, walls), pairs, walls


class Accelerator:
    """Relaxation of a LIGGGHTS packing with the contact model ``contact``, accelerated by
    static solves as the case's ``settings`` (its [accelerator] section) say.
    ``modes(x, rotations)`` returns the container's rigid modes (k, dofs), or None."""

    def __init__(self, dem: Dem, contact: ContactModel, settings: AcceleratorSettings, say=print, modes=None):
        self.dem, self.contact, self.settings, self.modes = dem, contact, settings, modes
        self.timestep, self.say = contact.timestep, say
        self.stages: list[dict] = []     # one row per dynamics check or solve
        self.observer = None             # observer(row, pairs, walls) after every stage
        self.last = None                 # contact lists of the last measure()
        self.linear = LinearSolver(settings.linear_solver, Settings.cg_tolerance)   # its factorisation carries over
        self.t0 = time.perf_counter()

    # --- one solve -----------------------------------------------------------------

    def pull(self) -> Pulled:
        dem, mat = self.dem, self.contact
        n = dem.lmp.natoms
        dem.set_velocities(np.zeros((n, 3)))
        dem.set_angular_velocities(np.zeros((n, 3)))
        pairs, walls = dem.contacts()
        x, force, torque, radius = dem.positions(), dem.net_forces(), dem.torques(), dem.radii()
        near_pairs, near_walls = self.near_contacts(radius, pairs, walls)
        symmetry = dem.wall_index(SYMMETRY_WALL) if SYMMETRY_WALL in dem.walls else None
        stiffness, wall_friction = mat.walls(np.r_[walls.mesh, near_walls[3]], symmetry)
        net = network_from_contacts(
            radius, x, np.r_[np.c_[pairs.i, pairs.j], near_pairs[0]] - 1, np.r_[pairs.overlap, near_pairs[1]],
            np.r_[walls.particle, near_walls[0]] - 1, np.r_[walls.point, near_walls[1]],
            np.r_[walls.overlap, near_walls[2]], mat.kn, mat.kt, mat.friction, wall_friction,
            np.r_[pairs.force_tangential, np.zeros((len(near_pairs[1]), 3))],
            np.r_[walls.force_tangential, np.zeros((len(near_walls[2]), 3))], stiffness)
        return Pulled(x, force, torque, net, contact_keys(pairs, walls),
                      unbalanced_ratio(force, [pairs.force, walls.force]))

    def near_contacts(self, radius: np.ndarray, pairs: PairContacts, walls: WallContacts):
        """Open contacts closer than NEAR_SKIN·R, so that the solve can close them.

        LIGGGHTS lists touching contacts only; its lists with every radius grown by
        NEAR_SKIN·R (then put back) give the near ones, facet edges and vertices
        included. Returns ((ids (k, 2), overlap (k,)), (particle ids, wall point (k, 3),
        overlap, mesh index)), overlaps at the true radii (negative: open)."""
        dem = self.dem
        dem.set_radii(radius * (1 + NEAR_SKIN))
        try:
            grown_pairs, grown_walls = dem.contacts()
        finally:
            dem.set_radii(radius)
        new = _absent(_pair_keys(grown_pairs), _pair_keys(pairs))
        i, j = grown_pairs.i[new], grown_pairs.j[new]
        pair_gap = grown_pairs.overlap[new] - NEAR_SKIN * (radius[i - 1] + radius[j - 1])
        new = _absent(_facet_keys(grown_walls), _facet_keys(walls))
        p = grown_walls.particle[new]
        wall_gap = grown_walls.overlap[new] - NEAR_SKIN * radius[p - 1]
        return (np.c_[i, j], pair_gap), (p, grown_walls.point[new].reshape(-1, 3), wall_gap, grown_walls.mesh[new])

    def push(self, state: Pulled, sol: Solution):
        """Move the particles by the solution (see the module docstring on history)."""
        dem, dt = self.dem, self.timestep
        if self.settings.mode == "eq3.2" or not self.settings.write_history:
            dem.set_positions(state.x + sol.du)
            return
        mass = dem.masses()[:, None]
        inertia = INERTIA * mass * state.network.radius[:, None] ** 2
        c = self.contact
        dem.set_damping(0.0, 0.0, 0.0)
        dem.set_velocities(sol.du / dt - 0.5 * dt * state.force / mass)
        dem.set_angular_velocities(sol.dtheta / dt - 0.5 * dt * state.torque / inertia)
        dem.run(1)
        dem.set_damping(c.gamma, c.gamma_wall, c.drag)
        n = dem.lmp.natoms
        dem.set_velocities(np.zeros((n, 3)))
        dem.set_angular_velocities(np.zeros((n, 3)))

    def measure(self) -> tuple[float, frozenset]:
        """Unbalanced ratio of the present positions at rest, and the contact set.

        Velocities are set to zero for LIGGGHTS' ``run 0`` and put back after it, so the
        ratio has no damping forces in it and the dynamics go on undisturbed."""
        ratio, keys, *self.last = static_ratio(self.dem)
        return ratio, keys

    def solve_once(self) -> tuple[dict, frozenset]:
        """Pull, solve, push, verify: one stage row and the contact set after it.

        A push that LIGGGHTS finds no better than the state before is undone. With the
        exact geometry first, the paper's linearised network is then tried on the same
        pulled state."""
        t = time.perf_counter()
        state = self.pull()
        row = {"kind": "solve", "ratio_before": state.ratio, "contacts": len(state.keys),
               "pull_time_s": time.perf_counter() - t}
        for geometric in ((True, False) if self.settings.geometric else (False,)):
            row, keys = self._attempt(state, geometric, row)
            if not row["reverted"]:
                break
        return self._stage(row, t), keys

    def _attempt(self, state: Pulled, geometric: bool, row: dict) -> tuple[dict, frozenset]:
        s = self.settings
        row = {**row, "geometric": geometric, "reverted": False}
        try:
            sol = solve(state.network, state.force, state.torque,
                        Settings(rotations=s.mode == "eq3.1", linear_solver=s.linear_solver,
                                 geometric=geometric, max_step=MAX_STEP,
                                 max_newton=GEOMETRIC_NEWTON if geometric else Settings.max_newton),
                        self.rigid_modes(state), self.linear)
        except EquilibriumError as e:
            return {**row, "status": "error", "message": str(e), "ratio_after": state.ratio}, state.keys
        row.update(status=sol.status, message=sol.message, newton_iterations=sol.newton_iterations,
                   active_set_changes=sol.active_set_changes, factorisations=sol.factorisations,
                   cg_iterations=sol.linear_iterations, pinned=len(sol.pinned), held_dofs=sol.held_dofs,
                   unstable=sol.unstable, slipping=sol.slipping, open_contacts=sol.open_contacts,
                   solve_time_s=row.get("solve_time_s", 0.0) + sol.solve_time_s, model_ratio=sol.model_ratio,
                   factor_time_s=row.get("factor_time_s", 0.0) + sol.factor_time_s,
                   factor_memory_mb=self.linear.memory_mb,
                   max_move_m=float(np.abs(sol.du).max(initial=0.0)))
        if sol.status != "converged":
            return {**row, "ratio_after": state.ratio, "reverted": True}, state.keys
        t = time.perf_counter()
        self.push(state, sol)
        ratio, keys = self.measure()
        row["verify_time_s"] = row.get("verify_time_s", 0.0) + time.perf_counter() - t
        row.update(ratio_after=ratio, ratio_pushed=ratio, network_changed=keys != state.keys,
                   contacts_created=len(keys - state.keys), contacts_broken=len(state.keys - keys))
        if ratio >= state.ratio:
            self.dem.set_positions(state.x)
            return {**row, "reverted": True, "ratio_after": state.ratio, "network_changed": False}, state.keys
        return row, keys

    def rigid_modes(self, state: Pulled) -> np.ndarray | None:
        """Rigid motions to exclude (see :func:`orchestrator.equilibrium.solve`), from ``modes``."""
        return None if self.modes is None else self.modes(state.x, self.settings.mode == "eq3.1")

    def _stage(self, row: dict, t: float) -> dict:
        row = {**STAGE_FIELDS, **row, "wall_time_s": time.perf_counter() - t,
               "elapsed_s": time.perf_counter() - self.t0}
        self.stages.append(row)
        if self.observer is not None and self.last is not None:
            self.observer(row, *self.last)
        return row

    # --- the relaxation ----------------------------------------------------------

    def relax(self, max_steps: int, label: str = "relax", max_time: float = math.inf) -> dict:
        """Dynamics and solves until the ratio is at most the tolerance, or ``max_steps``
        LIGGGHTS steps or ``max_time`` seconds have passed."""
        s = self.settings
        chunk = max(1, s.window // CHECKS)
        steps = stable = 0
        start = time.perf_counter()
        ratio, keys = self.measure()
        while ratio > s.tolerance and steps < max_steps and time.perf_counter() - start < max_time:
            if stable >= s.window:
                ratio, keys = self._solves(label, ratio, keys)
                stable = 0
                if ratio <= s.tolerance:
                    break
            t = time.perf_counter()
            self.dem.run(chunk)
            steps += chunk
            ratio, now = self.measure()
            created, broken = len(now - keys), len(keys - now)
            stable = stable + chunk if created + broken <= s.trigger_fraction * len(now) else 0
            self._stage({"kind": "dynamics", "steps": chunk, "ratio_after": ratio, "contacts": len(now),
                         "network_changed": created + broken > 0, "contacts_created": created,
                         "contacts_broken": broken}, t)
            keys = now
        return {"ratio": ratio, "converged": ratio <= s.tolerance, "steps": steps}

    def _solves(self, label: str, ratio: float, keys: frozenset) -> tuple[float, frozenset]:
        for _ in range(self.settings.max_pushes):
            row, keys = self.solve_once()
            ratio = row["ratio_after"]
            self.say(f"{label}: {self.settings.mode} solve: ratio {row['ratio_before']:.3e} -> "
                     f"{ratio:.3e}, {row.get('newton_iterations', 0)} Newton steps, "
                     f"{row.get('solve_time_s', 0):.2f} s, {row['status']}"
                     + (", contact set changed" if row["network_changed"] else ""))
            if row["reverted"]:
                self.say(f"{label}: {row['message'] or 'no better in LIGGGHTS'}: push undone, "
                         "back to LIGGGHTS dynamics")
                break
            if row["network_changed"] or ratio <= self.settings.tolerance or ratio > 0.5 * row["ratio_before"]:
                break
        return ratio, keys

    def settings_block(self) -> dict:
        s = self.settings
        return {**s.dict(), "max_step": MAX_STEP,
                "trigger": f"at most {s.trigger_fraction:g} of the contacts created or broken per check, over "
                           f"{s.window} LIGGGHTS steps (checked every {max(1, s.window // CHECKS)} steps)"}
