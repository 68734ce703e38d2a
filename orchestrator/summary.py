"""What a run modelled, in words for its summary.json, from the case and the values the
scenes hand over."""
from __future__ import annotations

ACCELERATOR_MODELS = {
    "off": "off (LIGGGHTS dynamics only)",
    "eq3.2": "eq. 3.2: normal springs, translations; tangential forces held at their LIGGGHTS values",
    "eq3.1": "eq. 3.1: normal and tangential springs (stick, Coulomb outer iteration), translations "
             "and rotations; tangential increments written into LIGGGHTS' history",
}

SYMMETRY_MODELS = {
    "full": "full model",
    "half": "half model: the z >= 0 half, cut on the plane z = 0 (the bend plane; the bulge is axisymmetric), "
            "which holds the FEM's cut face at u_z = 0 and is a frictionless wall for the balls with twice "
            "the ball stiffness, the pair's normal damping and no tangential damping (a ball meets its "
            "mirror image there); forces and pressures reported for the whole tube (x 2), counts of balls, "
            "contacts and dofs for the half",
}

TANGENTIAL_HISTORY = {
    "eq3.2": "eq. 3.2 moves centres only: LIGGGHTS' tangential history is kept and enters the load",
    "eq3.1": "eq. 3.1 writes the tangential increments into LIGGGHTS' history (one undamped step)",
    "frozen": "eq. 3.1 with write_history = false: history frozen",
}


def dem_model(case, contact) -> dict:
    """The DEM's physics: the case and its :class:`orchestrator.contact.ContactModel`."""
    frictional = contact.frictional
    return {
        "dem": "LIGGGHTS, linear spring-dashpot (hooke/stiffness), normal force never attractive, "
               "no tangential dashpot",
        "kn_N_per_m": contact.kn, "kt_N_per_m": contact.kt if frictional else None,
        "stiffness": contact.stiffness,
        "tangential_springs": "history, Coulomb limit" if frictional else "none (frictionless)",
        "rotations": frictional,
        "gravity": case.dem.gravity > 0,
        "walls": "rigid meshes (tube bore, bottom cap, piston)",
        "symmetry": SYMMETRY_MODELS[case.symmetry],
        "fem": "none (rigid tube)",
        "plasticity": "none",
        "accelerator": ACCELERATOR_MODELS[case.accelerator.mode],
        "timestep_s": contact.timestep,
        "critical_timestep_s": contact.critical_timestep,
        "viscous_drag_per_s": contact.viscous,
        **({"loading": compress_loading(case.load)} if case.scene == "compress" else {}),
    }


def compress_loading(load) -> str:
    """How the compress scene loads its filler, in words."""
    moves = (f"the piston moves {load.stroke * 1e3:g} mm in {load.increments} moves at {load.piston_speed:g} m/s, "
             f"each relaxed at least {load.relax_time * 1e3:g} ms, then to the relaxation tolerance or "
             "dem.max_settle_time")
    return moves + (f"; then the bore slides {load.slide * 1e3:g} mm along the pressed filler at the piston's "
                    "speed, the caps still (the friction of a steadily pushed column)" if load.slide > 0 else "")


def accelerator_stages(stages: list[dict], settings: dict, mode: str, write_history: bool) -> dict:
    """Counts and times of the accelerator's stages (history.h5, group accelerator)."""
    solves = [r for r in stages if r["kind"] == "solve"]
    history = mode if mode == "eq3.2" or write_history else "frozen"
    return {"total": len(stages), "solves": len(solves),
            "solves_kept": sum(not r["reverted"] for r in solves),
            "pushes_skipped": sum(r["kind"] == "skipped" for r in stages),
            "solve_time_s": sum(r["solve_time_s"] for r in solves),
            "newton_iterations": sum(r["newton_iterations"] for r in solves),
            "settings": settings, "tangential_history": TANGENTIAL_HISTORY[history]}


def coupled_model(case, dem: dict, tube: dict, material: str) -> dict:
    """The DEM's physics ``dem`` with the tube model's ``tube`` (adapters.fem.Fem.modelled)."""
    return {**dem, **tube, "plasticity": "none" if case.fem.yield_stress is None else material,
            "coupling": COUPLING[case.coupling.scheme].format(
                c=case.coupling, tangent=TANGENT[case.coupling.tangent],
                friction=FRICTION_LOADS[case.coupling.friction_loads], springs=SPRINGS[case.coupling.springs],
                least=case.coupling.relax_fraction * case.load.relax_time * 1e3)}


TANGENT = {"local": "each wall contact's spring in series with its ball's other contacts, compression only",
           "network": "the network condensed on the wall's contacts, a frictional filler's sticking "
                      "tangential springs and spins in the balls' block, linear"}
COUPLING = {"staggered": "staggered, one pass per increment (no sub-iterations)",
            "strong": "strong: the FEM carries the filler's wall stiffness from its contact network "
                      "({tangent}, anchored at the wall the filler was relaxed against) and the filler column's "
                      "secant stiffness on the front plug; FEM and DEM iterated within each increment to a "
                      "force mismatch of {c.force_tolerance:g} and a wall change of {c.displacement_tolerance:g} t, "
                      "at most {c.max_iterations} FEM solves, interface acceleration {c.acceleration} (summary interface); "
                      "the filler relaxed at least {least:.3g} ms in each iteration after the increment's first; "
                      "the wall loads' friction {friction}; the local springs {springs}"}
FRICTION_LOADS = {"each": "each iteration's relaxed filler's",
                  "first": "the increment's first relaxation's, held through its iterations"}
SPRINGS = {"fixed": "as derived", "measured": "scaled by the filler's measured answer to each re-solve (summary "
                                              "interface spring_scale)"}


BULGE_WALLS = ("tube: the dolfinx tube's deformed inner wall (STL swapped every increment); "
               "bottom cap and piston rigid")


def elbow_model(case, filler_weight: float) -> dict:
    """What the elbow adds to the coupled model's description."""
    limits = case.limits
    return {
        "walls": "tube: the dolfinx tube's deformed inner wall (STL swapped at every wall update); "
                 "punch face and front plug rigid, across the end sections",
        "gravity_test": f"filler weight {filler_weight:.3g} N; gravity "
                        f"{'on' if case.dem.gravity > 0 else 'off'} as the case sets it",
        "filler_stiffness_predictor":
            "the filler's network (coupling.scheme = strong)" if case.coupling.scheme == "strong" else
            "none" if case.fem.filler_stiffness == 0 else
            f"{case.fem.filler_stiffness:g} N/m^3 Winkler foundation against the wall's normal motion away from "
            "the step's predicted state (fem.tube.Tube._foundation); its force is in history foundation_force",
        "energy_balance":
            "orchestrator.energy: punch work against the tube's elastic, penalty, plastic and die-friction "
            "energies (FEM) and the filler's spring and kinetic energy; the filler's dissipation is the closure "
            "of its own balance (LIGGGHTS does not tally it), so the residual is the FEM's error plus the "
            "staggered coupling's mismatch (history energy_*)",
        "limits":
            f"die_penetration {limits.die_penetration:g} t, wrinkle {limits.wrinkle:g} t, energy_residual "
            f"{limits.energy_residual:g} of the punch work: "
            + (f"{', '.join(limits.warn_only)} warn only, the others stop the run" if limits.warn_only
               else "each stops the run"),
    }


def shortfalls(summary: dict) -> list[str]:
    """What a completed run's ``summary`` did not reach, for its status: "interface not
    converged" (the strong scheme's tolerances), "increments not relaxed" (an increment's
    DEM state loaded the tube above the relaxation tolerance)."""
    return [text for text, short in (
        ("interface not converged", (summary.get("interface") or {}).get("warning")),
        ("increments not relaxed", (summary.get("relaxation") or {}).get("increments_above_tolerance")))
        if short]


def relaxation(relaxations: list[dict], tolerance: float) -> dict:
    """How the run's relaxations ended against their ``tolerance``: counts, LIGGGHTS steps
    (all, and per increment's relaxation on average), the worst ratio, and a warning where
    any ended above it."""
    above = [r for r in relaxations if not r["converged"]]
    increments = [r for r in relaxations if r["label"].startswith("increment")]
    late = [r for r in increments if not r["converged"]]
    out = {"tolerance": tolerance, "settles": len(relaxations), "above_tolerance": len(above),
           "increments": len(increments), "increments_above_tolerance": len(late),
           "steps": sum(r["steps"] for r in relaxations),
           "steps_per_increment": sum(r["steps"] for r in increments) / max(1, len(increments)),
           "worst_ratio": max((r["ratio"] for r in relaxations), default=float("nan")),
           "first_above": [r["label"] for r in above[:5]], "warning": None}
    if above:
        out["warning"] = (f"{len(late)} of {len(increments)} increments and {len(above) - len(late)} of "
                          f"{len(relaxations) - len(increments)} other settles ended above the relaxation tolerance "
                          f"{tolerance:g} (worst unbalanced ratio {out['worst_ratio']:.3g}): their states loaded the "
                          "results unrelaxed; dem.require_relaxed = true stops a run there")
    return out
