"""``python3 -m orchestrator filler-study stiffness|scheme``: the elbow with a filler as
stiff as real balls, and what the strongly coupled increment's own settings do to it.

``stiffness``: cases/elbow-small.toml (24 mm in 12 increments, half model) strongly
coupled, with kn = kt = 2e5, 2e6, 2e7 N/m and the material's stiffness (:data:`MATERIAL`:
Hertz linearised at the bed's operating pressure, 5.5e6 N/m for these 2 mm balls), and
at 2e7 also staggered, the scheme that fails there. Per run: completed or why it
stopped, the forming force, the largest ovality and the wrinkle measure at the end, the
FEM solves per increment and the increments whose interface converged, the largest
|energy residual|. Writes DIR/results.json and DIR/stiffness.png (force and ovality
against kn; force against stroke).

``scheme``: the same case cut to 6 mm in 3 increments at the material's stiffness: the
coupling's tolerances × 0.5 (with the solves per increment raised to 20) and × 2, and the
increment halved, each against the defaults; passes where every run completed and moved
the forming force by at most 2 % and the largest ovality by at most 0.5 points
(:data:`TARGETS`). Writes DIR/results.json.

Each run is an ordinary ``orchestrator run`` in DIR/<label>/ with a time limit; a run
already finished there from the same case text is reused, so a stopped study resumes.
Units: SI in the files, N, mm and % where named.
"""
from __future__ import annotations

import tomllib
from pathlib import Path

from orchestrator.case import CaseError, dump_case
from orchestrator.output import read_history, write_json
from orchestrator.studies.extremes import BASE, folder_name, measures
from orchestrator.studies.runner import check_all, finished, run_case
from orchestrator.studies.tradeoff import with_settings

# Cast-iron balls (E 150 GPa, nu 0.26: grey to nodular iron) at the filler pressure
# the elbow's bed carries (1-3.4 MPa measured, docs/model.md): Hertz linearised there.
MATERIAL = {"particles.kn": None, "particles.kt": None, "particles.youngs_modulus": "150 GPa",
            "particles.poisson_ratio": 0.26, "particles.operating_pressure": "2 MPa"}
STRONG = {"coupling.scheme": "strong"}
SHORT = {"load.stroke": "6 mm", "load.increments": 3}
TARGETS = {"force": 0.02, "ovality": 0.005}     # relative; absolute (0.5 points)
TIME_LIMIT = 3600.0      # s per run
OUT = {"stiffness": "runs/kn-sweep", "scheme": "runs/scheme-independence"}    # default folders


def _stiffness(kn: float) -> dict:
    return {"particles.kn": f"{kn:g} N/m", "particles.kt": f"{kn:g} N/m"}


def stiffness_plan() -> list[tuple[str, dict]]:
    """(label, settings) of the stiffness study, the material's first."""
    runs = [("material", {**MATERIAL, **STRONG})]
    runs += [(f"kn={kn:.0e}".replace("e+0", "e"), {**_stiffness(kn), **STRONG}) for kn in (2e5, 2e6, 2e7)]
    return runs + [("kn=2e7,staggered", {**_stiffness(2e7), "coupling.scheme": "staggered"})]


def scheme_plan() -> list[tuple[str, dict]]:
    """(label, settings) of the scheme study, the defaults first."""
    base = {**MATERIAL, **STRONG, **SHORT}
    return [("defaults", base),
            ("tolerances x0.5", {**base, "coupling.force_tolerance": 0.005,
                                 "coupling.displacement_tolerance": 5e-4, "coupling.max_iterations": 20}),
            ("tolerances x2", {**base, "coupling.force_tolerance": 0.02, "coupling.displacement_tolerance": 2e-3}),
            ("increment halved", {**base, "load.increments": 6})]


def _curves(folder: Path) -> dict:
    """Per increment: stroke (mm), forming force (N), largest ovality, FEM solves, converged."""
    if not (folder / "history.h5").is_file():
        return {}
    h = read_history(folder / "history.h5")
    if "piston_force" not in h:
        return {}
    out = {"stroke_mm": (h["stroke"] * 1e3).tolist(), "force_N": h["piston_force"].tolist(),
           "max_ovality": h["max_ovality"].tolist()}
    if "interface_iterations" in h:
        out.update(solves=h["interface_iterations"].astype(int).tolist(),
                   converged=h["interface_converged"].astype(bool).tolist(),
                   force_mismatch=h["interface_force_mismatch"].tolist())
    return out


def run_plan(plan: list[tuple[str, dict]], base: dict, out: Path, time_limit: float, say=print) -> list[dict]:
    """Every run of the plan on ``base`` (a case dict), one after another; the rows."""
    texts = [(label, settings, dump_case(with_settings(base, settings))) for label, settings in plan]
    cases = check_all([(label, text) for label, _, text in texts])
    rows = []
    for k, ((label, settings, text), case) in enumerate(zip(texts, cases), 1):
        folder = out / folder_name(label)
        say(f"[{k}/{len(texts)}] {label}: output in {folder / 'run.log'}")
        result = finished(folder, text) or run_case(folder, text, time_limit)
        row = {"label": label, "settings": settings, "run": str(folder), "elapsed_s": result["elapsed_s"],
               "kn": case.contact_model.kn, **measures(folder, tomllib.loads(text)), **_curves(folder)}
        row["completed"] = result["exit_code"] == 0 and str(row.get("status")).startswith("completed")
        row["cause"] = None if row["completed"] else result["cause"]
        if row.get("max_ovality"):
            row["final_max_ovality"] = row["max_ovality"][-1]
        rows.append(row)
        say(f"[{k}/{len(texts)}] {label}: {row.get('status') or 'stopped'}"
            + ("" if row["completed"] else f" ({row['cause']})") + f", {result['elapsed_s']:.0f} s")
    return rows


def scheme_verdict(rows: list[dict]) -> dict:
    """Each run's change of the forming force (relative) and of the largest ovality
    (absolute) against the first row's, and whether all are within :data:`TARGETS`."""
    ref = rows[0]
    changes, ok = [], all(r["completed"] for r in rows)
    for r in rows[1:]:
        if not r["completed"] or not ref["completed"]:
            changes.append({"label": r["label"], "force": None, "ovality": None})
            continue
        df = r["forming_force_N"] / ref["forming_force_N"] - 1
        do = r["final_max_ovality"] - ref["final_max_ovality"]
        ok &= abs(df) <= TARGETS["force"] and abs(do) <= TARGETS["ovality"]
        changes.append({"label": r["label"], "force": df, "ovality": do})
    return {"targets": TARGETS, "changes": changes, "passed": bool(ok)}


def _line(r: dict) -> str:
    head = f"{r['label']:>18}: kn {r['kn']:.3g} N/m, {r.get('status') or 'stopped: ' + str(r['cause'])}"
    if "force_N" not in r:
        return head
    solves = r.get("solves")
    return (head + f"; {r['stroke_mm'][-1]:.3g} mm, force {r['forming_force_N']:.0f} N, largest ovality "
            f"{100 * r['final_max_ovality']:.2f} %, wrinkle {r['wrinkle_mm']:.3f} mm, energy "
            f"{100 * r['energy_residual']:.2f} %"
            + ("" if solves is None else f", FEM solves per increment {min(solves)}-{max(solves)}, "
                                         f"{sum(r['converged'])}/{len(solves)} converged")
            + f", {r['elapsed_s']:.0f} s")


def study(name: str, out: Path, time_limit: float = TIME_LIMIT, only: list[str] | None = None, say=print) -> dict:
    """Run the study ``name`` ("stiffness" or "scheme") into ``out``, or of its runs those
    labelled ``only``; its results (also written to out/results.json, and for
    "stiffness" the plot out/stiffness.png)."""
    base = tomllib.loads(BASE.read_text())
    plan = stiffness_plan() if name == "stiffness" else scheme_plan()
    unknown = sorted(set(only or []) - {label for label, _ in plan})
    if unknown:
        raise CaseError([f"filler-study {name}: no run {u!r} (runs: {', '.join(label for label, _ in plan)})"
                         for u in unknown])
    rows = run_plan([(label, s) for label, s in plan if not only or label in only], base, out, time_limit, say)
    results = {"study": name, "base": str(BASE), "runs": rows}
    for r in rows:
        say(_line(r))
    if name == "scheme":
        if rows[0]["label"] == "defaults":      # the verdict needs the defaults' run
            results["verdict"] = verdict = scheme_verdict(rows)
            for c in verdict["changes"]:
                say(f"{c['label']:>18}: " + ("not comparable (a run did not complete)" if c["force"] is None else
                                             f"forming force {100 * c['force']:+.2f} %, largest ovality "
                                             f"{100 * c['ovality']:+.3f} points"))
            say(f"scheme independence (force within {100 * TARGETS['force']:g} %, ovality within "
                f"{100 * TARGETS['ovality']:g} points): {'passed' if verdict['passed'] else 'NOT passed'}")
    else:
        from orchestrator.plots import plot_stiffness
        plot_stiffness(rows, out / "stiffness.png")
        say(f"wrote {out / 'stiffness.png'}")
    write_json(out / "results.json", results)
    say(f"wrote {out / 'results.json'}")
    return results

