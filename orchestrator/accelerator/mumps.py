"""A thin ctypes core of MUMPS' C interface (``dmumps_c``, Debian's libdmumps 5.5, 32-bit
integers), for what PETSc's interface to it does not pass on: an ordering given by the
caller (``ICNTL(7) = 1``) together with a Schur complement (``ICNTL(19)``), and solves
of the interior problem alone (``ICNTL(26) = 0``). One instance is one symmetric
positive definite matrix (``SYM = 1``) on the ranks of an mpi4py communicator, the
matrix centralised on its first rank. Indices here are 0-based (MUMPS' 1-based inside).
"""
from __future__ import annotations

import ctypes as C

import numpy as np
from mpi4py import MPI

_INT, _INT8, _REAL = C.c_int32, C.c_int64, C.c_double
_PINT, _PREAL = C.POINTER(_INT), C.POINTER(_REAL)
LIBRARY = "libdmumps-5.5.so"          # Debian's libmumps-5.5


class _Struc(C.Structure):
    """DMUMPS_STRUC_C of dmumps_c.h, MUMPS 5.5.1, field for field."""
    _fields_ = [("sym", _INT), ("par", _INT), ("job", _INT), ("comm_fortran", _INT),
                ("icntl", _INT * 60), ("keep", _INT * 500), ("cntl", _REAL * 15), ("dkeep", _REAL * 230),
                ("keep8", _INT8 * 150), ("n", _INT), ("nblk", _INT), ("nz_alloc", _INT),
                ("nz", _INT), ("nnz", _INT8), ("irn", _PINT), ("jcn", _PINT), ("a", _PREAL),
                ("nz_loc", _INT), ("nnz_loc", _INT8), ("irn_loc", _PINT), ("jcn_loc", _PINT), ("a_loc", _PREAL),
                ("nelt", _INT), ("eltptr", _PINT), ("eltvar", _PINT), ("a_elt", _PREAL),
                ("blkptr", _PINT), ("blkvar", _PINT),
                ("perm_in", _PINT), ("sym_perm", _PINT), ("uns_perm", _PINT),
                ("colsca", _PREAL), ("rowsca", _PREAL), ("colsca_from_mumps", _INT), ("rowsca_from_mumps", _INT),
                ("rhs", _PREAL), ("redrhs", _PREAL), ("rhs_sparse", _PREAL), ("sol_loc", _PREAL), ("rhs_loc", _PREAL),
                ("irhs_sparse", _PINT), ("irhs_ptr", _PINT), ("isol_loc", _PINT), ("irhs_loc", _PINT),
                ("nrhs", _INT), ("lrhs", _INT), ("lredrhs", _INT), ("nz_rhs", _INT), ("lsol_loc", _INT),
                ("nloc_rhs", _INT), ("lrhs_loc", _INT),
                ("schur_mloc", _INT), ("schur_nloc", _INT), ("schur_lld", _INT),
                ("mblock", _INT), ("nblock", _INT), ("nprow", _INT), ("npcol", _INT),
                ("info", _INT * 80), ("infog", _INT * 80), ("rinfo", _REAL * 40), ("rinfog", _REAL * 40),
                ("deficiency", _INT), ("pivnul_list", _PINT), ("mapping", _PINT),
                ("size_schur", _INT), ("listvar_schur", _PINT), ("schur", _PREAL),
                ("instance_number", _INT), ("wk_user", _PREAL), ("version_number", C.c_char * 32),
                ("ooc_tmpdir", C.c_char * 256), ("ooc_prefix", C.c_char * 64), ("write_problem", C.c_char * 256),
                ("lwk_user", _INT), ("save_dir", C.c_char * 256), ("save_prefix", C.c_char * 256),
                ("metis_options", _INT * 40)]


_lib = None


def _library():
    global _lib
    if _lib is None:
        _lib = C.CDLL(LIBRARY)
        _lib.dmumps_c.argtypes = [C.POINTER(_Struc)]
        _lib.dmumps_c.restype = None
    return _lib


class MumpsError(RuntimeError):
    """MUMPS returned INFOG(1) < 0 (``code``; −10: numerically singular)."""

    def __init__(self, job: int, code: int, detail: int):
        super().__init__(f"MUMPS job {job}: INFOG(1) = {code}, INFOG(2) = {detail}")
        self.code = code


class Mumps:
    """One SPD matrix: :meth:`analyse` its lower triangle's pattern in the caller's
    elimination order (the last ``schur`` variables condensed, not eliminated),
    :meth:`factor` its values (again for new values), :meth:`solve`."""

    def __init__(self, comm):
        self._s = s = _Struc()
        self._keep = {}                     # arrays whose memory MUMPS points into
        self.jobs = {1: 0, 2: 0, 3: 0}      # analyses, factorisations, solves run
        s.sym, s.par, s.job, s.comm_fortran = 1, 1, -1, comm.py2f()
        self._run(-1)
        s.icntl[0] = s.icntl[1] = s.icntl[2] = -1       # no output streams
        s.icntl[3] = 0

    def _run(self, job: int):
        if job in self.jobs:
            self.jobs[job] += 1
        self._s.job = job
        _library().dmumps_c(C.byref(self._s))
        if self._s.infog[0] < 0:
            raise MumpsError(job, self._s.infog[0], self._s.infog[1])

    def _point(self, name: str, array: np.ndarray, kind):
        self._keep[name] = array
        setattr(self._s, name, array.ctypes.data_as(kind))

    def analyse(self, rows: np.ndarray, cols: np.ndarray, n: int, schur: int = 0):
        """The pattern: lower-triangle entries (``rows`` ≥ ``cols``) of an n × n matrix
        whose variables are numbered in elimination order; the last ``schur`` of them
        form the Schur complement (:attr:`schur`, dense, after each :meth:`factor`)."""
        s = self._s
        s.n, s.nnz = n, len(rows)
        self._point("irn", np.asarray(rows, np.int32) + 1, _PINT)
        self._point("jcn", np.asarray(cols, np.int32) + 1, _PINT)
        self._point("perm_in", np.arange(1, n + 1, dtype=np.int32), _PINT)
        s.icntl[6] = 1                                   # ICNTL(7): the order given
        if schur:
            self.schur = np.zeros((schur, schur))
            self._point("listvar_schur", np.arange(n - schur + 1, n + 1, dtype=np.int32), _PINT)
            self._point("schur", self.schur, _PREAL)
            s.size_schur, s.schur_lld = schur, schur
            s.icntl[18] = 3                              # ICNTL(19): centralised, whole matrix
        self._run(1)

    def factor(self, values: np.ndarray):
        """Numeric factorisation of ``values`` (in :meth:`analyse`'s entry order)."""
        self._point("a", np.ascontiguousarray(values, dtype=float), _PREAL)
        self._run(2)

    def solve(self, b: np.ndarray) -> np.ndarray:
        """The interior problem's solution (the Schur variables' entries 0 on output;
        the whole problem without a Schur complement). ``b`` on the first rank."""
        x = np.array(b, dtype=float, copy=True)
        s = self._s
        self._point("rhs", x, _PREAL)
        s.nrhs, s.lrhs = 1, len(x)
        s.icntl[25] = 0                                  # ICNTL(26): interior only
        self._run(3)
        return x

    @property
    def memory_mb(self) -> int:
        """INFOG(22): memory of the factorisation over the ranks (MB)."""
        return int(self._s.infog[21])

    @property
    def flops(self) -> float:
        """RINFOG(3): the elimination's floating-point operations (the last analysis' estimate)."""
        return float(self._s.rinfog[2])

    def close(self):
        """Free MUMPS' instance (not after MPI's end, when the interpreter exits)."""
        s, self._s = getattr(self, "_s", None), None
        if s is not None and not MPI.Is_finalized():
            s.job = -2
            _library().dmumps_c(C.byref(s))
        self._keep = {}

    __del__ = close
