"""``make bench-accel``: the equilibrium accelerator against tuned pure-LIGGGHTS relaxation.

For each size N a ``compress`` packing (cases/compress.toml, tube lengthened to hold N
balls) is prepared once by LIGGGHTS alone: fill, settle, one piston stroke of
PRE_STROKE. Its centres are cached in runs/bench-accel/state-N.npz. Every method then
starts from them in a fresh LIGGGHTS: same centres, at rest, no contact history, the
piston pushed further in by INCREMENT × the mean pair overlap. All methods of one N run
one after the other in this process (the machine is shared: compare within a run).

Methods: ``liggghts`` (damped dynamics; its damping is the fastest of a sweep run at
the smallest N), ``eq3.2`` and ``eq3.1`` (the accelerator, with that same damping in its
dynamics phases), and at the middle N ``eq3.2-cg`` (CG in place of the factorisation).
Time: LIGGGHTS stepping only for the baseline (its ratio checks are not counted), the
whole wall time for the accelerator. Ratio: :func:`orchestrator.accelerator.static_ratio`.
Force error: relative L2 difference of the pair normal forces, and of the piston force,
from the state with the lowest ratio reached at that N by any method (named).
Units: SI.
"""
from __future__ import annotations

import argparse
import copy
import math
import time
import tomllib
from pathlib import Path

import numpy as np

from orchestrator.accelerator import Accelerator, static_ratio
from orchestrator.case import parse_case
from orchestrator.output import write_json
from orchestrator.scenes import DemScene

ROOT = Path(__file__).resolve().parent.parent
BASE_CASE = ROOT / "cases" / "compress.toml"
OUT = ROOT / "runs" / "bench-accel"
PRE_STROKE = 0.2e-3       # m, the prepared state's piston stroke
INCREMENT = 0.5           # piston increment, fraction of the mean pair overlap
TOLERANCES = (1e-2, 1e-3, 1e-4)
SWEEP = [(zeta, c) for zeta in (0.3, 0.7, 0.95) for c in (0.0, 300.0, 1000.0, 3000.0)]


def case_for(n: int, damping: float, viscous: float, mode: str = "off", linear_solver: str = "direct") -> dict:
    """cases/compress.toml with a tube long enough for ``n`` balls at its fill fraction."""
    data = tomllib.loads(BASE_CASE.read_text())
    p, tube = data["particles"], data["tube"]
    d = 1.58e-3
    bore = float(tube["outer_diameter"].split()[0]) * 1e-3 / 2 - float(tube["wall_thickness"].split()[0]) * 1e-3
    length = n * math.pi * d ** 3 / 6 / (p["fill_fraction"] * math.pi * bore ** 2)
    data = copy.deepcopy(data)
    data["tube"]["straight_length"] = f"{length * 1e3:.4f} mm"
    data["load"].update(stroke=f"{PRE_STROKE * 1e3} mm", increments=1)
    data["dem"].update(damping=damping, viscous_damping=viscous)
    data["accelerator"] = {"mode": mode, "tolerance": min(TOLERANCES), "linear_solver": linear_solver}
    return data


def prepare(n: int, out: Path, say) -> dict:
    """The cached starting state for size n: centres, piston position, ball diameter."""
    path = out / f"state-{n}.npz"
    if path.is_file():
        z = np.load(path)
        return {k: z[k] for k in z.files}
    say(f"preparing N = {n} (LIGGGHTS only, cached in {path})")
    data = case_for(n, 0.5, 300.0)
    scene = DemScene(parse_case(data), BASE_CASE, out / f"prepare-{n}")
    scene.initialise()
    scene.solve_increments()
    x = scene.dem.positions()
    length = scene.case.tube.straight_length
    state = {"x": x, "piston_at": np.array(length - PRE_STROKE), "diameter": np.array(scene.case.particles.diameter)}
    scene.dem.lmp.close()
    np.savez(path, **state)
    return state


class Run:
    """One method from the prepared state: a trace of (time, ratio) and snapshots at crossings."""

    def __init__(self, n: int, method: str, state: dict, damping: float, viscous: float, out: Path,
                 mode: str = "off", linear_solver: str = "direct"):
        self.n, self.method = n, method
        self.scene = DemScene(parse_case(case_for(n, damping, viscous, mode, linear_solver)), BASE_CASE,
                              out / f"{method}-{n}")
        self.scene.open(float(state["piston_at"]))
        self.scene.place(state["x"], float(state["diameter"]))
        ratio, _, pairs, walls = static_ratio(self.scene.dem)
        self.mean_overlap = float(pairs.overlap.mean())
        self.increment = INCREMENT * self.mean_overlap
        self.scene.dem.swap_mesh("piston", self._piston_stl(float(state["piston_at"]) - self.increment))
        self.trace: list[tuple[float, float]] = []
        self.snapshots: dict[float, dict] = {}
        self.final: dict | None = None

    def _piston_stl(self, at: float) -> Path:
        from meshes.tube import disc
        path = self.scene.out / "wall_piston_moved.stl"
        disc(self.scene.case.tube.bore_radius, [at, 0, 0], [-1, 0, 0], self.scene.case.tube.wall_segments).write_stl(path)
        return path

    def snapshot(self, pairs, walls) -> dict:
        keys = np.stack([np.minimum(pairs.i, pairs.j), np.maximum(pairs.i, pairs.j)], 1)
        return {"keys": keys, "fn": np.linalg.norm(pairs.force_normal, axis=1),
                "piston": float(self.scene.dem.wall_force("piston", walls)[0])}

    def observe(self, t: float, ratio: float, pairs, walls):
        self.trace.append((t, ratio))
        for tol in TOLERANCES:
            if ratio <= tol and tol not in self.snapshots:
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
        self.scene.dem.lmp.close()


def force_error(a: dict, ref: dict) -> tuple[float, float]:
    """(relative L2 error of pair normal forces over the union of contacts, relative piston force error)."""
    def table(s):
        return {tuple(k): f for k, f in zip(s["keys"].tolist(), s["fn"])}
    ta, tr = table(a), table(ref)
    keys = set(ta) | set(tr)
    da = np.array([ta.get(k, 0.0) for k in keys])
    dr = np.array([tr.get(k, 0.0) for k in keys])
    return float(np.linalg.norm(da - dr) / np.linalg.norm(dr)), abs(a["piston"] - ref["piston"]) / abs(ref["piston"])


def sweep(n: int, state: dict, budget: float, out: Path, say) -> tuple[float, float, list]:
    """Damping sweep for the baseline; returns (zeta, c, records), fastest to the tightest tolerance reached."""
    records = []
    for zeta, c in SWEEP:
        run = Run(n, f"sweep-z{zeta}-c{c:g}", state, zeta, c, out)
        run.relax_liggghts(budget, check=100)
        run.close()
        reached = {tol: run.snapshots[tol]["time_s"] for tol in TOLERANCES if tol in run.snapshots}
        records.append({"damping": zeta, "viscous_damping": c, "time_to": reached, "final_ratio": run.final["ratio"]})
        say(f"sweep N={n} damping {zeta} viscous {c:g}/s: final ratio {run.final['ratio']:.2e}, "
            f"reached {', '.join(f'{t:g} in {s:.1f} s' for t, s in reached.items()) or 'none'}")

    def score(r):
        for tol in sorted(TOLERANCES):
            if tol in r["time_to"]:
                return (sorted(TOLERANCES).index(tol), r["time_to"][tol])
        return (len(TOLERANCES), r["final_ratio"])
    best = min(records, key=score)
    return best["damping"], best["viscous_damping"], records


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator.bench", description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[2000, 10000, 40000])
    ap.add_argument("--budget", type=float, default=120.0, help="wall-time limit per method and size (s)")
    ap.add_argument("--sweep-budget", type=float, default=60.0, help="limit per sweep setting (s)")
    ap.add_argument("--out", type=Path, default=OUT)
    a = ap.parse_args(argv)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)

    def say(text):
        print(text, flush=True)

    results = {"definition": {"ratio": "mean |net force| / mean |contact force| at rest (YADE unbalancedForce)",
                              "increment": f"piston pushed in by {INCREMENT} x mean pair overlap",
                              "time": "baseline: LIGGGHTS stepping only; accelerator: whole wall time",
                              "force_error": "relative L2 difference of pair normal forces from the reference state"},
               "runs": [], "sweep": [], "profiles": [], "sizes": {}}
    states = {n: prepare(n, out, say) for n in a.sizes}
    zeta, c, results["sweep"] = sweep(min(a.sizes), states[min(a.sizes)], a.sweep_budget, out, say)
    results["baseline"] = {"damping": zeta, "viscous_damping": c, "chosen_at_n": min(a.sizes)}
    say(f"baseline: damping {zeta}, viscous {c:g}/s")
    middle = sorted(a.sizes)[len(a.sizes) // 2]
    for n in a.sizes:
        methods = [("liggghts", "off", "direct"), ("eq3.2", "eq3.2", "direct"), ("eq3.1", "eq3.1", "direct")]
        if n == middle:
            methods.append(("eq3.2-cg", "eq3.2", "cg"))
        runs = []
        for method, mode, solver in methods:
            run = Run(n, method, states[n], zeta, c, out, mode, solver)
            say(f"N={n} {method}: mean overlap {run.mean_overlap:.3e} m, piston increment {run.increment:.3e} m")
            if mode == "off":
                run.relax_liggghts(a.budget, check=max(50, 200000 // n))
            else:
                run.relax_accelerated(a.budget)
                results["profiles"].append(profile(n, method, run.stages))
            run.close()
            runs.append(run)
            say(f"N={n} {method}: final ratio {run.final['ratio']:.3e} after {run.final['time_s']:.1f} s")
        reference = min(runs, key=lambda r: r.final["ratio"])
        base = next(r for r in runs if r.method == "liggghts")
        results["sizes"][str(n)] = {"reference": reference.method, "reference_ratio": reference.final["ratio"],
                                    "mean_overlap_m": base.mean_overlap, "increment_m": base.increment,
                                    "traces": {r.method: r.trace for r in runs}}
        for run in runs:
            for tol in TOLERANCES:
                snap = run.snapshots.get(tol)
                err = force_error(snap, reference.final) if snap else (None, None)
                base_t = base.snapshots.get(tol, {}).get("time_s")
                results["runs"].append({
                    "n_particles": n, "method": run.method, "tolerance": tol, "reached": snap is not None,
                    "time_s": snap["time_s"] if snap else None,
                    "speedup_vs_baseline": (base_t / snap["time_s"]) if snap and base_t and snap["time_s"] > 0 else None,
                    "force_error": err[0], "piston_force_error": err[1],
                    "budget_s": a.budget, "final_ratio": run.final["ratio"]})
        write_json(out / "results.json", results)
    from orchestrator.plots import plot_bench
    plot_bench(results, out)
    say(f"wrote {out / 'results.json'} and plots")
    return 0


def profile(n: int, method: str, stages: list[dict]) -> dict:
    """Where the accelerator's time went."""
    solves = [s for s in stages if s["kind"] == "solve"]
    dynamics = [s for s in stages if s["kind"] == "dynamics"]
    return {"n_particles": n, "method": method, "solves": len(solves),
            "reverted": sum(s["reverted"] for s in solves),
            "solve_s": sum(s["solve_time_s"] for s in solves),
            "pull_push_verify_s": sum(s["wall_time_s"] - s["solve_time_s"] for s in solves),
            "dynamics_s": sum(s["wall_time_s"] for s in dynamics),
            "dynamics_steps": sum(s["steps"] for s in dynamics),
            "newton_iterations": sum(s["newton_iterations"] for s in solves)}


if __name__ == "__main__":
    raise SystemExit(main())
