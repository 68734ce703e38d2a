"""The tube past its limit point: a CalculiX reference for the softening branch.

``python3 -m orchestrator.studies.limit_point_reference`` (``make limit-point-reference``,
long) writes orchestrator/studies/data/limit_point.json. Units mm, N, MPa.

The problem: a cantilever tube, D 30 (outer), t 0.3, L 150, elastic–perfectly plastic
steel (E 200 GPa, ν 0.3, σy 250 MPa, finite strain), the base x = 0 clamped, the tip
section x = L tied to a rigid body whose reference node, at the axis, is driven along
−y to 25 mm; its axial motion and its rotation about z (the bend axis) are free. Half
model, z ≥ 0, with u_z = 0 on the cut z = 0 (the bending plane x–y). Forces are the
whole tube's (twice the half model's reaction).

The reference: CalculiX (ccx), C3D20R (20-node bricks, 2 × 2 × 2 Gauss points), a
structured mesh (around × through × along, the nodes on the true circles), NLGEOM,
*PLASTIC with no hardening, *RIGID BODY on the tip section. The study refines the
element length along until the load at 10 mm of travel changes by less than 2 %
(``--through``: one element through the wall, or more), and checks the wall with twice
the elements through it, the circumference with twice the elements around and the path
with half the largest increment. With one element through the wall its 2 Gauss points
through the thickness carry 2/√3 of a fully plastic section's moment (σy t²/4); with
two or more, split at the mid-surface, exactly that. Scratch decks and outputs
go to ``--work`` (outside the repo); the JSON keeps each run's force–travel curve.
"""
from __future__ import annotations

import argparse
import hashlib
import json
import math
import os
import re
import subprocess
import time
from pathlib import Path

import numpy as np

from meshes.blank import dimple as dimpled, stations

D, T, LENGTH, E, NU, YIELD = 30.0, 0.3, 150.0, 200e3, 0.3, 250.0
TRAVEL = 25.0                                  # mm, the tip's transverse travel
DATA = Path(__file__).resolve().parent / "data" / "limit_point.json"
# The series with two elements through the wall (a plastic hinge's moment exact; C3D20R one through: 1.155 of
# it), run by `make limit-point-reference` after the one above: the reference of the benchmark and options.
TWO_THROUGH = DATA.with_name("limit_point_two_through.json")
# The dimpled series (`--dimpled`): the same problem with a seeded imperfection, 0.1 t outward on the compressed crown
# where the second fold forms (6–7 mm from the base), so that every mesh folds on the same branch.
DIMPLE = (-0.03, 6.5, 1.5)                     # depth, at, width (mm), meshes.blank.dimple
DIMPLED = DATA.with_name("limit_point_dimple.json")
TOLERANCE = 0.02                               # convergence: F(10 mm) of the two finest meshes along
# The study: sizes along (mm) near the base, each meshed so to FINE_LENGTHS mm (the coarse two ran first
# with 40 mm: the kink turned out to lie within 10 mm of the base), the checks' meshes.
SIZES, FINE_LENGTHS = (2.5, 1.25, 0.625, 0.3125, 0.15625), (40.0, 40.0, 20.0, 20.0, 20.0)
TRAVELS = (25.0, 25.0, 25.0, 25.0, 11.0)       # the finest only past 10 mm (F25 from the finest reaching 25)
THROUGH_CHECK = (2.5, 40.0)
AROUND_CHECK = (128, 0.3125, 20.0, 11.0)       # elements around, size and fine length along, travel (mm)
INCREMENT_CHECK = (0.3125, 20.0, 11.0, 0.015)   # size, fine length, travel (mm), the largest increment (of 25 mm)
CHECKS = ("through_check", "around_check", "increment_check")


def mesh(around: int, through: int, along):
    """Nodes (n, 3) and C3D20 connectivity (e, 20), 1-based, of the z ≥ 0 half tube:
    ``around`` elements over the full circumference (half of them modelled), ``through``
    the wall, ``along`` the length (a number of equal elements, or the element
    boundaries along x, mm). Node grid (i radial, j around, k axial) at twice the
    element counts; a node exists where at most one index is odd; mid-side nodes
    halfway along."""
    bounds = np.linspace(0.0, LENGTH, along + 1) if np.ndim(along) == 0 else np.asarray(along, float)
    along = len(bounds) - 1
    xs = np.empty(2 * along + 1)
    xs[::2], xs[1::2] = bounds, 0.5 * (bounds[1:] + bounds[:-1])
    na = around // 2
    ni, nj, nk = 2 * through + 1, 2 * na + 1, 2 * along + 1
    i, j, k = np.meshgrid(np.arange(ni), np.arange(nj), np.arange(nk), indexing="ij")
    used = (i % 2 + j % 2 + k % 2) <= 1
    ids = np.zeros(used.shape, dtype=np.int64)
    ids[used] = np.arange(1, used.sum() + 1)
    ri = D / 2 - T
    r = ri + T * i[used] / (ni - 1)
    theta = math.pi * j[used] / (nj - 1)        # from +y towards +z
    x = xs[k[used]]
    nodes = np.c_[x, r * np.cos(theta), r * np.sin(theta)]
    # local (ξ, η, ζ) = (radial, around, axial): right-handed for θ from +y to +z
    corners = [(0, 0, 0), (2, 0, 0), (2, 2, 0), (0, 2, 0), (0, 0, 2), (2, 0, 2), (2, 2, 2), (0, 2, 2)]
    edges = [(1, 0, 0), (2, 1, 0), (1, 2, 0), (0, 1, 0), (1, 0, 2), (2, 1, 2), (1, 2, 2), (0, 1, 2),
             (0, 0, 1), (2, 0, 1), (2, 2, 1), (0, 2, 1)]
    a, b, c = np.meshgrid(2 * np.arange(through), 2 * np.arange(na), 2 * np.arange(along), indexing="ij")
    a, b, c = a.ravel(), b.ravel(), c.ravel()
    elements = np.stack([ids[a + p, b + q, c + s] for p, q, s in corners + edges], axis=1)
    return nodes, elements


def _lines(values, per_line: int = 16) -> str:
    values = list(values)
    return "\n".join(", ".join(str(v) for v in values[n:n + per_line]) for n in range(0, len(values), per_line))


def deck(around: int, through: int, along, increment: float = 0.004, max_increment: float = 0.03,
         travel: float = TRAVEL, dimple: tuple | None = None) -> str:
    """The CalculiX input deck (text); ``along`` as in :func:`mesh`, the tip driven to
    ``travel`` mm. Increments in fractions of 25 mm (automatic between the first and the
    largest). ``dimple`` (depth, at, width) mm: the nodes moved by
    :func:`meshes.blank.dimple`, as the project's blank with that dimple."""
    scale = TRAVEL / travel
    increment, max_increment = increment * scale, max_increment * scale
    nodes, elements = mesh(around, through, along)
    if dimple is not None:
        nodes = dimpled(nodes, *dimple)
    n = len(nodes)
    ref, rot = n + 1, n + 2
    x, z = nodes[:, 0], nodes[:, 2]
    base = np.flatnonzero(np.isclose(x, 0.0)) + 1
    tip = np.flatnonzero(np.isclose(x, LENGTH)) + 1
    cut = np.flatnonzero(np.isclose(z, 0.0, atol=1e-9) & ~np.isclose(x, 0.0) & ~np.isclose(x, LENGTH)) + 1
    node_lines = "\n".join(f"{k + 1}, {p[0]:.12g}, {p[1]:.12g}, {p[2]:.12g}" for k, p in enumerate(nodes))
    element_lines = "\n".join(f"{e + 1}, " + ", ".join(str(v) for v in conn[:15]) + ",\n" +
                              ", ".join(str(v) for v in conn[15:]) for e, conn in enumerate(elements))
    return f"""** limit-point reference: cantilever tube D {D} t {T} L {LENGTH}, half model z >= 0
** {around} around (full circumference), {through} through, {along} along; C3D20R
*NODE, NSET=NALL
{node_lines}
{ref}, {LENGTH}, 0., 0.
{rot}, {LENGTH}, 0., 0.
*ELEMENT, TYPE=C3D20R, ELSET=TUBE
{element_lines}
*NSET, NSET=BASE
{_lines(base)}
*NSET, NSET=TIP
{_lines(tip)}
*NSET, NSET=CUT
{_lines(cut)}
*NSET, NSET=REF
{ref}
*NSET, NSET=ROT
{rot}
*MATERIAL, NAME=STEEL
*ELASTIC
{E:g}, {NU:g}
*PLASTIC
{YIELD:g}, 0.
*SOLID SECTION, ELSET=TUBE, MATERIAL=STEEL
*RIGID BODY, NSET=TIP, REF NODE={ref}, ROT NODE={rot}
*BOUNDARY
BASE, 1, 3
CUT, 3, 3
REF, 3, 3
ROT, 1, 2
*STEP, NLGEOM, INC=100000
*STATIC
{increment:g}, 1., 1e-7, {max_increment:g}
*BOUNDARY
REF, 2, 2, {-travel:g}
*NODE PRINT, NSET=REF
U, RF
*NODE PRINT, NSET=ROT
U
*END STEP
"""


_BLOCK = re.compile(r"^\s*(displacements|forces) \(.*?\) for set (\w+) and time\s+(\S+)", re.M)


def read_dat(path: Path) -> dict:
    """Travel (mm), whole-tube force along −y (N), tip rotation (rad) and time of each
    converged increment from the .dat file."""
    text = Path(path).read_text()
    rows: dict[float, dict] = {}
    for m in _BLOCK.finditer(text):
        kind, nset, t = m.group(1), m.group(2).upper(), float(m.group(3))
        if nset not in ("REF", "ROT"):
            continue
        line = text[m.end():].lstrip("\n").splitlines()[0].split()
        if len(line) < 4:          # the block's first data line after a blank line
            line = [s for s in text[m.end():].splitlines() if s.strip()][0].split()
        values = [float(v) for v in line[1:4]]
        rows.setdefault(t, {})[(kind, nset)] = values
    keys = {("displacements", "REF"), ("forces", "REF"), ("displacements", "ROT")}
    times = sorted(t for t, r in rows.items() if keys <= set(r))
    travel = np.array([-rows[t]["displacements", "REF"][1] for t in times])
    force = np.array([-2 * rows[t]["forces", "REF"][1] for t in times])
    rotation = np.array([rows[t]["displacements", "ROT"][2] for t in times])
    return {"time": times, "travel_mm": travel, "force_N": force, "rotation_rad": rotation}


def summarise(curve: dict) -> dict:
    """Peak load (N) and its travel (mm), the loads at 10 and 25 mm (linear interpolation)."""
    d, f = np.r_[0.0, curve["travel_mm"]], np.r_[0.0, curve["force_N"]]
    k = int(np.argmax(f))
    return {"peak_N": float(f[k]), "peak_travel_mm": float(d[k]),
            "F10_N": float(np.interp(10.0, d, f)) if d[-1] >= 10.0 else float("nan"),
            "F25_N": float(np.interp(25.0, d, f)) if d[-1] >= 25.0 - 1e-6 else float("nan"),
            "reached_mm": float(d[-1])}


def ccx_version() -> str:
    out = subprocess.run(["ccx", "-v"], capture_output=True, text=True).stdout
    return " ".join(out.split())


def run(around: int, through: int, along, work: Path, name: str | None = None, known: dict | None = None,
        **kw) -> dict:
    """Write the deck into ``work``, run ccx (one thread), read its curve. A run whose
    deck is unchanged is taken from ``known`` (deck digest → run, e.g. the data file's
    runs) or read back from ``work`` (name.json) instead of run again."""
    work.mkdir(parents=True, exist_ok=True)
    n_along = along if np.ndim(along) == 0 else len(along) - 1
    name = name or f"tube_a{around}_t{through}_l{n_along}"
    text = deck(around, through, along, **kw)
    digest = hashlib.sha256(text.encode()).hexdigest()
    if digest in (known or {}):       # the run's own record, not a check's comparisons; the data file writes NaN as "nan"
        return {**{k: v for k, v in known[digest].items() if not k.endswith("_change")},
                **{k: float(known[digest][k]) for k in ("peak_N", "F10_N", "F25_N")}}
    saved = work / f"{name}.json"
    if saved.exists() and json.loads(saved.read_text()).get("deck_sha256") == digest:
        return json.loads(saved.read_text())
    (work / f"{name}.inp").write_text(text)
    env = dict(os.environ, OMP_NUM_THREADS="1", CCX_NPROC_EQUATION_SOLVER="1")
    t0 = time.perf_counter()
    with open(work / f"{name}.log", "w") as log:
        subprocess.run(["ccx", "-i", name], cwd=work, stdout=log, stderr=subprocess.STDOUT, env=env)
    elapsed = time.perf_counter() - t0
    curve = read_dat(work / f"{name}.dat")
    nodes, elements = mesh(around, through, along)
    sizes = np.diff(np.linspace(0, LENGTH, along + 1) if np.ndim(along) == 0 else along)
    iterations = sum(1 for line in (work / f"{name}.cvg").read_text().splitlines()[4:] if line.strip())
    result = {"around": around, "through": through, "along": n_along, "element_along_mm": float(sizes.min()),
              "element_along_max_mm": float(sizes.max()), "element_around_mm": math.pi * D / around,
              "nodes": len(nodes), "elements": len(elements), "time_s": elapsed, "iterations": iterations,
              "increments": len(curve["time"]), **summarise(curve),
              "curve": {"travel_mm": curve["travel_mm"].round(4).tolist(),
                        "force_N": curve["force_N"].round(3).tolist()}, "deck_sha256": digest}
    saved.write_text(json.dumps(result))
    return result


def run_name(around: int, through: int, size: float, fine: float, travel: float, max_increment=None,
             dimple: tuple | None = None) -> str:
    """The scratch name of a study run in ``--work``."""
    return (f"a{around}_t{through}_h{size:g}_f{fine:g}" + ("" if travel == TRAVEL else f"_d{travel:g}")
            + ("" if max_increment is None else f"_m{max_increment:g}")
            + ("" if dimple is None else "_dimple" + "_".join(f"{v:g}" for v in dimple)))


def check(around: int, through: int, size: float, fine: float, travel: float, max_increment, runs: list,
          work: Path, known: dict, dimple: tuple | None = None) -> dict:
    """A run beside the study's run of the same ``size`` and ``fine`` length along (mm),
    ``around`` × ``through`` elements, to ``travel`` mm, with its largest increment
    ``max_increment`` (of 25 mm; None: the study's), and its relative changes against it."""
    kw = ({} if max_increment is None else {"max_increment": max_increment}) | {"dimple": dimple}
    name = run_name(around, through, size, fine, travel, max_increment, dimple)
    r = run(around, through, stations(LENGTH, size, fine), work, name=name, known=known, travel=travel, **kw)
    same = next(s for s in runs if s["element_along_mm"] == size and s["fine_length_mm"] == fine)
    r.update(fine_length_mm=fine, **{f"{k}_change": r[f"{k}_N"] / same[f"{k}_N"] - 1
                                     for k in ("peak", "F10", "F25")[:3 if travel >= TRAVEL else 2]})
    print(f"{around} x {through}, {size:g} mm along to {fine:g} mm" + ("" if max_increment is None else
          f", largest increment {max_increment:g}") + f": peak {r['peak_N']:.2f} N, F10 {r['F10_N']:.2f}, "
          f"F25 {r['F25_N']:.2f} N, {r['time_s']:.0f} s", flush=True)
    return r


def main(argv=None) -> int:
    from orchestrator.output import write_json

    ap = argparse.ArgumentParser(prog="python3 -m orchestrator.studies.limit_point_reference",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/limit-point-ccx"), help="scratch folder for ccx")
    ap.add_argument("--out", type=Path, default=DATA)
    ap.add_argument("--around", type=int, default=64)
    ap.add_argument("--through", type=int, default=1,
                    help="elements through the wall of the study's runs (its through check: twice as many)")
    ap.add_argument("--sizes", type=float, nargs="+", default=list(SIZES),
                    help="element lengths along near the base (mm), coarsest first")
    ap.add_argument("--fine-lengths", type=float, nargs="+", default=list(FINE_LENGTHS),
                    help="per size: mm from the base meshed at the size, graded to 5 mm beyond")
    ap.add_argument("--travels", type=float, nargs="+", default=list(TRAVELS), help="per size: tip travel (mm)")
    ap.add_argument("--through-check", type=float, nargs=2, default=list(THROUGH_CHECK), metavar=("SIZE", "FINE"),
                    help="the mesh of the through check, twice the elements through the wall (size and fine length, mm; 0 0: none)")
    ap.add_argument("--around-check", type=float, nargs=4, default=list(AROUND_CHECK),
                    metavar=("AROUND", "SIZE", "FINE", "TRAVEL"),
                    help="the finer-around check: elements around, size and fine length along, travel (mm; size 0: "
                         "none); compared with the study's run of that size and fine length")
    ap.add_argument("--increment-check", type=float, nargs=4, default=list(INCREMENT_CHECK),
                    metavar=("SIZE", "FINE", "TRAVEL", "MAX_INCREMENT"),
                    help="the smaller-increment check: size and fine length along, travel (mm), the largest increment "
                         "(a fraction of 25 mm; the study's: 0.03); size 0: none")
    ap.add_argument("--dimpled", action="store_true",
                    help=f"every run with the seeded imperfection DIMPLE = {DIMPLE} (depth, at, width mm; "
                         f"meshes.blank.dimple)")
    a = ap.parse_args(argv)
    dimple = DIMPLE if a.dimpled else None
    known = {}           # the runs of this study's file and of the default one (another --through's checks)
    for path in {DATA, a.out}:
        old = json.loads(path.read_text()) if path.exists() else {}
        known.update({r["deck_sha256"]: r for r in old.get("runs", []) + [old.get(c) or {} for c in CHECKS] if r})
    runs = []
    for size, fine, travel in zip(a.sizes, a.fine_lengths, a.travels, strict=True):
        r = run(a.around, a.through, stations(LENGTH, size, fine), a.work,
                name=run_name(a.around, a.through, size, fine, travel, dimple=dimple), known=known, travel=travel,
                dimple=dimple)
        runs.append({**r, "fine_length_mm": fine})
        print(f"{a.around} x {a.through}, {size:g} mm along to {fine:g} mm ({r['along']} along): peak {r['peak_N']:.2f} N "
              f"at {r['peak_travel_mm']:.2f} mm, F10 {r['F10_N']:.2f}, F25 {r['F25_N']:.2f} N, "
              f"{r['time_s']:.0f} s", flush=True)
    checks = {}
    meshes = ((a.around, 2 * a.through, *a.through_check, TRAVEL, None),
              (a.around_check[0], a.through, *a.around_check[1:], None), (a.around, a.through, *a.increment_check))
    for key, (around, through, size, fine, travel, step) in zip(CHECKS, meshes):
        if size > 0:
            checks[key] = check(int(around), int(through), size, fine, travel, step, runs, a.work, known, dimple)
    full = [r for r in runs if r["reached_mm"] >= TRAVEL - 1e-6]
    change = {k: rs[-1][f"{k}_N"] / rs[-2][f"{k}_N"] - 1 if len(rs) > 1 else math.nan
              for k, rs in (("peak", runs), ("F10", runs), ("F25", full))}
    keys = ("around", "through", "along", "element_along_mm", "fine_length_mm")
    write_json(a.out, {
        "problem": __doc__.split("\n\n")[1], "code": ccx_version(), "element": "C3D20R",
        "units": {"length": "mm", "force": "N (whole tube)"},
        "dimple_mm": None if dimple is None else {"depth": dimple[0], "at": dimple[1], "width": dimple[2]},
        "mesh": f"{a.around} around (full circumference), {a.through} through the wall, graded along: each run's size from the base to its "
                f"fine_length_mm, then x1.2 per element up to 5 mm",
        "reference": {"peak_N": runs[-1]["peak_N"], "peak_travel_mm": runs[-1]["peak_travel_mm"],
                      "F10_N": runs[-1]["F10_N"], "F25_N": full[-1]["F25_N"] if full else math.nan,
                      "mesh": {k: runs[-1][k] for k in keys},
                      "mesh_F25": {k: full[-1][k] for k in keys} if full else None},
        "convergence": {"criterion": "F10 of the two finest meshes along within 2 %", "changes": change,
                        "converged": abs(change["F10"]) < TOLERANCE},
        "runs": runs, **{key: checks.get(key) for key in CHECKS}})
    print(f"wrote {a.out}: changes between the two finest {change}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
