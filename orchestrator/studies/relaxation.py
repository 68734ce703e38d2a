"""``python3 -m orchestrator relax-study``: how far the filler relaxes against a wall
that does not move, at each global drag (``dem.viscous_damping`` per step).

The base is cases/elbow-small.toml at the balls' Hertz stiffness
(:data:`orchestrator.studies.filler.MATERIAL`), strongly coupled: pressed and preloaded
once (DIR/preload, a checkpoint of increment 0), then for each drag from that checkpoint
one FEM solve of the first increment (``--stroke``), the balls carried with the tube, and
``--relaxations`` relaxations of ``--steps`` LIGGGHTS steps each against that one wall.
Per relaxation: the unbalanced ratio at its end, and the change of the tube wall's nodal
filler loads from the relaxation before (the norm of the difference over the norm of the
loads: the floor below which a strongly coupled increment's force mismatch cannot fall).
Writes DIR/results.json. Units: SI, N.
"""
from __future__ import annotations

import argparse
import shutil
import time
import tomllib
from pathlib import Path

import numpy as np

from orchestrator import checkpoint
from orchestrator.case import CaseError, dump_case, parse_case
from orchestrator.output import write_json
from orchestrator.stage import Stage
from orchestrator.studies.extremes import BASE
from orchestrator.studies.filler import MATERIAL, STRONG
from orchestrator.studies.tradeoff import with_settings

DRAGS = ("7.9e-5 /step", "3e-4 /step", "1e-3 /step", "3e-3 /step", "1e-2 /step")


def case_with(base: dict, drag: str | None, steps: int, stroke: float) -> dict:
    """The study's case: ``base`` at the material's stiffness, strong, one increment of
    ``stroke`` (m); with ``drag``, relaxations of exactly ``steps`` steps at that drag."""
    settings = {**MATERIAL, **STRONG, "load.stroke": f"{stroke!r} m", "load.increments": 1}
    if drag is not None:
        settings.update({"dem.viscous_damping": drag, "dem.settle_tolerance": 1e-12,
                         "dem.max_settle_time": f"{steps} steps", "load.relax_time": f"{steps} steps"})
    return with_settings(base, settings)


def relaxations(folder: Path, case, preload: Path, count: int, say=print) -> tuple[list[dict], float]:
    """From the checkpoint in ``preload``: the first increment's FEM solve of ``case``,
    the balls carried, ``count`` relaxations against that wall; per relaxation the ratio,
    the change of the nodal wall loads, the steps and the filler's force on the tube wall,
    and the relaxations' time (s)."""
    if folder.exists():
        shutil.rmtree(folder)
    shutil.copytree(preload, folder)
    stage = Stage(case, BASE, folder)
    stage.resume(checkpoint.latest(folder))
    scene = stage.scene
    fem, tube = scene.fem, scene.fem.tube
    before = fem.wall()
    scene.advance_tube(case.load.stroke, time.perf_counter())
    scene.follow_tube(before, fem.wall())
    rows, last, t0 = [], None, time.perf_counter()
    for k in range(count):
        state = scene.relax(f"relaxation {k + 1}")
        scene.load_filler(state, anchored=None)
        loads = tube.loads.copy()
        on = state["walls"].mesh == scene.dem.wall_index("tube")
        change = None if last is None else tube.nodal_norm(loads - last) / tube.nodal_norm(loads)
        rows.append({"ratio": state["ratio"], "load_change": change, "steps": state["steps"],
                     "wall_force_N": float(np.linalg.norm(scene.whole(state["walls"].force[on].sum(axis=0))))})
        say(f"  relaxation {k + 1}: unbalanced ratio {state['ratio']:.3g}"
            + ("" if change is None else f", wall loads changed by {100 * change:.3g} %"))
        last = loads
    scene.close()
    return rows, time.perf_counter() - t0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator relax-study", description=__doc__.splitlines()[0])
    ap.add_argument("--drag", nargs="+", default=list(DRAGS), help="dem.viscous_damping values (default: %(default)s)")
    ap.add_argument("--steps", type=int, default=1900, help="LIGGGHTS steps per relaxation (default 1900)")
    ap.add_argument("--relaxations", type=int, default=5, help="relaxations per drag (default 5)")
    ap.add_argument("--stroke", type=float, default=2.0, help="the increment, mm (default 2)")
    ap.add_argument("--out", type=Path, default=Path("runs/relax-study"))
    a = ap.parse_args(argv)
    for name, value, low in (("--steps", a.steps, 1), ("--relaxations", a.relaxations, 2)):
        if value < low:
            ap.error(f"{name} {value}: must be at least {low}")
    if not 0 < a.stroke < 10:
        ap.error(f"--stroke {a.stroke:g}: allowed 0 < stroke < 10 mm")
    base, stroke = tomllib.loads(BASE.read_text()), a.stroke * 1e-3
    cases = {}
    for drag in a.drag:
        data = case_with(base, drag, a.steps, stroke)
        try:
            cases[drag] = data, parse_case(data)
        except CaseError as e:            # the message names the field and its range
            ap.error(f"--drag {drag!r}: {'; '.join(e.messages)}")
    preload = a.out / "preload"
    if not (preload / "checkpoint").is_dir():
        print(f"preload: {preload}", flush=True)
        stage = Stage(parse_case(case_with(base, None, a.steps, stroke)), BASE, preload)
        stage.initialise()
        stage.scene.close()
    results = {"base": str(BASE), "steps": a.steps, "stroke_mm": a.stroke, "runs": []}
    (a.out / "cases").mkdir(parents=True, exist_ok=True)
    for drag, (data, case) in cases.items():
        print(f"drag {drag}:", flush=True)
        label = drag.replace(" /", "-per-")
        rows, seconds = relaxations(a.out / label, case, preload, a.relaxations)
        results["runs"].append({"drag": drag, "relaxations": rows, "timestep_s": case.contact_model.timestep,
                                "relaxations_s": seconds})
        (a.out / "cases" / f"{label}.toml").write_text(dump_case(data))
    print(f"{'drag':>14}  ratio at the end of each relaxation  (wall loads changed from the one before)")
    for r in results["runs"]:
        print(f"{r['drag']:>14}  " + "  ".join(
            f"{x['ratio']:.2g}" + ("" if x["load_change"] is None else f" ({100 * x['load_change']:.2g} %)")
            for x in r["relaxations"]) + f"; wall force {r['relaxations'][-1]['wall_force_N']:.0f} N")
    write_json(a.out / "results.json", results)
    print(f"wrote {a.out / 'results.json'}")
    return 0
