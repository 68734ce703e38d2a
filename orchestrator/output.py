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


class History:
    """One row per increment, appended to resizable HDF5 datasets (one per key)."""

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
            for key, value in row.items():
                text = isinstance(value, str)
                value = value if text else np.asarray(value, dtype=float)
                if key not in g:
                    shape = () if text else value.shape
                    g.create_dataset(key, shape=(0,) + shape, maxshape=(None,) + shape,
                                     dtype=h5py.string_dtype() if text else float)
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
