"""The equilibrium accelerator: the static equilibrium of the contact network, pushed
back into LIGGGHTS, and LIGGGHTS' damped dynamics.

Two ways to relax (:meth:`Accelerator.relax`), by ``trigger``:

- ``"push"`` (the default): one network solve at the start of every relaxation, i.e.
  after each load or wall change (a piston move, a wall swap, a coupled increment),
  pushed back and never undone, then damped LIGGGHTS dynamics to the tolerance. The
  network solve is the coarse correction that carries the load change through the whole
  packing at once; the dynamics are the smoother that removes what the linear network
  got wrong (contacts made or lost, the near-floppy modes). The ratio is checked every
  ``check_every`` steps. Where GIVE_UP pushes in a row were not made (a flowing
  frictional bed, which the network does not model), the next RETRY relaxations skip
  theirs (a stage of kind ``skipped``), then one is tried again.
- ``"paper"``: the paper's trigger. LIGGGHTS dynamics until the contact network stops
  changing (no contact created or broken over ``window`` steps, compared every
  ``window / CHECKS`` steps; ``trigger_fraction`` > 0 tolerates that share of the
  contacts changing per check), then solves, each pushed back and verified; a push
  LIGGGHTS finds no better is undone. Solves repeat until the ratio is below the
  tolerance, the contact set changes or a push is undone (back to the dynamics), or a
  solve gains less than a factor 2.

A solve: velocities zeroed, contacts and near contacts pulled (``run 0``), the
incremental potential minimised (:mod:`orchestrator.accelerator.equilibrium`, eq. 3.2 or
3.1; with ``geometric`` the exact pair geometry first, then the paper's linearised
network), positions pushed back, and LIGGGHTS' own recomputed forces (another ``run 0``)
give the unbalanced ratio.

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
from orchestrator.accelerator.equilibrium import EquilibriumError, Settings, Solution, solve
from orchestrator.accelerator.network import Network, network_from_contacts
from orchestrator.case import AcceleratorSettings
from orchestrator.contact import ContactModel

CHECKS = 4            # contact-set comparisons per trigger window
INERTIA = 0.4         # solid sphere: I = 0.4 m R²
NAN = float("nan")
NEAR_SKIN = 0.1       # open pairs closer than this·R join the network, so the solve can close them
MAX_STEP = 0.1        # a ball the solve would move more than this·R in a Newton step is held
PROGRESS = 0.1        # a push whose solve did not converge is made if it cut the model's ratio by this
WORSE = 3.0           # a push per load change is kept unless LIGGGHTS' ratio after it is this much higher
GIVE_UP = 3           # push: after this many pushes in a row not made, the relaxations skip theirs ...
RETRY = 10            # ... until this many have skipped it; then one is tried again
# Every stage row has these fields (a dynamics check leaves the solver's at their defaults).
STAGE_FIELDS = {"kind": "", "status": "", "message": "", "steps": 0, "contacts": 0,
                "ratio_before": NAN, "ratio_after": NAN, "ratio_pushed": NAN, "network_changed": False,
                "contacts_created": 0, "contacts_broken": 0, "newton_iterations": 0,
                "active_set_changes": 0, "factorisations": 0, "cg_iterations": 0, "pinned": 0,
                "held_dofs": 0, "unstable": 0, "slipping": 0, "geometric": False, "reverted": False,
                "open_contacts": 0, "solve_time_s": 0.0, "factor_time_s": 0.0, "pull_time_s": 0.0,
                "verify_time_s": 0.0, "factor_memory_mb": 0, "symbolic": 0,
                "model_ratio": NAN, "max_move_m": 0.0, "wall_time_s": 0.0, "elapsed_s": 0.0}


@dataclass
class Pulled:
    """The state a solve starts from: particles at rest, LIGGGHTS' forces for it (the
    contact set ``keys`` for the paper's trigger only)."""
    x: np.ndarray
    force: np.ndarray
    torque: np.ndarray
    network: Network
    keys: frozenset | None
    ratio: float
    contacts: int


def contact_keys(pairs: PairContacts, walls: WallContacts) -> frozenset:
    """The contact set: (i, j), i < j, per pair (LIGGGHTS lists either order), and
    (particle, −1 − mesh) per particle–wall contact."""
    return frozenset(_pair_keys(pairs)) | frozenset(zip(walls.particle.tolist(), (-1 - walls.mesh).tolist()))


def _pair_keys(pairs: PairContacts) -> list[tuple[int, int]]:
    """(i, j) with i < j per pair contact (LIGGGHTS lists either order)."""
    return list(zip(np.minimum(pairs.i, pairs.j).tolist(), np.maximum(pairs.i, pairs.j).tolist()))


def _pair_codes(pairs: PairContacts) -> np.ndarray:
    """One integer per pair contact, the same for (i, j) and (j, i)."""
    return np.minimum(pairs.i, pairs.j) * 2 ** 32 + np.maximum(pairs.i, pairs.j)


def _facet_codes(walls: WallContacts) -> np.ndarray:
    """One integer per wall contact: its particle, mesh and triangle."""
    return (walls.particle * 2 ** 8 + walls.mesh) * 2 ** 32 + walls.triangle


def static_ratio(dem: Dem, keys: bool = True) -> tuple[float, frozenset | None, PairContacts, WallContacts]:
    """Unbalanced ratio at rest (see :meth:`Accelerator.measure`), the contact set (if
    ``keys``) and the contact lists."""
    v, w = dem.velocities(), dem.angular_velocities()
    dem.set_velocities(np.zeros_like(v))
    dem.set_angular_velocities(np.zeros_like(w))
    pairs, walls = dem.contacts()
    ratio = unbalanced_ratio(dem.net_forces(), [pairs.force, walls.force])
    dem.set_velocities(v)
    dem.set_angular_velocities(w)
    return ratio, contact_keys(pairs, walls) if keys else None, pairs, walls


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
        self.paper = settings.trigger == "paper"   # the contact set is compared: the paper's trigger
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
        return Pulled(x, force, torque, net, contact_keys(pairs, walls) if self.paper else None,
                      unbalanced_ratio(force, [pairs.force, walls.force]), len(pairs) + len(walls))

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
        new = ~np.isin(_pair_codes(grown_pairs), _pair_codes(pairs))
        i, j = grown_pairs.i[new], grown_pairs.j[new]
        pair_gap = grown_pairs.overlap[new] - NEAR_SKIN * (radius[i - 1] + radius[j - 1])
        new = ~np.isin(_facet_codes(grown_walls), _facet_codes(walls))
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

    def measure(self) -> tuple[float, frozenset | None]:
        """Unbalanced ratio of the present positions at rest, and (the paper's trigger)
        the contact set.

        Velocities are set to zero for LIGGGHTS' ``run 0`` and put back after it, so the
        ratio has no damping forces in it and the dynamics go on undisturbed."""
        ratio, keys, *self.last = static_ratio(self.dem, keys=self.paper)
        return ratio, keys

    def solve_once(self) -> tuple[dict, frozenset | None]:
        """Pull, solve, push, verify: one stage row and the contact set after it.

        With the paper's trigger a push that LIGGGHTS finds no better than the state
        before is undone (and with the exact geometry first, the paper's linearised network
        is then tried on the same pulled state); a push per load change is kept."""
        t = time.perf_counter()
        state = self.pull()
        row = {"kind": "solve", "ratio_before": state.ratio, "contacts": state.contacts,
               "pull_time_s": time.perf_counter() - t}
        for geometric in ((True, False) if self.settings.geometric else (False,)):
            row, keys = self._attempt(state, geometric, row)
            if not row["reverted"]:
                break
        return self._stage(row, t), keys

    def _attempt(self, state: Pulled, geometric: bool, row: dict) -> tuple[dict, frozenset | None]:
        row = {**row, "geometric": geometric, "reverted": False}
        try:
            sol = solve(state.network, state.force, state.torque, self.solve_settings(geometric),
                        self.rigid_modes(state))
        except EquilibriumError as e:
            return {**row, "status": "error", "message": str(e), "ratio_after": state.ratio}, state.keys
        row.update(status=sol.status, message=sol.message, newton_iterations=sol.newton_iterations,
                   active_set_changes=sol.active_set_changes, factorisations=sol.factorisations,
                   cg_iterations=sol.linear_iterations, pinned=len(sol.pinned), held_dofs=sol.held_dofs,
                   unstable=sol.unstable, slipping=sol.slipping, open_contacts=sol.open_contacts,
                   solve_time_s=row.get("solve_time_s", 0.0) + sol.solve_time_s, model_ratio=sol.model_ratio,
                   factor_time_s=row.get("factor_time_s", 0.0) + sol.factor_time_s,
                   factor_memory_mb=sol.memory_mb, symbolic=row.get("symbolic", 0) + sol.symbolic,
                   max_move_m=float(np.abs(sol.du).max(initial=0.0)))
        progress = sol.status == "converged" or sol.model_ratio < PROGRESS * sol.initial_model_ratio
        if (self.paper and sol.status != "converged") or not progress:
            return {**row, "ratio_after": state.ratio, "reverted": True}, state.keys
        t = time.perf_counter()
        self.push(state, sol)
        ratio, keys = self.measure()
        row["verify_time_s"] = row.get("verify_time_s", 0.0) + time.perf_counter() - t
        row.update(ratio_after=ratio, ratio_pushed=ratio)
        if not self.paper and ratio <= WORSE * state.ratio:
            return row, keys
        if not self.paper:          # the network was no model of this packing: back to where it was
            self.dem.set_positions(state.x)
            return {**row, "reverted": True, "ratio_after": state.ratio}, keys
        row.update(network_changed=keys != state.keys, contacts_created=len(keys - state.keys),
                   contacts_broken=len(state.keys - keys))
        if ratio >= state.ratio:
            self.dem.set_positions(state.x)
            return {**row, "reverted": True, "ratio_after": state.ratio, "network_changed": False}, state.keys
        return row, keys

    def solve_settings(self, geometric: bool) -> Settings:
        """The network solve's settings, MUMPS on the ranks LIGGGHTS runs on."""
        s = self.settings
        return Settings(rotations=s.mode == "eq3.1", linear_solver=s.linear_solver, geometric=geometric,
                        max_step=MAX_STEP, max_newton=s.max_newton if self.paper else s.push_newton,
                        comm=self.dem.lmp.comm)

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
        """Dynamics and solves (the module docstring) until the ratio is at most the
        tolerance, or ``max_steps`` LIGGGHTS steps or ``max_time`` seconds have passed."""
        if not self.paper:
            return self._push_and_smooth(max_steps, label, max_time)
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

    def _push_and_smooth(self, max_steps: int, label: str, max_time: float) -> dict:
        """One push, then damped dynamics to the tolerance, the ratio checked every
        check_every steps."""
        s = self.settings
        steps, start = 0, time.perf_counter()
        ratio, _ = self.measure()
        if ratio > s.tolerance and self.skips_push():
            self._stage({"kind": "skipped", "ratio_before": ratio, "ratio_after": ratio}, time.perf_counter())
        elif ratio > s.tolerance:
            row, _ = self.solve_once()
            ratio = row["ratio_after"]
            self.say(f"{label}: {s.mode} push: ratio {row['ratio_before']:.3e} -> {ratio:.3e}, "
                     f"{row['newton_iterations']} Newton steps, {row['factorisations']} factorisations, "
                     f"{row['solve_time_s']:.2f} s, {row['status']}")
            if self.skips_push():
                self.say(f"{label}: {GIVE_UP} {s.mode} pushes in a row not made (the network is no model of this "
                         f"packing): the next {RETRY} relaxations are LIGGGHTS dynamics only, then one push is tried")
        while ratio > s.tolerance and steps < max_steps and time.perf_counter() - start < max_time:
            t = time.perf_counter()
            chunk = min(s.check_every, max_steps - steps)
            self.dem.run(chunk)
            steps += chunk
            ratio, _ = self.measure()
            self._stage({"kind": "dynamics", "steps": chunk, "ratio_after": ratio, "contacts": len(self.last[0])
                         + len(self.last[1])}, t)
        return {"ratio": ratio, "converged": ratio <= s.tolerance, "steps": steps}

    def skips_push(self) -> bool:
        """Whether the next relaxation skips its push: the last GIVE_UP pushes were not made
        (or undone) and fewer than RETRY relaxations have skipped one since (read from
        :attr:`stages`, so a resumed run goes on as it was)."""
        unmade = skipped = 0
        for row in reversed(self.stages):
            if row["kind"] == "skipped" and not unmade:
                skipped += 1
            elif row["kind"] == "solve":
                if not row["reverted"]:
                    break
                unmade += 1
                if unmade == GIVE_UP:
                    break
        return unmade >= GIVE_UP and skipped < RETRY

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
        if not self.paper:
            return {**s.dict(), "max_step": MAX_STEP,
                    "relaxation": f"one network push per relaxation, then damped LIGGGHTS dynamics, the ratio "
                                  f"checked every {s.check_every} steps; after {GIVE_UP} pushes in a row not made, "
                                  f"{RETRY} relaxations without (stages of kind skipped), then one tried again"}
        return {**s.dict(), "max_step": MAX_STEP,
                "relaxation": f"the paper's trigger: at most {s.trigger_fraction:g} of the contacts created or "
                              f"broken per check, over {s.window} LIGGGHTS steps (checked every "
                              f"{max(1, s.window // CHECKS)} steps)"}
