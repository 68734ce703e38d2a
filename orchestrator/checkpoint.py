"""Checkpoints of a coupled run: one consistent restart point per increment.

``DIR/checkpoint/increment-KKKK/`` holds, as of the end of increment K:

- ``dem.restart``: LIGGGHTS' own restart file (atoms, velocities, spins, radii, ids,
  pair and wall contact histories, wall meshes, step);
- ``state.h5``: the FEM state and the orchestrator's (arrays as datasets, the rest as
  JSON attributes: increment, the case as read, scene values). Its arrays do not depend
  on how the FEM mesh is partitioned (see :meth:`fem.tube.Tube.checkpoint`), so a run
  may be resumed on another number of MPI ranks;
- copies of the run's growing outputs (``history.h5``, ``tube.xdmf``, ``tube.h5``).

``DIR/checkpoint/latest`` names the newest complete folder. A checkpoint is written into
a temporary folder, renamed, and only then named in ``latest`` (itself replaced by a
rename), so a kill at any instant leaves the previous checkpoint valid.
"""
from __future__ import annotations

import json
import os
import shutil
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import h5py
import numpy as np

FORMAT = "push-bending checkpoint 1"
FOLDER = "checkpoint"
# Case sections a resumed run may change: they touch no mechanics.
SAFE_SECTIONS = ("output",)


class CheckpointError(ValueError):
    """A checkpoint that is missing, incomplete or not this run's."""


@dataclass
class Point:
    """A checkpoint read back."""
    folder: Path
    increment: int
    case: dict
    values: dict
    arrays: dict[str, np.ndarray]

    @property
    def dem(self) -> Path:
        return self.folder / "dem.restart"


def _fsync(path: Path):
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _plain(value):
    """numpy values as JSON can hold them."""
    return value.tolist() if isinstance(value, (np.ndarray, np.generic)) else str(value)


def write(run: Path, increment: int, case: dict, values: dict, arrays: dict[str, np.ndarray],
          write_dem: Callable[[Path], None], outputs: list[Path], comm=None):
    """Checkpoint of increment ``increment`` of the run in ``run``: ``write_dem(path)``
    writes LIGGGHTS' restart file, ``arrays`` and ``values`` (JSON) are the scene's state,
    ``outputs`` are copied as they are. Older checkpoints are removed afterwards.
    Collective over the mpi4py ``comm`` (None: serial): ``write_dem`` is called on every
    rank, rank 0 writes the rest (its ``values`` and ``arrays``)."""
    rank, size = (0, 1) if comm is None else (comm.rank, comm.size)
    root = Path(run) / FOLDER
    name = f"increment-{increment:04d}"
    tmp = root / (name + ".tmp")
    if rank == 0:
        root.mkdir(exist_ok=True)
        shutil.rmtree(tmp, ignore_errors=True)
        tmp.mkdir()
    if size > 1:
        comm.Barrier()
    write_dem(tmp / "dem.restart")
    if rank == 0:
        _write_files(root, name, tmp, increment, case, values, arrays, outputs)
    if size > 1:
        comm.Barrier()


def _write_files(root: Path, name: str, tmp: Path, increment: int, case: dict, values: dict,
                 arrays: dict[str, np.ndarray], outputs: list[Path]):
    """state.h5 and the outputs' copies into ``tmp``, then renamed to ``name`` and named
    in ``latest``; older checkpoints removed."""
    with h5py.File(tmp / "state.h5", "w") as f:
        f.attrs.update(format=FORMAT, increment=increment, case=json.dumps(case),
                       values=json.dumps(values, default=_plain))
        for key, value in arrays.items():
            f[key] = value
    for path in outputs:
        shutil.copy2(path, tmp / Path(path).name)
    for path in tmp.iterdir():
        _fsync(path)
    final = root / name
    shutil.rmtree(final, ignore_errors=True)
    os.replace(tmp, final)
    pointer = root / "latest.tmp"
    pointer.write_text(name + "\n")
    _fsync(pointer)
    os.replace(pointer, root / "latest")
    _fsync(root)
    for old in root.iterdir():
        if old.is_dir() and old.name != name:
            shutil.rmtree(old, ignore_errors=True)


def latest(run: Path, arrays: bool = True) -> Point:
    """The newest complete checkpoint of the run in ``run``; without its arrays if not
    ``arrays`` (a check of what it is, before a resume)."""
    root = Path(run) / FOLDER
    pointer = root / "latest"
    if not pointer.is_file():
        raise CheckpointError(f"--resume: no checkpoint in {root} (a run writes one after each increment)")
    folder = root / pointer.read_text().strip()
    state, dem = folder / "state.h5", folder / "dem.restart"
    for path in (state, dem):
        if not path.is_file():
            raise CheckpointError(f"--resume: {path} is missing (checkpoint incomplete)")
    try:
        with h5py.File(state, "r") as f:
            if f.attrs.get("format") != FORMAT:
                raise CheckpointError(f"--resume: {state} is not a checkpoint of this tool ({FORMAT!r})")
            increment = int(f.attrs["increment"])
            case, values = json.loads(f.attrs["case"]), json.loads(f.attrs["values"])
            data = {key: f[key][()] for key in f} if arrays else {}
    except (OSError, KeyError, ValueError) as e:
        if isinstance(e, CheckpointError):
            raise
        raise CheckpointError(f"--resume: {state} cannot be read ({e})") from None
    return Point(folder, increment, case, values, data)


def _flat(data: dict, prefix: str = "") -> dict:
    out = {}
    for key, value in data.items():
        if isinstance(value, dict):
            out.update(_flat(value, f"{prefix}{key}."))
        else:
            out[prefix + key] = value
    return out


def changes(saved: dict, case: dict, defaults: dict | None = None) -> list[str]:
    """Keys (section.key) in which the case ``case`` differs from the checkpoint's
    ``saved``, outside SAFE_SECTIONS. A key ``saved`` lacks (a setting added to the tool
    since) stands for its value in ``defaults`` (orchestrator.case.default_settings)."""
    a, b, d = _flat(saved), _flat(case), _flat(defaults or {})
    return sorted(k for k in set(a) | set(b)
                  if a.get(k, d.get(k)) != b.get(k) and k.split(".")[0] not in SAFE_SECTIONS)


def restore_outputs(point: Point, run: Path, names: list[str]):
    """The run's outputs ``names`` back as they were at the checkpoint."""
    for name in names:
        if (point.folder / name).is_file():
            shutil.copy2(point.folder / name, Path(run) / name)
