"""``python3 -m orchestrator extremes``: the coupled elbow at the edges of the process window.

The base is cases/elbow-small.toml (the default elbow on a 40 mm blank, half model)
pushed 8 mm in 4 increments. Around it, one setting at a time: t/D 0.005 and 0.02,
R/D 1.0 and 3.0, ball–ball and ball–wall friction 0 and 0.3, ball diameter / bore
0.05 and 0.12 (the base's is 0.068), kn (with kt = kn) ÷ 10 and × 100, the latter
also strongly coupled (coupling.scheme = "strong"), the punch increment × 4 (8 mm); the
corner t/D 0.005 with R/D 1.0; kn × 100 with the base's fixed time
step, which the case check refuses (time step above critical); last, the slowest,
diameter / bore 0.03. Each case is an ordinary
``orchestrator run`` in DIR/<label>/ with a time limit; a case already finished there
from the same case text is reused.

Per case: completed or the cause it stopped with (the run's own reason: a limit of
[limits], cutbacks exhausted, a refused case, the time limit), cutbacks (of the
coupling increment and of FEM sub-steps), the largest overlap / R, the largest die
penetration, the worst unbalanced ratio, FEM Newton iterations per increment, the
largest |energy-balance residual| over the increments (orchestrator.energy) and the
wrinkle indicator. Each gets green / amber / red by :data:`THRESHOLDS`. Writes
DIR/results.json and DIR/extremes.png (the table). Units: SI in the files, mm where named.
"""
from __future__ import annotations

import json
import math
import re
import tomllib
from pathlib import Path

import numpy as np

from orchestrator.case import CaseError, dump_case, parse_case
from orchestrator.output import read_history, write_json
from orchestrator.studies.runner import ROOT, finished, run_case
from orchestrator.studies.tradeoff import with_settings

BASE = ROOT / "cases" / "elbow-small.toml"
FIXED = {"load.stroke": "8 mm", "load.increments": 4}
TIME_LIMIT = 1800.0      # s per case


def _diameter(ratio: float, bore: float) -> str:
    """A ball diameter of ``ratio`` × the bore ``bore`` (m), as the case writes it."""
    return f"{ratio * bore * 1e3:.3f} mm"


def _short(value: float) -> str:
    """2e4 for 20000.0 (labels)."""
    mantissa, exponent = f"{value:.1e}".split("e")
    return f"{float(mantissa):g}e{int(exponent)}"


def _stiffness(kn: float) -> dict:
    return {"particles.kn": f"{kn:g} N/m", "particles.kt": f"{kn:g} N/m"}


def cases(base: dict) -> list[tuple[str, dict]]:
    """(label, settings) of every case, the base first."""
    case = parse_case(base)
    kn, timestep, bore = case.contact_model.kn, case.timestep, 2 * case.tube.bore_radius
    return [("default", {}),
            ("t/D=0.005", {"tube.wall_thickness": "0.15 mm"}),
            ("t/D=0.02", {"tube.wall_thickness": "0.6 mm"}),
            ("R/D=1.0", {"tube.bend_radius": "30 mm"}),
            ("R/D=3.0", {"tube.bend_radius": "90 mm"}),
            ("friction=0", {"particles.friction": 0.0, "particles.wall_friction": 0.0}),
            ("friction=0.3", {"particles.friction": 0.3, "particles.wall_friction": 0.3}),
            ("d/bore=0.05", {"particles.diameter": _diameter(0.05, bore)}),
            ("d/bore=0.12", {"particles.diameter": _diameter(0.12, bore)}),
            (f"kn={_short(kn / 10)}", _stiffness(kn / 10)),
            (f"kn={_short(kn * 100)}", _stiffness(kn * 100)),
            (f"kn={_short(kn * 100)},strong", {**_stiffness(kn * 100), "coupling.scheme": "strong"}),
            ("increment=8mm", {"load.increments": 1}),
            ("t/D=0.005,R/D=1.0", {"tube.wall_thickness": "0.15 mm", "tube.bend_radius": "30 mm"}),
            (f"kn={_short(kn * 100)},fixed-timestep", {**_stiffness(kn * 100), "dem.timestep": f"{timestep:.6g} s"}),
            ("d/bore=0.03", {"particles.diameter": _diameter(0.03, bore)})]     # the slowest (about 23,000 balls), last


# Per column: (green up to, amber up to); above the second, red. The limits of the base's
# [limits] section are the amber ends where a column has one.
THRESHOLDS = {
    "cutbacks": (0, 2),                    # coupling increments and FEM sub-steps cut back
    "max_overlap_ratio": (0.2, 0.4),       # overlap / R; 0.4 is dem.max_overlap (an increment is cut back)
    "max_die_penetration_t": (0.05, 0.1),  # die penetration / t; 0.1 is limits.die_penetration
    "worst_unbalanced_ratio": (0.01, 0.1),  # 0.01 is the base's dem.settle_tolerance
    "newton_per_increment": (25, 50),      # FEM Newton iterations per coupling increment
    "energy_residual": (0.02, 0.05),       # |residual| / punch work; 0.05 is limits.energy_residual
    "wrinkle_t": (0.1, 0.25),              # wrinkle indicator / t; 0.25 is limits.wrinkle
}


def grade(key: str, value) -> str:
    """green / amber / red of a value of a THRESHOLDS column ("none" if not measured)."""
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "none"
    green, amber = THRESHOLDS[key]
    return "green" if value <= green else "amber" if value <= amber else "red"


def measures(folder: Path, case: dict) -> dict:
    """The table's values of a finished run (None where it wrote no increment)."""
    summary = json.loads((folder / "summary.json").read_text()) if (folder / "summary.json").is_file() else {}
    history = read_history(folder / "history.h5") if (folder / "history.h5").is_file() else {}
    out = dict.fromkeys(THRESHOLDS)
    out.update(status=summary.get("status"), reason=summary.get("reason"),
               wall_time_s=summary.get("wall_time_s"), particles=summary.get("particles"))
    if "cutbacks" in summary:
        out["cutbacks"] = int(summary["cutbacks"]["count"])
    if "piston_force" not in history:
        return out
    t_mm = parse_case(case).tube.wall_thickness * 1e3
    residual = np.abs(history["energy_relative_residual"])
    out.update(
        increments=len(history["stroke"]), stroke_mm=float(history["stroke"][-1] * 1e3),
        forming_force_N=float(history["piston_force"][-1]),
        cutbacks=int(out["cutbacks"] or 0) + int(np.sum(history["fem_cutbacks"])),
        max_overlap_ratio=float(np.max(history["max_overlap_ratio"])),
        max_die_penetration_mm=float(np.max(history["max_die_penetration_mm"])),
        max_die_penetration_t=float(np.max(history["max_die_penetration_mm"]) / t_mm),
        worst_unbalanced_ratio=float(np.max(history["unbalanced_ratio"])),
        fem_newton_iterations=int(np.sum(history["fem_newton_iterations"])),
        newton_per_increment=float(np.mean(history["fem_newton_iterations"])),
        energy_residual=float(np.nanmax(residual)) if np.isfinite(residual).any() else float("nan"),
        final_energy_residual=float(history["energy_relative_residual"][-1]),
        punch_work_J=float(history["energy_punch_work_J"][-1]),
        wrinkle_mm=float(np.max(history["wrinkle_mm"])), wrinkle_t=float(np.max(history["wrinkle_mm"]) / t_mm))
    return out


def folder_name(label: str) -> str:
    """A case's folder: its label with what is not a letter, digit or one of ``=.,-``
    made ``_`` (LIGGGHTS reads ``*`` and ``%`` in file names as the step and the rank)."""
    return re.sub(r"[^A-Za-z0-9=.,-]", "_", label)


def run_all(out: Path, only: list[str] | None = None, time_limit: float = TIME_LIMIT, say=print) -> list[dict]:
    """Every case (or those labelled ``only``), one after another; the table's rows."""
    base = with_settings(tomllib.loads(BASE.read_text()), FIXED)
    every = cases(base)
    plan = [(label, settings) for label, settings in every if not only or label in only]
    unknown = sorted(set(only or []) - {label for label, _ in every})
    if unknown:
        raise CaseError([f"extremes: no case {u!r} (cases: {', '.join(label for label, _ in every)})"
                         for u in unknown])
    rows = []
    for k, (label, settings) in enumerate(plan, 1):
        data = with_settings(base, settings)
        text = dump_case(data)
        folder = out / folder_name(label)
        say(f"[{k}/{len(plan)}] {label}: {', '.join(f'{n} = {v}' for n, v in settings.items()) or 'the base'}")
        result = finished(folder, text) or run_case(folder, text, time_limit)
        values = measures(folder, data)
        completed = result["exit_code"] == 0 and str(values.get("status")).startswith("completed")
        row = {"label": label, "settings": settings, "run": str(folder), "completed": completed,
               "cause": None if completed else result["cause"], "elapsed_s": result["elapsed_s"], **values}
        row["grades"] = {key: grade(key, row.get(key)) for key in THRESHOLDS}
        rows.append(row)
        say(f"[{k}/{len(plan)}] {label}: {'completed' if completed else 'stopped: ' + str(row['cause'])} "
            f"({result['elapsed_s']:.0f} s)")
    return rows


def report(rows: list[dict], out: Path) -> Path:
    """results.json and the table PNG; returns the PNG's path."""
    from orchestrator.plots import plot_extremes

    write_json(out / "results.json", {"base": str(BASE), "base_settings": FIXED, "thresholds": THRESHOLDS,
                                      "cases": rows})
    png = out / "extremes.png"
    plot_extremes(rows, THRESHOLDS, png)
    for r in rows:
        e = r.get("energy_residual")
        print(f"{r['label']:>24}: {'completed' if r['completed'] else 'stopped: ' + str(r['cause'])}"
              + ("" if e is None else f"; energy residual {100 * e:.2f} %, overlap/R {r['max_overlap_ratio']:.3f}, "
                                      f"ratio {r['worst_unbalanced_ratio']:.2e}, cutbacks {r['cutbacks']}"))
    print(f"wrote {out / 'results.json'} and {png}")
    return png
