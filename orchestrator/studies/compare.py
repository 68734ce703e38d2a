"""``python3 -m orchestrator compare DIR_A DIR_B ...``: runs of one scene side by side
(e.g. one case with the accelerator off, eq. 3.2, eq. 3.1): force against stroke, wall time per increment
and cumulative, unbalanced ratio per increment. Writes the PNG and, beside it, a JSON
table (per run: accelerator mode, wall time, final piston force and its difference from
the first run). Units: SI in the files, mm and N on the plots.
"""
from __future__ import annotations

import json
from pathlib import Path

from orchestrator.output import read_history, write_json


class CompareError(ValueError):
    """A run folder that cannot be compared, with the reason."""


def load_run(folder: Path) -> dict:
    """A run's summary and increment history."""
    summary, history = folder / "summary.json", folder / "history.h5"
    for f in (summary, history):
        if not f.is_file():
            raise CompareError(f"{folder}: no {f.name} (not a finished run folder)")
    s = json.loads(summary.read_text())
    h = read_history(history)
    if "stroke" not in h or "elapsed_s" not in h:
        raise CompareError(f"{folder}: its history has no increments with strokes and times to compare")
    mode = s.get("accelerator", "?")
    label = folder.name if folder.name == mode else f"{folder.name} ({mode})"
    return {"folder": str(folder), "label": label, "summary": s,
            "history": h}


def table(runs: list[dict]) -> list[dict]:
    first = runs[0]["history"]["piston_force"][-1]
    return [{"run": r["folder"], "accelerator": r["summary"].get("accelerator"),
             "case": r["summary"].get("case"), "wall_time_s": float(r["history"]["elapsed_s"][-1]),
             "cpu_time_s": float(r["history"]["cpu_time_s"][-1]),
             "final_piston_force_N": float(r["history"]["piston_force"][-1]),
             "force_difference_vs_first": float(r["history"]["piston_force"][-1] / first - 1),
             "increments": int(len(r["history"]["stroke"]))} for r in runs]


def compare(folders: list[Path], png: Path, table_path: Path | None = None) -> list[dict]:
    from orchestrator.plots import plot_compare

    runs = [load_run(f) for f in folders]
    scenes = {r["summary"].get("scene") for r in runs}
    if len(scenes) > 1:
        raise CompareError(f"the runs are of different scenes: {', '.join(sorted(map(str, scenes)))}")
    rows = table(runs)
    png.parent.mkdir(parents=True, exist_ok=True)
    plot_compare(runs, png)
    write_json(png.with_suffix(".json"), {"runs": rows})
    if table_path is not None:
        write_json(table_path, {r["accelerator"]: {"wall_time_s": r["wall_time_s"],
                                                   "wall_time_min": r["wall_time_s"] / 60,
                                                   "cpu_time_min": r["cpu_time_s"] / 60,
                                                   "forming_force_N": r["final_piston_force_N"],
                                                   "run": r["run"]} for r in rows})
    return rows
