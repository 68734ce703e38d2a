"""``make bench-accel`` (``python3 -m orchestrator bench-accel``): the equilibrium accelerator against tuned pure-LIGGGHTS relaxation.

For each size N a ``compress`` packing (cases/compress.toml, tube lengthened to hold N
balls) is prepared once by LIGGGHTS alone: fill, settle, the piston moved on at 0.5 m/s
(2 m/s while it carries under 1 % of PRE_FORCE) until it carries PRE_FORCE while
moving, a settle, then pushed on (by steps doubling
from PRE_STEP up to COMPACT_STEP while it touches no ball, then towards 1.2 PRE_FORCE
on the measured column stiffness, PRE_STEP … 20 PRE_STEP, back out if it passes
2 PRE_FORCE) until it carries PRE_FORCE to 2 PRE_FORCE at rest, then relaxed to PRE_RATIO.
Its centres are cached in runs/bench-accel/state-N.npz. Every method then
starts from them in a fresh LIGGGHTS: same centres, at rest, no contact history, the
piston pushed further in by INCREMENT × the mean pair overlap. All methods of one N run
one after the other in this process (the machine is shared: compare within a run).

Methods: ``liggghts`` (damped dynamics; its damping is the fastest of a sweep run at
the same N), ``eq3.2`` and ``eq3.1`` (the accelerator on the paper's linearised
network, with that same damping in its dynamics phases), ``eq3.2-exact`` (exact pair
geometry first), and at the middle N ``eq3.2-cg`` (block-Jacobi CG in place of the
MUMPS factorisation) and ``eq3.2-superlu`` (scipy's SuperLU in its place).
Time: LIGGGHTS stepping only for the baseline (its ratio checks are not counted), the
whole wall time for the accelerator, each to the point from which the ratio stays at or
below the tolerance. Ratio: :func:`orchestrator.accelerator.static_ratio`.
Force error: relative L2 difference of the pair normal forces, and of the piston force,
from the state with the lowest ratio reached at that N by any method (named).
Units: SI.
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import resource
import time
import tomllib
from pathlib import Path

import numpy as np

from orchestrator.accelerator import Accelerator, static_ratio
from orchestrator.case import parse_case
from orchestrator.output import write_json
from orchestrator.scenes.compress import CompressScene

ROOT = Path(__file__).resolve().parent.parent.parent
BASE_CASE = ROOT / "cases" / "compress.toml"
OUT = ROOT / "runs" / "bench-accel"
PRE_FORCE = 200.0         # N, piston force of the prepared state
PRE_STEP = 0.05e-3        # m, piston steps while preparing
COMPACT_STEP = 2e-3       # m, piston steps while it touches no ball yet
RAMP_STEP = 0.1e-3        # m, piston travel between force readings while it moves on
APPROACH = 4.0            # speed factor while the piston carries under 1 % of PRE_FORCE
PRE_RATIO, PRE_TIME = 1e-6, 600.0   # the prepared state's ratio at rest, and the time allowed for it (s)
INCREMENT = 0.5           # piston increment, fraction of the mean pair overlap
TOLERANCES = (1e-2, 1e-3, 1e-4)
WINDOW, TRIGGER_FRACTION = 40, 0.002   # the accelerator's trigger: 40 steps, ≤ 0.2 % of contacts changed per check
MEMORY_LIMIT = 16.0      # GB, default address-space cap (the machine has 23 GB)
SWEEP = [(zeta, c) for zeta in (0.3, 0.7, 0.95) for c in (0.0, 300.0, 1000.0, 3000.0)]


def case_for(n: int, damping: float, viscous: float, mode: str = "off", linear_solver: str = "direct",
             friction: float | None = None, geometric: bool = False) -> dict:
    """cases/compress.toml with a tube long enough for ``n`` balls at its fill fraction
    (and, if given, ``friction`` for balls and walls)."""
    data = tomllib.loads(BASE_CASE.read_text())
    if friction is not None:
        data["particles"].update(friction=friction, wall_friction=friction)
    base = parse_case(data)
    d, bore = base.particles.diameter, base.tube.bore_radius
    length = n * math.pi * d ** 3 / 6 / (base.particles.fill_fraction * math.pi * bore ** 2)
    data = copy.deepcopy(data)
    data["tube"]["straight_length"] = f"{length * 1e3:.4f} mm"
    data["load"]["stroke"] = f"{0.1 * length * 1e3:.4f} mm"   # unused: prepare() moves the piston itself
    data["dem"].update(damping=damping, viscous_damping=viscous)
    data["accelerator"] = {"mode": mode, "tolerance": min(TOLERANCES), "linear_solver": linear_solver,
                           "window": WINDOW, "trigger_fraction": TRIGGER_FRACTION, "geometric": geometric}
    return data


def prepare(n: int, out: Path, say, friction: float | None = None) -> dict:
    """The cached starting state for size n: centres, piston position, ball diameter."""
    path = out / f"state-{n}{'' if friction is None else f'-mu{friction:g}'}.npz"
    if path.is_file():
        z = np.load(path)
        return {k: z[k] for k in z.files}
    say(f"preparing N = {n} (LIGGGHTS only, cached in {path})")
    data = case_for(n, 0.5, 300.0, friction=friction)
    data["load"]["piston_speed"] = "0.5 m/s"
    scene = CompressScene(parse_case(data), BASE_CASE, out / f"prepare-{n}")
    scene.initialise()
    # The piston travels to the settled top, then on at the preparation speed, its force
    # read every RAMP_STEP, until it carries PRE_FORCE while moving (a tall column is still
    # compacting under gravity; settling after each step took over an hour at 40k and had
    # reached 20 N), then settles; then on in steps until it carries PRE_FORCE at rest.
    # Until it carries 1 % of PRE_FORCE it moves APPROACH times faster, by APPROACH RAMP_STEPs
    # (the 40k column's top falls for 7 mm and then compacts for 9 mm below 2 N).
    top = scene.dem.positions()[:, 0].max() + scene.case.particles.diameter / 2
    at = scene.case.tube.straight_length
    scene.move_piston(at - top)
    at, force = top, 0.0
    speed = scene.case.load.piston_speed
    while force < PRE_FORCE:
        factor = APPROACH if force < 0.01 * PRE_FORCE else 1.0
        scene.move_piston(factor * RAMP_STEP, factor * speed)
        at -= factor * RAMP_STEP
        force = scene.piston_force(scene.measure()["walls"])
        say(f"prepare N = {n}: piston at {at * 1e3:.3f} mm, force {force:.4g} N (moving)")
    force = scene.piston_force(scene.settle("prepare", min_time=scene.case.load.relax_time)["walls"])
    say(f"prepare N = {n}: piston at {at * 1e3:.3f} mm, force {force:.4g} N (settled)")
    stiffness, step, touched = None, PRE_STEP / 2, False
    while not PRE_FORCE <= force <= 2 * PRE_FORCE:
        touching = force > 1e-6 * PRE_FORCE
        touched |= touching
        if not touching:
            # Not touching yet: a tall column is still compacting under gravity, which
            # settling would wait out; the piston compacts it from the top instead, in
            # steps that double (a short column is compact already: a long first step
            # rammed a 2k column to 24 times PRE_FORCE). Backed out past the contact,
            # it goes back in by PRE_STEP.
            step = PRE_STEP if touched else min(2 * step, COMPACT_STEP)
        elif stiffness is None or stiffness <= 0:
            step = PRE_STEP if force < PRE_FORCE else -PRE_STEP
        else:
            # On the column's measured stiffness to 1.2 PRE_FORCE, PRE_STEP to 20 PRE_STEP
            # either way (a long column is soft: fixed steps would take a hundred settles;
            # aiming at PRE_FORCE itself would approach it only asymptotically).
            aim = (1.2 * PRE_FORCE - force) / stiffness
            step = math.copysign(min(max(abs(aim), PRE_STEP), 20 * PRE_STEP), aim)
        before = force
        scene.move_piston(step)
        at -= step
        state = scene.measure() if not touching else scene.settle("prepare", min_time=scene.case.load.relax_time)
        force = scene.piston_force(state["walls"])
        stiffness = (force - before) / step if touching else None
        say(f"prepare N = {n}: piston at {at * 1e3:.3f} mm, force {force:.4g} N")
    # Then relaxed by LIGGGHTS to PRE_RATIO at rest, so that the increment is the only load.
    ratio, t = static_ratio(scene.dem)[0], time.perf_counter()
    while ratio > PRE_RATIO and time.perf_counter() - t < PRE_TIME:
        scene.dem.run(500)
        ratio = static_ratio(scene.dem)[0]
    say(f"prepare N = {n}: relaxed to ratio {ratio:.2e} at rest")
    state = {"x": scene.dem.positions(), "piston_at": np.array(at), "ratio": np.array(ratio),
             "diameter": np.array(scene.case.particles.diameter)}
    scene.close()
    np.savez(path, **state)
    return state


class Run:
    """One method from the prepared state: a trace of (time, ratio) and, per tolerance, a
    snapshot when the ratio crossed it for the last time (from then on it stayed below;
    the ratio is not monotone, so a first crossing is not yet a relaxed state)."""

    def __init__(self, n: int, method: str, state: dict, damping: float, viscous: float, out: Path,
                 mode: str = "off", linear_solver: str = "direct", friction: float | None = None,
                 geometric: bool = False):
        self.n, self.method = n, method
        self.scene = CompressScene(parse_case(case_for(n, damping, viscous, mode, linear_solver, friction, geometric)),
                                   BASE_CASE, out / f"{method}-{n}")
        self.scene.start_from(state["x"], float(state["diameter"]), float(state["piston_at"]))
        ratio, _, pairs, walls = static_ratio(self.scene.dem)
        self.mean_overlap = float(pairs.overlap.mean())
        self.increment = INCREMENT * self.mean_overlap
        self.scene.set_piston(float(state["piston_at"]) - self.increment)
        self.trace: list[tuple[float, float]] = []
        self.snapshots: dict[float, dict] = {}
        self.final: dict | None = None

    def snapshot(self, pairs, walls) -> dict:
        keys = np.stack([np.minimum(pairs.i, pairs.j), np.maximum(pairs.i, pairs.j)], 1)
        return {"keys": keys, "fn": np.linalg.norm(pairs.force_normal, axis=1),
                "piston": float(self.scene.piston_force(walls))}

    def observe(self, t: float, ratio: float, pairs, walls):
        self.trace.append((t, ratio))
        for tol in TOLERANCES:
            if ratio > tol:
                self.snapshots.pop(tol, None)
            elif tol not in self.snapshots:
                self.snapshots[tol] = {"time_s": t, **self.snapshot(pairs, walls)}
        self.final = {"time_s": t, "ratio": ratio, **self.snapshot(pairs, walls)}

    def relax_liggghts(self, budget: float, check: int):
        dem = self.scene.dem
        start = dem.run_time
        ratio, _, pairs, walls = static_ratio(dem)
        self.observe(0.0, ratio, pairs, walls)
        while ratio > min(TOLERANCES) and dem.run_time - start < budget:
            dem.run(check)
            ratio, _, pairs, walls = static_ratio(dem)
            self.observe(dem.run_time - start, ratio, pairs, walls)

    def relax_accelerated(self, budget: float):
        acc: Accelerator = self.scene.accelerator
        t0 = time.perf_counter()
        ratio, _, pairs, walls = static_ratio(self.scene.dem)
        self.observe(0.0, ratio, pairs, walls)

        def observer(row, pairs, walls):
            if not row["reverted"] and math.isfinite(row["ratio_after"]):
                self.observe(time.perf_counter() - t0, row["ratio_after"], pairs, walls)

        acc.observer = observer
        acc.relax(10 ** 9, label=f"{self.method} N={self.n}", max_time=budget)
        self.stages = acc.stages

    def close(self):
        self.scene.close()


def force_error(a: dict, ref: dict) -> tuple[float, float]:
    """(relative L2 error of pair normal forces over the union of contacts, relative piston force error)."""
    def by_pair(s):
        return {tuple(k): f for k, f in zip(s["keys"].tolist(), s["fn"])}
    ta, tr = by_pair(a), by_pair(ref)
    keys = set(ta) | set(tr)
    da = np.array([ta.get(k, 0.0) for k in keys])
    dr = np.array([tr.get(k, 0.0) for k in keys])
    return float(np.linalg.norm(da - dr) / np.linalg.norm(dr)), abs(a["piston"] - ref["piston"]) / abs(ref["piston"])


def sweep(n: int, state: dict, budget: float, out: Path, say, friction) -> tuple[float, float, list]:
    """Damping sweep for the baseline; returns (zeta, c, records), fastest to the tightest tolerance reached."""
    records = []
    for zeta, c in SWEEP:
        run = Run(n, f"sweep-z{zeta}-c{c:g}", state, zeta, c, out / "sweep", friction=friction)
        run.relax_liggghts(budget, check=100)
        run.close()
        reached = {tol: run.snapshots[tol]["time_s"] for tol in TOLERANCES if tol in run.snapshots}
        records.append({"damping": zeta, "viscous_damping": c, "time_to": reached, "final_ratio": run.final["ratio"]})
        say(f"sweep N={n} damping {zeta} viscous {c:g}/s: final ratio {run.final['ratio']:.2e}, "
            f"reached {', '.join(f'{t:g} in {s:.1f} s' for t, s in reached.items()) or 'none'}")

    def score(r):
        # The tightest tolerance reached, then the time to it to 0.1 s, then the final
        # ratio (a tolerance met at the start is met within 0.1 s by every setting).
        for tol in sorted(TOLERANCES):
            if tol in r["time_to"]:
                return (sorted(TOLERANCES).index(tol), round(r["time_to"][tol], 1), r["final_ratio"])
        return (len(TOLERANCES), 0.0, r["final_ratio"])
    best = min(records, key=score)
    return best["damping"], best["viscous_damping"], records


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator bench-accel", description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 10000, 40000])
    ap.add_argument("--budget", type=float, default=120.0, help="wall-time limit per method and size (s)")
    ap.add_argument("--sweep-budget", type=float, default=30.0, help="limit per sweep setting (s)")
    ap.add_argument("--frictional-sizes", type=int, nargs="*", default=None,
                    help="sizes with a frictional packing too (default: the two smallest of --sizes)")
    ap.add_argument("--methods", nargs="+", default=None,
                    help="run only these methods (liggghts, eq3.2, eq3.2-exact, eq3.1, eq3.2-cg, eq3.2-superlu)")
    ap.add_argument("--memory-limit", type=float, default=MEMORY_LIMIT,
                    help="address-space cap of this process (GB): a factorisation beyond it fails with MUMPS' "
                         "out-of-memory code, reported in the stage, instead of the kernel killing the run")
    ap.add_argument("--out", type=Path, default=OUT)
    ap.add_argument("--table", action="store_true",
                    help="only print the table of OUT/results.json (as the run writes it to OUT/table.md)")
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

    results = {"definition": {"ratio": "mean |net force| / mean |contact force| at rest (YADE unbalancedForce)",
                              "increment": f"piston pushed in by {INCREMENT} x mean pair overlap",
                              "time": "baseline: LIGGGHTS stepping only; accelerator: whole wall time",
                              "force_error": "relative L2 difference of pair normal forces from the reference state"},
               "runs": [], "sweep": [], "baseline": {}, "profiles": [], "sizes": {}}
    # The damping sweep runs at every size: the best setting at 2k (0.95 of critical)
    # went unstable at 10k in an earlier run.
    baseline = {}
    for n in a.sizes:
        zeta, c, records = sweep(n, prepare(n, out, say, 0.0), a.sweep_budget, out, say, 0.0)
        baseline[n] = (zeta, c)
        results["sweep"] += [{"n_particles": n, **r} for r in records]
        results["baseline"][str(n)] = {"damping": zeta, "viscous_damping": c}
        say(f"baseline N={n}: damping {zeta}, viscous {c:g}/s")
    middle = sorted(a.sizes)[len(a.sizes) // 2]
    for family, friction, sizes in families(a.sizes, a.frictional_sizes):
        for n in sizes:
            state = prepare(n, out, say, friction)
            methods = [("liggghts", "off", "direct", False), ("eq3.2", "eq3.2", "direct", False),
                       ("eq3.2-exact", "eq3.2", "direct", True)]
            methods += [("eq3.1", "eq3.1", "direct", False)] if friction is None else []
            methods += [("eq3.2-cg", "eq3.2", "cg", False), ("eq3.2-superlu", "eq3.2", "superlu", False)] \
                if n == middle and friction is not None else []
            methods = [m for m in methods if a.methods is None or m[0] in a.methods]
            runs = []
            zeta, c = baseline[n]
            for method, mode, solver, geometric in methods:
                run = Run(n, method, state, zeta, c, out / family, mode, solver, friction, geometric)
                say(f"{family} N={n} {method}: mean overlap {run.mean_overlap:.3e} m, "
                    f"piston increment {run.increment:.3e} m")
                if mode == "off":
                    run.relax_liggghts(a.budget, check=max(50, 200000 // n))
                else:
                    run.relax_accelerated(a.budget)
                    results["profiles"].append({"family": family, **profile(n, method, run.stages)})
                run.close()
                runs.append(run)
                say(f"{family} N={n} {method}: final ratio {run.final['ratio']:.3e} after {run.final['time_s']:.1f} s")
            record(results, family, n, runs, a.budget)
            write_json(out / "results.json", results)
    from orchestrator.plots import plot_bench
    plot_bench(results, out)
    text = table(results)
    (out / "table.md").write_text(text)
    say(text)
    say(f"wrote {out / 'results.json'}, {out / 'table.md'} and plots")
    return 0


def families(sizes: list[int], frictional: list[int] | None = None) -> list[tuple[str, float | None, list[int]]]:
    """Frictionless packings at every size (the centres are the whole state); the shipped
    friction (0.05) at the two smallest sizes, or at ``frictional`` (the contact history
    is not carried over: every method starts without it)."""
    return [("frictionless", 0.0, sizes), ("frictional", None, sorted(sizes)[:2] if frictional is None else frictional)]


def record(results: dict, family: str, n: int, runs: list[Run], budget: float):
    """One record per method and tolerance, against the liggghts run of the same packing."""
    reference = min(runs, key=lambda r: r.final["ratio"])
    base = next(r for r in runs if r.method == "liggghts")
    results["sizes"][f"{family} {n}"] = {"reference": reference.method, "reference_ratio": reference.final["ratio"],
                                         "mean_overlap_m": base.mean_overlap, "increment_m": base.increment,
                                         "traces": {r.method: r.trace for r in runs}}
    for run in runs:
        for tol in TOLERANCES:
            snap = run.snapshots.get(tol)
            err = force_error(snap, reference.final) if snap else (None, None)
            base_t = base.snapshots.get(tol, {}).get("time_s")
            results["runs"].append({
                "family": family, "n_particles": n, "method": run.method, "tolerance": tol,
                "reached": snap is not None, "time_s": snap["time_s"] if snap else None,
                "speedup_vs_baseline": (base_t / snap["time_s"]) if snap and base_t and snap["time_s"] > 0 else None,
                "force_error": err[0], "piston_force_error": err[1], "budget_s": budget,
                "final_ratio": run.final["ratio"]})


def table(results: dict) -> str:
    """The results as a Markdown table: per packing and method, the time to each
    tolerance (or "not in B s"), its speedup against the baseline, the force error there,
    the final ratio; then the accelerator's profile."""
    tols = sorted({r["tolerance"] for r in results["runs"]}, reverse=True)
    head = ["packing", "method", *(f"time to {t:g}" for t in tols), "speedup " + " / ".join(f"{t:g}" for t in tols),
            "force error " + " / ".join(f"{t:g}" for t in tols), "final ratio"]
    rows = {}
    for r in results["runs"]:
        rows.setdefault((r["family"], r["n_particles"], r["method"]), {})[r["tolerance"]] = r

    def cell(value, form):
        return "–" if value is None else format(value, form)
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for (family, n, method), by in rows.items():
        first = next(iter(by.values()))
        times = [f"{by[t]['time_s']:.3g} s" if by[t]["reached"] else f"not in {by[t]['budget_s']:g} s" for t in tols]
        lines.append("| " + " | ".join([f"{family} {n}", method, *times,
                                         " / ".join(cell(by[t]["speedup_vs_baseline"], ".3g") for t in tols),
                                         " / ".join(cell(by[t]["force_error"], ".2g") for t in tols),
                                         f"{first['final_ratio']:.2e}"]) + " |")
    keys = ["solves", "reverted", "newton_iterations", "solve_s", "factorisation_s", "pull_s", "push_verify_s",
            "dynamics_s", "dynamics_steps", "factorisation_memory_mb"]
    lines += ["", "| packing | method | " + " | ".join(keys) + " |", "|" + "---|" * (len(keys) + 2)]
    for p in results["profiles"]:
        lines.append(f"| {p['family']} {p['n_particles']} | {p['method']} | "
                     + " | ".join(cell(p[k], ".4g") for k in keys) + " |")
    return "\n".join(lines) + "\n"


def profile(n: int, method: str, stages: list[dict]) -> dict:
    """Where the accelerator's time went."""
    solves = [s for s in stages if s["kind"] == "solve"]
    dynamics = [s for s in stages if s["kind"] == "dynamics"]
    return {"n_particles": n, "method": method, "solves": len(solves),
            "reverted": sum(s["reverted"] for s in solves),
            "solve_s": sum(s["solve_time_s"] for s in solves),
            "factorisation_s": sum(s["factor_time_s"] for s in solves),
            "factorisation_memory_mb": max((s["factor_memory_mb"] for s in solves), default=0),
            "pull_s": sum(s["pull_time_s"] for s in solves),
            "push_verify_s": sum(s["verify_time_s"] for s in solves),
            "pull_push_verify_s": sum(s["wall_time_s"] - s["solve_time_s"] for s in solves),
            "dynamics_s": sum(s["wall_time_s"] for s in dynamics),
            "dynamics_steps": sum(s["steps"] for s in dynamics),
            "newton_iterations": sum(s["newton_iterations"] for s in solves)}


if __name__ == "__main__":
    raise SystemExit(main())
