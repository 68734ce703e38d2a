"""``python3 -m orchestrator report DIR``: an elbow run's increments as one table (Markdown),
from its ``history.h5`` and ``summary.json``; running, stopped or finished. Lengths in mm,
forces in kN, the wrinkle indicator and die penetration as fractions of the wall
thickness (the case as its checkpoints hold it), the wall time of each increment in s."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from orchestrator import checkpoint
from orchestrator.output import increment_times, read_history


class ReportError(ValueError):
    """A folder that holds no elbow run to report, with the reason."""


COLUMNS = ("increment", "stroke", "bend", "forming force", "of it the filler", "largest ovality", "t/t0",
           "energy residual", "die penetration / t", "wrinkle / t", "FEM solves (final mismatch)", "wall time")


def rows(folder: Path) -> tuple[list[list[str]], dict, bool]:
    """The table's rows (strings, one per increment), the run's summary, and whether an
    increment's interface ended above its tolerances."""
    summary, history = folder / "summary.json", folder / "history.h5"
    for f in (summary, history):
        if not f.is_file():
            raise ReportError(f"{folder}: no {f.name} (not a run folder)")
    s = json.loads(summary.read_text())
    if s.get("scene") != "elbow":
        raise ReportError(f"{folder}: a {s.get('scene')} run; report tables elbow runs")
    h = read_history(history)
    if "stroke" not in h:
        raise ReportError(f"{folder}: no increment recorded yet")
    try:
        thickness_mm = checkpoint.latest(folder, arrays=False).case["tube"]["wall_thickness"] * 1e3
    except checkpoint.CheckpointError:
        raise ReportError(f"{folder}: no complete checkpoint in {folder / checkpoint.FOLDER} to read the "
                          "case's wall thickness from") from None
    times = increment_times(h)
    out = []
    for k in range(len(h["stroke"])):
        solves = "–"
        if "interface_iterations" in h:
            star = "" if h["interface_converged"][k] else "*"
            solves = f"{int(h['interface_iterations'][k])}{star} ({100 * h['interface_force_mismatch'][k]:.2g} %)"
        out.append([f"{k + 1}", f"{1e3 * h['stroke'][k]:.2f} mm", f"{h['bend_angle_deg'][k]:.1f}°",
                    f"{1e-3 * h['piston_force'][k]:.2f} kN", f"{1e-3 * h['filler_punch_force'][k]:.2f} kN",
                    f"{100 * h['max_ovality'][k]:.1f} %",
                    f"{h['min_thickness_ratio'][k]:.3f}–{h['max_thickness_ratio'][k]:.3f}",
                    f"{100 * h['energy_relative_residual'][k]:.1f} %",
                    f"{h['max_die_penetration_mm'][k] / thickness_mm:.3f}", f"{h['wrinkle_mm'][k] / thickness_mm:.2f}",
                    solves, f"{times[k]:.0f} s"])
    return out, s, "interface_converged" in h and not h["interface_converged"].all()


def markdown(folder: Path, every: int = 1) -> str:
    """The run's status line, then the table: every ``every``-th increment and the last."""
    table, s, starred = rows(folder)
    keep = sorted(set(range(every - 1, len(table), every)) | {len(table) - 1})
    lines = [f"{folder}: {s['status']}" + (f" ({s['reason']})" if s.get("reason") else "")
             + f", {s.get('increments_done', len(table))} increments, {s.get('wall_time_s', np.nan):.0f} s on "
             f"{s.get('mpi_ranks', 1)} rank(s)", "",
             "| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    lines += ["| " + " | ".join(table[k]) + " |" for k in keep]
    if starred:
        lines += ["", "(*: the interface did not reach its tolerances in the FEM solves allowed)"]
    return "\n".join(lines) + "\n"
