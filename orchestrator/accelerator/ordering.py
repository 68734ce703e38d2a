"""Graph orderings and partitions of a network's stiffness pattern by METIS (Debian's
libmetis5, 32-bit indices, through ctypes): a nested-dissection elimination order for
its sparse Cholesky and a split of its nodes among ranks with the separator between
them. A graph is a symmetric CSR adjacency (``indptr``, ``indices``) over nodes; loops
are dropped."""
from __future__ import annotations

import ctypes as C

import numpy as np
import scipy.sparse as sp

LIBRARY = "libmetis.so.5"
_OK = 1                           # METIS_OK
_OPTIONS, _UFACTOR = 40, 16       # METIS_NOPTIONS, METIS_OPTION_UFACTOR
IMBALANCE = 30                    # a bisection's sides within 3 % (METIS' ufactor, in 1/1000; its default 200)
_lib = None


def _library():
    global _lib
    if _lib is None:
        _lib = C.CDLL(LIBRARY)
    return _lib


def _graph(indptr: np.ndarray, indices: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The adjacency without its loops, as METIS takes it."""
    row = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
    keep = row != indices
    return (np.r_[0, np.cumsum(np.bincount(row[keep], minlength=len(indptr) - 1))].astype(np.int32),
            np.ascontiguousarray(indices[keep], dtype=np.int32))


def _p(a: np.ndarray):
    return a.ctypes.data_as(C.c_void_p)


def nested_dissection(indptr: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """METIS_NodeND: the nodes in elimination order (order[k] is the k-th eliminated)."""
    n = len(indptr) - 1
    if n < 2:
        return np.arange(n)
    xadj, adjncy = _graph(indptr, indices)
    perm, iperm = np.empty(n, np.int32), np.empty(n, np.int32)
    rc = _library().METIS_NodeND(C.byref(C.c_int32(n)), _p(xadj), _p(adjncy), None, None, _p(perm), _p(iperm))
    if rc != _OK:
        raise RuntimeError(f"METIS_NodeND returned {rc}")
    return perm.astype(np.int64)


def bisect(indptr: np.ndarray, indices: np.ndarray) -> np.ndarray:
    """METIS_ComputeVertexSeparator: each node's side, 0 or 1, or 2 for the separator
    (no edge joins sides 0 and 1), the sides balanced within IMBALANCE."""
    n = len(indptr) - 1
    xadj, adjncy = _graph(indptr, indices)
    options = np.zeros(_OPTIONS, np.int32)
    _library().METIS_SetDefaultOptions(_p(options))
    options[_UFACTOR] = IMBALANCE
    part, size = np.empty(n, np.int32), C.c_int32()
    rc = _library().METIS_ComputeVertexSeparator(C.byref(C.c_int32(n)), _p(xadj), _p(adjncy), None, _p(options),
                                                  C.byref(size), _p(part))
    if rc != _OK:
        raise RuntimeError(f"METIS_ComputeVertexSeparator returned {rc}")
    return part.astype(np.int64)


def split(indptr: np.ndarray, indices: np.ndarray, parts: int) -> np.ndarray:
    """The nodes among ``parts`` ranks by recursive bisection (the part with the most
    nodes split by :func:`bisect` until there are ``parts``): each node's part (n,),
    −1 for the separators. No edge joins two parts. Balanced for a power of 2."""
    n = len(indptr) - 1
    part = np.zeros(n, dtype=np.int64)
    graph = sp.csr_matrix((np.ones(len(indices)), indices, indptr), shape=(n, n))
    for new in range(1, parts):
        largest = int(np.argmax(np.bincount(part[part >= 0], minlength=new)))
        nodes = np.flatnonzero(part == largest)
        if len(nodes) < 3:
            break
        sub = graph[nodes][:, nodes]
        side = bisect(sub.indptr, sub.indices)
        part[nodes[side == 1]] = new
        part[nodes[side == 2]] = -1
    return part
