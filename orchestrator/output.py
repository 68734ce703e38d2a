"""Run outputs: the per-increment history (HDF5) and JSON files, written atomically."""
from __future__ import annotations

import json
import math
import os
from pathlib import Path

import h5py
import numpy as np


def _clean(value):
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, dict):
        return {k: _clean(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_clean(v) for v in value]
    if isinstance(value, np.generic):
        return _clean(value.item())
    return value


def write_json(path: Path, data: dict):
    """Write ``data`` to ``path`` via a temporary file and a rename (never half-written)."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    tmp.write_text(json.dumps(_clean(data), indent=2) + "\n")
    os.replace(tmp, path)


# The unit of each history dataset (its ``units`` attribute): by name, else by the name's
# suffix; "1" is a ratio, "count" a number of things.
UNITS = {"stroke": "m", "stroke_from": "m", "stroke_to": "m", "bin_centres": "m", "wall_pressure": "Pa",
         "piston_force": "N", "bottom_force": "N", "wall_axial_force": "N", "wall_normal_force": "N",
         "friction_mobilisation": "1", "lateral_pressure_ratio": "1", "slid": "m", "wall_share": "1",
         "janssen_share": "1", "tube_punch_force": "N", "filler_punch_force": "N", "die_reaction": "N",
         "leading_plug_force": "N", "foundation_force": "N",
         "wall_force": "N", "unbalanced_ratio": "1", "max_ovality": "1", "ovality": "1",
         "min_thickness_ratio": "1", "max_thickness_ratio": "1", "thickness_min": "1", "thickness_max": "1",
         "max_overlap_ratio": "1", "energy_relative_residual": "1", "converged": "true/false",
         "ratio_before": "1", "ratio_after": "1", "ratio_pushed": "1", "model_ratio": "1",
         "network_changed": "true/false", "geometric": "true/false", "reverted": "true/false",
         "kind": "text", "status": "text", "message": "text", "cause": "text"}
SUFFIX_UNITS = {"_s": "s", "_mm": "mm", "_m": "m", "_N": "N", "_J": "J", "_Pa": "Pa", "_deg": "deg", "_mb": "MB"}
COUNTS = {"increment", "in_a_row", "pair_contacts", "wall_contacts", "contacts", "steps", "contacts_created",
          "contacts_broken", "newton_iterations", "active_set_changes", "factorisations", "cg_iterations",
          "pinned", "held_dofs", "unstable", "slipping", "open_contacts", "fem_newton_iterations", "fem_cutbacks"}


def unit_of(key: str) -> str | None:
    """The unit of the history dataset ``key`` (UNITS, SUFFIX_UNITS, COUNTS), None if unknown."""
    if key in UNITS:
        return UNITS[key]
    if key in COUNTS:
        return "count"
    return next((u for suffix, u in SUFFIX_UNITS.items() if key.endswith(suffix)), None)


class History:
    """One row per increment, appended to resizable HDF5 datasets (one per key, its unit
    in the attribute ``units``)."""

    def __init__(self, path: Path):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        with h5py.File(self.path, "w"):
            pass

    def append(self, row: dict, group: str = "/", **constants):
        """Append one row (numbers, arrays or strings) to the datasets of ``group``."""
        with h5py.File(self.path, "a") as f:
            g = f.require_group(group)
            for key, value in constants.items():
                if key not in g:
                    g[key] = value
                    g[key].attrs["units"] = unit_of(key) or ""
            for key, value in row.items():
                text = isinstance(value, str)
                flag = isinstance(value, (bool, np.bool_))
                value = value if text else np.asarray(value, dtype=bool if flag else float)
                if key not in g:
                    shape = () if text else value.shape
                    g.create_dataset(key, shape=(0,) + shape, maxshape=(None,) + shape,
                                     dtype=h5py.string_dtype() if text else bool if flag else float)
                    g[key].attrs["units"] = unit_of(key) or ""
                d = g[key]
                d.resize(d.shape[0] + 1, axis=0)
                d[-1] = value


def read_history(path: Path, group: str = "/") -> dict[str, np.ndarray]:
    with h5py.File(path, "r") as f:
        g = f[group]
        return {k: g[k][()] for k in g if isinstance(g[k], h5py.Dataset)}


def increment_times(history: dict) -> np.ndarray:
    """Wall time of each increment (s): differences of a history's cumulative times."""
    return np.diff(np.concatenate([[0.0], history["elapsed_s"]]))
