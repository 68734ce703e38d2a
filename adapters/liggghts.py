"""Thin ctypes binding over LIGGGHTS' C library interface (``library.h``).

One class, one method per C call, numpy views with explicit shapes. Nothing here
decides physics; :mod:`adapters.dem` builds on it.

A LIGGGHTS ``ERROR:`` ends the whole process (``exit(1)`` or ``MPI_Abort``), so this
binding cannot raise on it. Callers run it inside :mod:`orchestrator.supervisor`'s
child process, which recovers the message from the log file.
"""
from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np
from mpi4py import MPI

LIBRARY = "libliggghts.so.3"

_MPI_Comm = ctypes.c_void_p if MPI._sizeof(MPI.Comm) == ctypes.sizeof(ctypes.c_void_p) else ctypes.c_int
_dp = ctypes.POINTER(ctypes.c_double)
_dpp = ctypes.POINTER(_dp)
_ip = ctypes.POINTER(ctypes.c_int)

# lammps_extract_compute / _fix style and type codes (library.cpp)
GLOBAL, PERATOM, LOCAL = 0, 1, 2
SCALAR, VECTOR, ARRAY = 0, 1, 2

_ATOM_COLUMNS = {"x": 3, "v": 3, "f": 3, "omega": 3, "torque": 3, "radius": 1, "rmass": 1}
_ATOM_INT = {"id": "id", "type": "type", "mask": "mask"}


def _load():
    lib = ctypes.CDLL(LIBRARY, mode=ctypes.RTLD_GLOBAL)
    lib.lammps_open.argtypes = [ctypes.c_int, ctypes.POINTER(ctypes.c_char_p), _MPI_Comm,
                                ctypes.POINTER(ctypes.c_void_p)]
    lib.lammps_close.argtypes = [ctypes.c_void_p]
    lib.lammps_file.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
    lib.lammps_command.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
    lib.lammps_command.restype = ctypes.c_char_p
    lib.lammps_free.argtypes = [ctypes.c_void_p]
    for name in ("lammps_extract_global", "lammps_extract_atom"):
        getattr(lib, name).argtypes = [ctypes.c_void_p, ctypes.c_char_p]
        getattr(lib, name).restype = ctypes.c_void_p
    lib.lammps_extract_compute.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_int]
    lib.lammps_extract_compute.restype = ctypes.c_void_p
    lib.lammps_extract_fix.argtypes = [ctypes.c_void_p, ctypes.c_char_p] + [ctypes.c_int] * 4
    lib.lammps_extract_fix.restype = ctypes.c_void_p
    lib.lammps_extract_variable.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_char_p]
    lib.lammps_extract_variable.restype = ctypes.c_void_p
    lib.lammps_get_natoms.argtypes = [ctypes.c_void_p]
    lib.lammps_get_natoms.restype = ctypes.c_int
    for name in ("lammps_gather_atoms", "lammps_scatter_atoms"):
        getattr(lib, name).argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_int,
                                       ctypes.c_void_p]
    return lib


class Liggghts:
    """One LIGGGHTS instance on an mpi4py communicator.

    ``log`` and ``screen`` must be real paths: ``none`` crashes LIGGGHTS as soon as a
    fix prints. ``screen=None`` keeps LIGGGHTS' screen output on stdout.
    """

    def __init__(self, comm: MPI.Comm = MPI.COMM_WORLD, log: str | Path = "/dev/null",
                 screen: str | Path | None = "/dev/null"):
        self.lib = _load()
        self.comm = comm
        args = ["liggghts", "-log", str(log)]
        if screen is not None:
            args += ["-screen", str(screen)]
        argv = (ctypes.c_char_p * len(args))(*[a.encode() for a in args])
        self.handle = ctypes.c_void_p()
        self._comm_handle = _MPI_Comm.from_address(MPI._addressof(comm))
        self.lib.lammps_open(len(args), argv, self._comm_handle, ctypes.byref(self.handle))

    def close(self):
        if self.handle:
            self.lib.lammps_close(self.handle)
            self.handle = ctypes.c_void_p()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    def command(self, line: str):
        """Run one input-script command."""
        self.lib.lammps_command(self.handle, line.encode())

    def commands(self, text: str):
        """Run a block of commands, one per line; ``&`` continues a line, ``#`` comments."""
        for line in text.replace("&\n", " ").splitlines():
            if line.split("#", 1)[0].strip():
                self.command(line)

    def file(self, path: str | Path):
        self.lib.lammps_file(self.handle, str(path).encode())

    # --- global and per-atom data -------------------------------------------------

    @property
    def natoms(self) -> int:
        return self.lib.lammps_get_natoms(self.handle)

    @property
    def nlocal(self) -> int:
        return ctypes.cast(self.lib.lammps_extract_global(self.handle, b"nlocal"), _ip)[0]

    def extract_global_double(self, name: str) -> float:
        return ctypes.cast(self.lib.lammps_extract_global(self.handle, name.encode()), _dp)[0]

    def atom(self, name: str) -> np.ndarray:
        """Numpy view (no copy) of a per-atom array of the atoms owned by this rank.

        ``x, v, f, omega, torque`` have shape (nlocal, 3); ``radius, rmass`` (nlocal,);
        ``id, type, mask`` are int32 of shape (nlocal,). The view is invalid after
        LIGGGHTS reallocates (any run or atom insertion): take a new one.
        """
        n = self.nlocal
        if name in _ATOM_INT:
            ptr = self.lib.lammps_extract_atom(self.handle, _ATOM_INT[name].encode())
            return np.ctypeslib.as_array(ctypes.cast(ptr, _ip), shape=(n,)) if n else np.zeros(0, np.int32)
        cols = _ATOM_COLUMNS[name]
        ptr = self.lib.lammps_extract_atom(self.handle, name.encode())
        if not ptr or n == 0:
            return np.zeros((0, cols) if cols > 1 else 0)
        if cols == 1:
            return np.ctypeslib.as_array(ctypes.cast(ptr, _dp), shape=(n,))
        return np.ctypeslib.as_array(ctypes.cast(ptr, _dpp)[0], shape=(n, cols))

    def gather(self, name: str, cols: int) -> np.ndarray:
        """All atoms' values ordered by atom id (``lammps_gather_atoms``), shape (natoms, cols)."""
        out = np.zeros((self.natoms, cols))
        self.lib.lammps_gather_atoms(self.handle, name.encode(), 1, cols, out.ctypes.data)
        return out

    def scatter(self, name: str, values: np.ndarray):
        """Write all atoms' values ordered by atom id (``lammps_scatter_atoms``)."""
        values = np.ascontiguousarray(values, dtype=np.float64).reshape(self.natoms, -1)
        self.lib.lammps_scatter_atoms(self.handle, name.encode(), 1, values.shape[1], values.ctypes.data)

    # --- computes, fixes, variables -----------------------------------------------

    def compute_scalar(self, cid: str) -> float:
        ptr = self.lib.lammps_extract_compute(self.handle, cid.encode(), GLOBAL, SCALAR)
        if not ptr:
            raise KeyError(f"compute {cid} has no global scalar")
        return ctypes.cast(ptr, _dp)[0]

    def compute_local_array(self, cid: str, rows: int, cols: int) -> np.ndarray:
        """Copy of a local compute's array on this rank, shape (rows, cols).

        The C API does not tell the row count; the caller supplies it.
        """
        if rows == 0:
            return np.zeros((0, cols))
        ptr = self.lib.lammps_extract_compute(self.handle, cid.encode(), LOCAL, ARRAY)
        if not ptr:
            raise KeyError(f"compute {cid} has no local array")
        return np.ctypeslib.as_array(ctypes.cast(ptr, _dpp)[0], shape=(rows, cols)).copy()

    def compute_peratom_vector(self, cid: str) -> np.ndarray:
        ptr = self.lib.lammps_extract_compute(self.handle, cid.encode(), PERATOM, VECTOR)
        n = self.nlocal
        if not ptr or n == 0:
            return np.zeros(0)
        return np.ctypeslib.as_array(ctypes.cast(ptr, _dp), shape=(n,)).copy()

    def fix_vector(self, fid: str, index: int) -> float:
        """Component ``index`` (0-based) of a fix's global vector."""
        ptr = self.lib.lammps_extract_fix(self.handle, fid.encode(), GLOBAL, VECTOR, index, 0)
        if not ptr:
            raise KeyError(f"fix {fid} has no global vector")
        value = ctypes.cast(ptr, _dp)[0]
        self.lib.lammps_free(ptr)
        return value

    def variable(self, name: str) -> float:
        """Value of an equal-style variable."""
        ptr = self.lib.lammps_extract_variable(self.handle, name.encode(), None)
        if not ptr:
            raise KeyError(f"variable {name} is not an equal-style variable")
        value = ctypes.cast(ptr, _dp)[0]
        self.lib.lammps_free(ptr)
        return value
