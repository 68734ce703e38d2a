"""``python3 -m orchestrator tradeoff CASE --vary KEY VALUE... [--vary ...] [--set KEY VALUE]``: the
speed/accuracy trade.

Each ``--set`` changes a setting of the case in every run (e.g. a shorter stroke). Each
``--vary`` names a case setting (``section.key``) and its values, the finest first (e.g.
``--vary load.increments 8 4 2``). The sweep runs, one after another:

- the reference: every varied setting at its finest value;
- one setting at a time at each of its other values, the rest at their finest;
- every setting at its coarsest (last) value.

For each run it records the wall time and the error against the reference: of the
forming (piston) force at full stroke (relative) and of the final shape (the elbow's
largest ovality, absolute; the bulge's mean radial wall displacement, relative). It
writes DIR/table.json, DIR/tradeoff.png (wall time against each error, the Pareto front
joined) and prints the table. Each run is an ordinary ``orchestrator run`` in
DIR/<label>/ (:mod:`orchestrator.studies.runner`); a run already finished there from the
same case text is reused, so a stopped sweep resumes where it stopped. Units: SI in the files, s and N in the table.
"""
from __future__ import annotations

import copy
import json
import tomllib
from pathlib import Path

import numpy as np

from orchestrator.case import CaseError, dump_case
from orchestrator.output import read_history, write_json
from orchestrator.studies.runner import check_all, finished, run_case

REFERENCE, COARSEST = "reference", "coarsest"


def with_settings(case: dict, settings: dict[str, object]) -> dict:
    """A copy of the case dict with ``section.key`` settings replaced (None: removed)."""
    out = copy.deepcopy(case)
    for name, value in settings.items():
        section, _, key = name.rpartition(".")
        if not section or not key:
            raise CaseError([f"--vary {name}: name a setting as section.key, e.g. load.increments"])
        if value is None:
            out.get(section, {}).pop(key, None)
        else:
            out.setdefault(section, {})[key] = value
    return out


def plan(sweeps: dict[str, list]) -> list[tuple[str, dict[str, object]]]:
    """(label, settings) of every run: the reference, one setting at a time, the coarsest."""
    finest = {name: values[0] for name, values in sweeps.items()}
    runs = [(REFERENCE, finest)]
    for name, values in sweeps.items():
        for v in values[1:]:
            runs.append((f"{name}={v}".replace(" ", ""), {**finest, name: v}))
    coarsest = {name: values[-1] for name, values in sweeps.items()}
    if any(len(v) > 1 for v in sweeps.values()) and len(sweeps) > 1:
        runs.append((COARSEST, coarsest))
    return runs


def shape_of(summary: dict) -> tuple[str, float, bool] | None:
    """(name, value, whether its error is relative) of the run's final shape measure,
    None if its scene has none."""
    if "max_ovality" in summary:
        return "largest ovality", float(summary["max_ovality"]), False
    hoop = summary.get("hoop_check")
    if hoop:
        return "mean radial wall displacement", float(hoop["radial_displacement_m"]), True
    return None


def errors(reference: dict, run: dict) -> dict:
    """Force error (relative) and shape error of ``run`` against ``reference`` (rows of :func:`row`)."""
    out = {"force_error": abs(run["forming_force_N"] / reference["forming_force_N"] - 1)}
    if run["shape"] is not None and reference["shape"] is not None:
        ref = reference["shape"]
        out["shape_error"] = abs(run["shape"] - ref) / (abs(ref) if run["shape_relative"] else 1.0)
    return out


def pareto(times: np.ndarray, errs: np.ndarray) -> np.ndarray:
    """Mask of the points no other point beats in both time and error (ties kept)."""
    times, errs = np.asarray(times, float), np.asarray(errs, float)
    better = (times[None, :] <= times[:, None]) & (errs[None, :] <= errs[:, None])
    strictly = (times[None, :] < times[:, None]) | (errs[None, :] < errs[:, None])
    return ~np.any(better & strictly, axis=1)


def row(label: str, settings: dict, folder: Path) -> dict:
    """What the sweep keeps of a finished run."""
    summary = json.loads((folder / "summary.json").read_text())
    history = read_history(folder / "history.h5")
    name, shape, relative = shape_of(summary) or (None, None, None)
    return {"label": label, "settings": settings, "run": str(folder), "status": summary.get("status"),
            "wall_time_s": float(summary["wall_time_s"]),
            "forming_force_N": float(history["piston_force"][-1]),
            "shape_name": name, "shape": shape, "shape_relative": relative}


def sweep(case_path: Path, sweeps: dict[str, list], out: Path, fixed: dict | None = None, say=print) -> list[dict]:
    """Run the plan (reusing finished runs) on the case with the ``fixed`` settings,
    return the table's rows with errors."""
    base = with_settings(tomllib.loads(case_path.read_text()), fixed or {})
    runs = [(label, settings, dump_case(with_settings(base, settings))) for label, settings in plan(sweeps)]
    check_all([(label, text) for label, _, text in runs])
    rows = []
    for k, (label, settings, text) in enumerate(runs, 1):
        folder = out / label
        result = finished(folder, text)
        if result is not None:
            say(f"[{k}/{len(runs)}] {label}: "
                + ("completed before, reused" if result["exit_code"] == 0 else f"failed before ({result['cause']})"))
        else:
            say(f"[{k}/{len(runs)}] {label}: running ({', '.join(f'{n} = {v}' for n, v in settings.items())}; "
                f"output in {folder / 'run.log'})")
            result = run_case(folder, text)
            say(f"[{k}/{len(runs)}] {label}: exit {result['exit_code']} after {result['elapsed_s']:.0f} s")
        if result["exit_code"] != 0:
            if label == REFERENCE:
                raise RuntimeError(f"the reference run failed ({result['cause']}); see {folder}")
            continue
        rows.append(row(label, settings, folder))
    for r in rows:
        r.update(errors(rows[0], r))
    return rows


def report(rows: list[dict], out: Path) -> Path:
    """Table (JSON, printed) and the Pareto plot; returns the PNG's path."""
    from orchestrator.plots import plot_tradeoff

    times = np.array([r["wall_time_s"] for r in rows])
    for key in ("force_error", "shape_error"):
        if all(key in r for r in rows):
            front = pareto(times, np.array([r[key] for r in rows]))
            for r, on in zip(rows, front):
                r[f"pareto_{key}"] = bool(on)
    write_json(out / "table.json", {"reference": rows[0]["run"], "runs": rows})
    for r in rows:
        shape = f", {r['shape_name']} error {r['shape_error']:.3g}" if "shape_error" in r else ""
        print(f"{r['label']:>32}: {r['wall_time_s']:8.1f} s ({r['wall_time_s'] / rows[0]['wall_time_s']:.2f} x the "
              f"reference), forming force {r['forming_force_N']:9.4g} N, error {100 * r['force_error']:.2f} %{shape}")
    png = out / "tradeoff.png"
    plot_tradeoff(rows, png)
    print(f"wrote {out / 'table.json'} and {png}")
    return png
