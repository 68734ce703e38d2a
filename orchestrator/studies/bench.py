"""``make bench-accel`` (``python3 -m orchestrator bench-accel``): the accelerator's push per
load change against tuned pure-LIGGGHTS relaxation, side by side in one run.

Packings (:data:`PACKINGS`): cases/compress.toml with a tube long enough for N balls,
frictionless at 10k and 40k balls, μ = 0.05 (balls and walls) at 10k, without gravity (as
the elbow cases: the filler's weight is negligible against its contact forces, and a
rattler's weight is a load no network holds). Each is prepared
once per bore (:data:`BORES`: the faceted mesh as shipped; a smooth frictionless
cylinder, LIGGGHTS' primitive wall) by :func:`prepare`: fill, settle, the piston pushed
until it carries PRE_FORCE, relaxed to PRE_RATIO at rest; it is kept as a LIGGGHTS
restart file (runs/bench-accel/<packing>-<bore>.restart, its contact history included),
from which every method starts.

Loads (:data:`LOADS`): the piston pushed in by 0.5 or 5 × the mean pair overlap, or the
bore's radius shrunk by 0.5 × the mean overlap (a load spread along the tube, as the
FEM's is).

Methods: ``liggghts-z{ζ}-c{c}`` (damped dynamics: the sweep ζ ∈ {0.3, 0.7} × ``fix
viscous`` c ∈ {0, 1000, 3000}/s, run over the whole budget on the packing's sweep load,
its best setting then used for the packing's other loads), and ``eq3.2`` (``eq3.1`` on a
frictional packing): one network push, then damped dynamics with that best setting.
Every method is timed by the wall clock, its ratio checks included, checked every
CHECK_EVERY steps, one after another in this process (the machine is shared: compare
within a run). Time to a tolerance (1e-3, 1e-4, 1e-5): from when the ratio stays below it.
Ratio: :func:`orchestrator.accelerator.static_ratio`. Reference: the accelerator's run
continued to REFERENCE; force error: the relative L2 difference of the wall contact forces
(bore and piston, summed per ball) from the reference state. Units: SI.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import resource
import time
import tomllib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from orchestrator.accelerator import Accelerator, static_ratio
from orchestrator.case import AcceleratorSettings, parse_case
from orchestrator.output import write_json
from orchestrator.scenes.compress import CompressScene
from orchestrator.scenes.filler import tube_spin

ROOT = Path(__file__).resolve().parent.parent.parent
BASE_CASE = ROOT / "cases" / "compress.toml"
OUT = ROOT / "runs" / "bench-accel"
PACKINGS = {"frictionless-10k": (10_000, 0.0), "frictionless-40k": (40_000, 0.0), "frictional-10k": (10_000, 0.05)}
BORES = ("faceted", "smooth")
LOADS = {"piston-0.5": ("piston", 0.5), "piston-5": ("piston", 5.0), "shrink-0.5": ("shrink", 0.5)}
# (packing, bore, load); the first of each packing is where its damping is swept.
SCENARIOS = ([("frictionless-10k", "faceted", "shrink-0.5")]
             + [("frictionless-10k", bore, load) for bore in BORES for load in LOADS
                if (bore, load) != ("faceted", "shrink-0.5")]
             + [("frictionless-40k", "faceted", "shrink-0.5"),
                ("frictional-10k", "faceted", "shrink-0.5"), ("frictional-10k", "faceted", "piston-0.5")])
SWEEP = [(zeta, c) for zeta in (0.3, 0.7) for c in (0.0, 1000.0, 3000.0)]
TOLERANCES = (1e-3, 1e-4, 1e-5)
REFERENCE = 1e-7
CHECK_EVERY = 50           # LIGGGHTS steps between ratio checks, every method
PRE_FORCE = 1000.0         # N, piston force of the prepared state (1.5 MPa: the elbow filler's order)
PRE_RATIO = 1e-6           # the prepared state's ratio at rest
PRE_TIME, PRE_CYCLE = 1800.0, 2000   # s allowed for reaching it, LIGGGHTS steps between its pushes
PRE_STEP = 0.05e-3         # m, piston steps while preparing
RAMP_STEP = 0.1e-3         # m, piston travel between force readings while it moves on
APPROACH = 4.0             # speed factor while the piston carries under 1 % of PRE_FORCE
MEMORY_LIMIT = 16.0        # GB, default address-space cap (the machine has 23 GB)


def case_for(packing: str, bore: str, damping: float = 0.5, viscous: float = 300.0, mode: str = "off",
             tolerance: float = REFERENCE) -> dict:
    """cases/compress.toml for ``packing`` in ``bore``, with the damping and accelerator mode given."""
    n, friction = PACKINGS[packing]
    data = tomllib.loads(BASE_CASE.read_text())
    data["particles"].update(friction=friction, wall_friction=friction)
    base = parse_case(data)
    d, bore_radius = base.particles.diameter, base.tube.bore_radius
    length = n * math.pi * d ** 3 / 6 / (base.particles.fill_fraction * math.pi * bore_radius ** 2)
    data = copy.deepcopy(data)
    data["tube"].update(straight_length=f"{length * 1e3:.4f} mm", bore=bore)
    data["load"].update(stroke=f"{0.1 * length * 1e3:.4f} mm", slide="0 mm")   # unused: the bench loads it itself
    data["dem"].update(damping=damping, viscous_damping=viscous, gravity="0 m/s^2")   # as the elbow cases
    data["accelerator"] = {"mode": mode, "tolerance": tolerance, "check_every": CHECK_EVERY}
    return data


def prepare(packing: str, bore: str, out: Path, say) -> dict:
    """The prepared state of ``packing`` in ``bore`` (cached): its restart file, the
    piston's position, the mean pair overlap and the ratio at rest. LIGGGHTS fills and
    settles the tube and the piston is pushed until it carries PRE_FORCE; the last
    relaxation to PRE_RATIO is the accelerator's (how a state is reached does not change
    it)."""
    meta, restart = out / f"{packing}-{bore}.json", out / f"{packing}-{bore}.restart"
    if meta.is_file() and restart.is_file():
        return json.loads(meta.read_text())
    say(f"preparing {packing} in the {bore} bore (kept in {restart})")
    scene = CompressScene(parse_case(case_for(packing, bore)), BASE_CASE, out / f"prepare-{packing}-{bore}")
    scene.initialise()
    # The piston travels to the settled top, then on, its force read every RAMP_STEP, until
    # it carries PRE_FORCE while moving (faster while it carries under 1 % of it), then
    # settles; then on in steps until it carries PRE_FORCE to 2 PRE_FORCE at rest, on the
    # column's measured stiffness (a long column is soft: fixed steps would take a hundred
    # settles), each step followed by a settle.
    top = scene.dem.positions()[:, 0].max() + scene.case.particles.diameter / 2
    at = scene.case.tube.straight_length
    scene.move_piston(at - top, 0.5)
    at, force = top, 0.0
    while force < PRE_FORCE:
        factor = APPROACH if force < 0.01 * PRE_FORCE else 1.0
        scene.move_piston(factor * RAMP_STEP, factor * 0.5)
        at -= factor * RAMP_STEP
        force = scene.piston_force(scene.measure()["walls"])
        say(f"prepare {packing}-{bore}: piston at {at * 1e3:.3f} mm, force {force:.4g} N (moving)")
    relax = scene.case.load.relax_time
    force = scene.piston_force(scene.settle("prepare", min_time=relax)["walls"])
    stiffness = None
    while not PRE_FORCE <= force <= 2 * PRE_FORCE:
        if stiffness is None or stiffness <= 0:
            step = PRE_STEP if force < PRE_FORCE else -PRE_STEP
        else:
            aim = (1.2 * PRE_FORCE - force) / stiffness
            step = math.copysign(min(max(abs(aim), PRE_STEP), 20 * PRE_STEP), aim)
        before = force
        scene.move_piston(step)
        at -= step
        force = scene.piston_force(scene.settle("prepare", min_time=relax)["walls"])
        stiffness = (force - before) / step
        say(f"prepare {packing}-{bore}: piston at {at * 1e3:.3f} mm, force {force:.4g} N (settled)")
    mode = "eq3.2" if PACKINGS[packing][1] == 0 else "eq3.1"
    accelerator = Accelerator(scene.dem, scene.contact, AcceleratorSettings(mode=mode, tolerance=PRE_RATIO,
                                                                            check_every=CHECK_EVERY, push_newton=10),
                              say=say, modes=tube_spin)
    start, steps = time.perf_counter(), 0
    while time.perf_counter() - start < PRE_TIME:       # a push every PRE_CYCLE steps
        result = accelerator.relax(PRE_CYCLE, f"prepare {packing}-{bore}", max_time=PRE_TIME)
        steps += result["steps"]
        say(f"prepare {packing}-{bore}: ratio {result['ratio']:.2e} at rest after {steps} steps")
        if result["converged"]:
            break
    ratio, _, pairs, walls = static_ratio(scene.dem, keys=False)
    say(f"prepare {packing}-{bore}: piston {scene.piston_force(walls):.4g} N at {at * 1e3:.3f} mm, ratio "
        f"{ratio:.2e} at rest after {steps} steps")
    scene.write_restart(restart)
    scene.close()
    state = {"piston_at": at, "ratio": ratio, "mean_overlap": float(pairs.overlap.mean()),
             "piston_force": float(scene.piston_force(walls)), "particles": int(scene.balls)}
    write_json(meta, state)
    return state


@dataclass
class Trace:
    """One method's relaxation: (time, ratio) at every check, a snapshot of the wall forces
    where the ratio last crossed each tolerance (from then on it stayed below), the last."""
    method: str
    points: list
    snapshots: dict
    final: dict | None = None
    profile: dict | None = None

    def observe(self, t: float, ratio: float, walls, wall_force):
        self.points.append((t, ratio))
        for tol in TOLERANCES:
            if ratio > tol:
                self.snapshots.pop(tol, None)
            elif tol not in self.snapshots:
                self.snapshots[tol] = {"time_s": t, "force": wall_force(walls)}
        self.final = {"time_s": t, "ratio": ratio, "force": wall_force(walls)}


def wall_forces(n: int):
    """The wall contact forces on each of ``n`` balls (n, 3), summed per ball."""
    def forces(walls) -> np.ndarray:
        out = np.zeros((n, 3))
        np.add.at(out, walls.particle - 1, walls.force)
        return out
    return forces


def force_error(state: dict, reference: dict) -> float:
    return float(np.linalg.norm(state["force"] - reference["force"]) / np.linalg.norm(reference["force"]))


def run_method(packing: str, bore: str, load: str, prepared: dict, method: str, damping: float, viscous: float,
               budget: float, out: Path, say) -> Trace:
    """One method from the prepared state under ``load``, until REFERENCE (the
    accelerator) or 1e-6 (LIGGGHTS) or ``budget`` s."""
    mode = "off" if method.startswith("liggghts") else method
    target = REFERENCE if mode != "off" else 0.1 * min(TOLERANCES)
    scene = CompressScene(parse_case(case_for(packing, bore, damping, viscous, mode, target)), BASE_CASE,
                          out / f"{packing}-{bore}-{load}-{method}")
    at = prepared["piston_at"]
    scene.start_from(out / f"{packing}-{bore}.restart", at)
    kind, size = LOADS[load]
    step = size * prepared["mean_overlap"]
    dem = scene.dem
    trace = Trace(method, [], {})
    forces = wall_forces(dem.lmp.natoms)
    t0 = time.perf_counter()
    if kind == "piston":
        scene.set_piston(at - step)
    else:
        scene.set_bore(scene.case.tube.bore_radius - step)
    ratio, _, _, walls = static_ratio(dem, keys=False)
    trace.observe(time.perf_counter() - t0, ratio, walls, forces)
    if mode == "off":
        while ratio > target and time.perf_counter() - t0 < budget:
            dem.run(CHECK_EVERY)
            ratio, _, _, walls = static_ratio(dem, keys=False)
            trace.observe(time.perf_counter() - t0, ratio, walls, forces)
    else:
        acc = scene.accelerator
        acc.observer = lambda row, pairs, walls: trace.observe(time.perf_counter() - t0, row["ratio_after"], walls,
                                                              forces)
        acc.relax(10 ** 9, f"{method} {packing}-{bore}-{load}", max_time=budget)
        trace.profile = profile(acc.stages)
    scene.close()
    say(f"{packing}-{bore}-{load} {method}: ratio {trace.final['ratio']:.2e} after {trace.final['time_s']:.1f} s; "
        + ", ".join(f"{tol:g} in {s['time_s']:.2f} s" for tol, s in trace.snapshots.items()))
    return trace


def profile(stages: list[dict]) -> dict:
    """Where the accelerator's time went: solves, factorisations, symbolic analyses,
    pull, push and verify, the dynamics."""
    solves = [s for s in stages if s["kind"] == "solve"]
    dynamics = [s for s in stages if s["kind"] == "dynamics"]
    return {"solves": len(solves), "newton_iterations": sum(s["newton_iterations"] for s in solves),
            "factorisations": sum(s["factorisations"] for s in solves),
            "symbolic_analyses": sum(s["symbolic"] for s in solves),
            "solve_s": sum(s["solve_time_s"] for s in solves), "factorisation_s": sum(s["factor_time_s"] for s in solves),
            "pull_s": sum(s["pull_time_s"] for s in solves), "push_verify_s": sum(s["verify_time_s"] for s in solves),
            "dynamics_s": sum(s["wall_time_s"] for s in dynamics), "dynamics_steps": sum(s["steps"] for s in dynamics)}


def records(packing: str, bore: str, load: str, traces: list[Trace], baseline: list[Trace], budget: float) -> list[dict]:
    """One record per method and tolerance: its time, the speedup against the baseline
    (the fastest of ``baseline`` at that tolerance) and the force error against the
    reference (the trace that reached the lowest ratio)."""
    reference = min(traces, key=lambda t: t.final["ratio"])
    out = []
    for trace in traces:
        for tol in TOLERANCES:
            snap = trace.snapshots.get(tol)
            base = [b.snapshots[tol]["time_s"] for b in baseline if tol in b.snapshots]
            out.append({"packing": packing, "n_particles": PACKINGS[packing][0], "bore": bore, "load": load,
                        "method": trace.method, "tolerance": tol, "reached": snap is not None,
                        "time_s": snap["time_s"] if snap else None,
                        "baseline_time_s": min(base) if base else None,
                        "speedup_vs_baseline": min(base) / snap["time_s"] if snap and base and snap["time_s"] > 0
                        else None,
                        "force_error": force_error(snap, reference.final) if snap else None,
                        "reference": reference.method, "reference_ratio": reference.final["ratio"],
                        "final_ratio": trace.final["ratio"], "budget_s": budget, "profile": trace.profile})
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator bench-accel", description=__doc__.splitlines()[0])
    ap.add_argument("--scenarios", nargs="+", default=None, metavar="PACKING-BORE-LOAD",
                    help="only these, e.g. frictionless-10k-faceted-shrink-0.5 (the packing's first one sweeps)")
    ap.add_argument("--budget", type=float, default=60.0, help="wall-time limit per method at 10k balls, s "
                                                               "(scaled with the ball count)")
    ap.add_argument("--memory-limit", type=float, default=MEMORY_LIMIT,
                    help="address-space cap of this process (GB): a factorisation beyond it fails with an "
                         "out-of-memory error in the stage instead of the kernel killing the run")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--table", action="store_true", help="only print the table of OUT/results.json")
    a = ap.parse_args(argv)
    out = a.out
    if a.table:
        print(table(json.loads((out / "results.json").read_text())), end="")
        return 0
    cap = int(a.memory_limit * 1e9)
    resource.setrlimit(resource.RLIMIT_AS, (cap, cap))
    out.mkdir(parents=True, exist_ok=True)

    def say(text):
        print(text, flush=True)

    plan = [s for s in SCENARIOS if a.scenarios is None or "-".join(s) in a.scenarios]
    results = {"definition": __doc__, "load": {}, "runs": [], "sweep": {}, "prepared": {}}
    best: dict[str, tuple[float, float]] = {}
    t_start = time.perf_counter()
    for packing, bore, load in plan:
        key = f"{packing}-{bore}"
        if key not in results["prepared"]:
            results["prepared"][key] = prepare(packing, bore, out, say)
        prepared = results["prepared"][key]
        budget = a.budget * PACKINGS[packing][0] / 10_000
        traces, baseline = [], []
        if packing not in best:
            for zeta, c in SWEEP:
                baseline.append(run_method(packing, bore, load, prepared, f"liggghts-z{zeta:g}-c{c:g}", zeta, c,
                                           budget, out, say))
            best[packing] = sweep_best(baseline)
            results["sweep"][packing] = {"scenario": f"{key}-{load}", "damping": best[packing][0],
                                         "viscous_damping": best[packing][1]}
        else:
            zeta, c = best[packing]
            baseline.append(run_method(packing, bore, load, prepared, f"liggghts-z{zeta:g}-c{c:g}", zeta, c, budget,
                                       out, say))
        zeta, c = best[packing]
        for mode in (("eq3.2",) if PACKINGS[packing][1] == 0 else ("eq3.2", "eq3.1")):
            traces.append(run_method(packing, bore, load, prepared, mode, zeta, c, budget, out, say))
        results["runs"] += records(packing, bore, load, traces + baseline, baseline, budget)
        results["load"][f"{key}-{load}"] = {"kind": LOADS[load][0], "size_m": LOADS[load][1] * prepared["mean_overlap"],
                                            "traces": {t.method: t.points for t in traces + baseline}}
        results["elapsed_s"] = time.perf_counter() - t_start
        write_json(out / "results.json", results)
    text = table(results)
    (out / "table.md").write_text(text)
    say(text)
    say(f"wrote {out / 'results.json'} and {out / 'table.md'} ({(time.perf_counter() - t_start) / 60:.1f} min)")
    return 0


def sweep_best(traces: list[Trace]) -> tuple[float, float]:
    """(ζ, c) of the sweep's fastest setting to the tightest tolerance any reached."""
    def score(t: Trace):
        for tol in sorted(TOLERANCES):
            if tol in t.snapshots:
                return sorted(TOLERANCES).index(tol), t.snapshots[tol]["time_s"]
        return len(TOLERANCES), t.final["ratio"]
    method = min(traces, key=score).method
    zeta, c = method.removeprefix("liggghts-z").split("-c")
    return float(zeta), float(c)


def table(results: dict) -> str:
    """Per scenario and method: the time to each tolerance, the speedup against the
    baseline, the force error there, the final ratio; then the accelerator's profile."""
    tols = sorted({r["tolerance"] for r in results["runs"]}, reverse=True)
    head = ["scenario", "method", *(f"time to {t:g}" for t in tols), "speedup " + " / ".join(f"{t:g}" for t in tols),
            "force error " + " / ".join(f"{t:g}" for t in tols), "final ratio"]
    rows: dict = {}
    for r in results["runs"]:
        rows.setdefault((f"{r['packing']}-{r['bore']}-{r['load']}", r["method"]), {})[r["tolerance"]] = r

    def cell(value, form):
        return "–" if value is None else format(value, form)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (scenario, method), by in rows.items():
        first = next(iter(by.values()))
        times = [f"{by[t]['time_s']:.3g} s" if by[t]["reached"] else f"not in {by[t]['budget_s']:g} s" for t in tols]
        lines.append("| " + " | ".join([scenario, method, *times,
                                         " / ".join(cell(by[t]["speedup_vs_baseline"], ".3g") for t in tols),
                                         " / ".join(cell(by[t]["force_error"], ".2g") for t in tols),
                                         f"{first['final_ratio']:.2e}"]) + " |")
    keys = ["solves", "factorisations", "symbolic_analyses", "solve_s", "factorisation_s", "pull_s", "push_verify_s",
            "dynamics_s", "dynamics_steps"]
    lines += ["", "| scenario | method | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 2)]
    for (scenario, method), by in rows.items():
        p = next(iter(by.values()))["profile"]
        if p:
            lines.append(f"| {scenario} | {method} | " + " | ".join(cell(p[k], ".4g") for k in keys) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    raise SystemExit(main())
