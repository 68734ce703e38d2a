"""The tube blank for the FEM: a structured hexahedral (hex8) mesh of a straight tube, from gmsh.

Units: whatever the radii and length are given in (the FEM uses mm). The axis runs
along +x from x = ``start``; z = 0 is the bend plane, so the half model keeps z ≥ 0.
Facet tags name the surfaces the FEM needs: the inner wall (particles), the outer
wall (die), the rear end (punch), the front end and, for the half model, the cut.
Along the axis the elements are equal, or graded (:func:`stations`): fine only where
the tube bends and wrinkles.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Optional

import gmsh
import numpy as np
from mpi4py import MPI

INNER, OUTER, REAR, FRONT, SYMMETRY = 1, 2, 3, 4, 5
TAG_NAMES = {INNER: "inner", OUTER: "outer", REAR: "rear", FRONT: "front", SYMMETRY: "symmetry"}


@dataclass(frozen=True)
class Blank:
    """A straight tube: outer radius, wall thickness, length and elements (around the
    full circumference, through the wall, along the axis)."""
    outer_radius: float
    thickness: float
    length: float
    around: int = 64
    through: int = 1
    along: int = 60
    start: float = 0.0
    half: bool = False
    bounds: Optional[tuple] = None     # element boundaries along, 0 … length from ``start``; sets ``along``
    dimple: Optional[tuple] = None     # (depth, at, width): an imperfection on the −y crown, :func:`dimple`

    def __post_init__(self):
        if self.bounds is not None:
            b = np.asarray(self.bounds, float)
            if len(b) < 2 or np.any(np.diff(b) <= 0) or b[0] != 0.0 or not np.isclose(b[-1], self.length):
                raise ValueError(f"blank.bounds: must rise from 0 to length = {self.length} (got {len(b)} values "
                                 f"from {b[0] if len(b) else None} to {b[-1] if len(b) else None})")
            b[-1] = self.length
            object.__setattr__(self, "bounds", tuple(float(v) for v in b))
            object.__setattr__(self, "along", len(b) - 1)
        checks = [("outer_radius", self.outer_radius > 0, "> 0"),
                  ("thickness", 0 < self.thickness < self.outer_radius, f"in (0, outer_radius = {self.outer_radius})"),
                  ("length", self.length > 0, "> 0"),
                  ("around", self.around >= 8 and self.around % 4 == 0, "a multiple of 4, ≥ 8"),
                  ("through", self.through >= 1, "≥ 1"), ("along", self.along >= 1, "≥ 1"),
                  ("dimple", self.dimple is None or (len(self.dimple) == 3 and abs(self.dimple[0]) < self.thickness
                                                     and self.dimple[2] > 0),
                   "(depth with |depth| < thickness, at, width > 0)")]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"blank.{name} = {getattr(self, name)!r}: must be {allowed}")

    @property
    def inner_radius(self) -> float:
        return self.outer_radius - self.thickness

    @property
    def element_lengths(self) -> np.ndarray:
        """Lengths of the elements along, from the rear end."""
        return np.diff(self.bounds) if self.bounds is not None else np.full(self.along, self.length / self.along)


def dimple(points: np.ndarray, depth: float, at: float, width: float) -> np.ndarray:
    """``points`` (n, 3) of a tube along x moved towards its axis (away from it where
    ``depth`` < 0) by a dimple on the −y crown (the compressed side of a tube bent towards
    −y): by depth·exp(−((x − at)/width)²)·max(−y/r, 0)², the same at every radius through
    the wall, so that the wall keeps its thickness. A seeded imperfection, so that every mesh of a tube past its limit
    point folds on the same branch."""
    r = np.hypot(points[:, 1], points[:, 2])
    r = np.where(r > 0, r, 1.0)                  # a point on the axis stays
    inward = depth * np.exp(-((points[:, 0] - at) / width) ** 2) * (np.maximum(-points[:, 1], 0.0) / r) ** 2
    out = np.array(points, dtype=float, copy=True)
    out[:, 1:] *= (1.0 - inward / r)[:, None]
    return out


def stations(length: float, size: float, fine_length: float, growth: float = 1.2, coarsest: float = 5.0,
             at: str = "start") -> np.ndarray:
    """Element boundaries along a blank of ``length``, from 0: elements of ``size`` over
    ``fine_length`` (rounded up to whole elements) at the ``at`` end ("start" or "end"),
    then each ``growth`` × the last, at most ``coarsest``, to the other end (the graded
    ones stretched to end there)."""
    eps = 1e-9 * length / 150.0
    fine_length = min(math.ceil(fine_length / size - 1e-9) * size, length)
    x = list(np.arange(0.0, fine_length - eps, size)) + [fine_length]
    h = size
    while x[-1] < length - eps:
        h = min(h * growth, coarsest)
        x.append(x[-1] + h)
    x = np.array(x)
    if len(x) > 2 and x[-1] > length:        # stretch the graded part to end at length
        k = np.searchsorted(x, fine_length - eps)
        x[k:] = fine_length + (x[k:] - fine_length) * (length - fine_length) / (x[-1] - fine_length)
    if at == "end":
        x = length - x[::-1]
        x[0] = 0.0
    elif at != "start":
        raise ValueError(f"at = {at!r}: must be \"start\" or \"end\"")
    return x


def build(blank: Blank, comm: MPI.Comm = MPI.COMM_WORLD):
    """(dolfinx mesh, facet tags) of the blank; built by gmsh on rank 0, distributed."""
    from dolfinx.io import gmshio

    gmsh.initialize(["gmsh", "-v", "0"])
    try:
        gmsh.model.add("blank")
        if comm.rank == 0:
            _geometry(blank)
        mesh, _, facets = gmshio.model_to_mesh(gmsh.model, comm, 0, gdim=3)
    finally:
        gmsh.finalize()
    if blank.dimple is not None:
        mesh.geometry.x[:] = dimple(mesh.geometry.x, *blank.dimple)
    return mesh, facets


def _geometry(blank: Blank):
    """Quarter (or, for the half model, the z ≥ 0 half of the) annulus sectors in the
    plane x = start, transfinite and recombined, extruded along x in layers."""
    geo = gmsh.model.geo
    ri, ro, x0 = blank.inner_radius, blank.outer_radius, blank.start
    sectors = 2 if blank.half else 4
    # Angles from the +y axis towards +z, so the half model (z ≥ 0) is θ ∈ [0, π].
    angles = [k * math.pi / 2 for k in range(sectors + 1)]
    if not blank.half:
        angles = angles[:-1]
    centre = geo.addPoint(x0, 0, 0)
    inner = [geo.addPoint(x0, ri * math.cos(a), ri * math.sin(a)) for a in angles]
    outer = [geo.addPoint(x0, ro * math.cos(a), ro * math.sin(a)) for a in angles]
    spokes = [geo.addLine(i, o) for i, o in zip(inner, outer)]
    faces, inner_arcs, outer_arcs = [], [], []
    per_sector = blank.around // 4
    for k in range(sectors):
        k1 = (k + 1) % len(inner)
        a_in = geo.addCircleArc(inner[k], centre, inner[k1])
        a_out = geo.addCircleArc(outer[k], centre, outer[k1])
        loop = geo.addCurveLoop([spokes[k], a_out, -spokes[k1], -a_in])
        faces.append(geo.addPlaneSurface([loop]))
        inner_arcs.append(a_in)
        outer_arcs.append(a_out)
        for arc in (a_in, a_out):
            geo.mesh.setTransfiniteCurve(arc, per_sector + 1)
    for s in spokes:
        geo.mesh.setTransfiniteCurve(s, blank.through + 1)
    for f in faces:
        geo.mesh.setTransfiniteSurface(f)
        geo.mesh.setRecombine(2, f)
    layers = ([blank.along], []) if blank.bounds is None else \
        ([1] * blank.along, list(np.asarray(blank.bounds[1:]) / blank.length))
    out = geo.extrude([(2, f) for f in faces], blank.length, 0, 0, numElements=layers[0], heights=layers[1],
                      recombine=True)
    geo.synchronize()
    # extrude returns, per face: top, volume, then the lateral surfaces in the order of
    # the face's boundary curves: spoke k, outer arc, spoke k+1, inner arc.
    volumes, front, outer_s, inner_s, cut = [], [], [], [], []
    for k in range(sectors):
        top, vol, s0, s_out, s1, s_in = out[6 * k: 6 * k + 6]
        front.append(top[1])
        volumes.append(vol[1])
        outer_s.append(s_out[1])
        inner_s.append(s_in[1])
        if blank.half and k == 0:
            cut.append(s0[1])
        if blank.half and k == sectors - 1:
            cut.append(s1[1])
    gmsh.model.addPhysicalGroup(3, volumes, 1)
    for tag, surfaces in ((INNER, inner_s), (OUTER, outer_s), (REAR, faces), (FRONT, front), (SYMMETRY, cut)):
        if surfaces:
            gmsh.model.addPhysicalGroup(2, surfaces, tag)
            gmsh.model.setPhysicalName(2, tag, TAG_NAMES[tag])
    gmsh.model.mesh.generate(3)


def area(mesh, facets, tag: int) -> float:
    """Area of the facets with ``tag``, over all ranks."""
    import ufl
    from dolfinx import fem

    ds = ufl.Measure("ds", domain=mesh, subdomain_data=facets)
    return mesh.comm.allreduce(fem.assemble_scalar(fem.form(1.0 * ds(tag))), op=MPI.SUM)
