"""The tube past its limit point: the project's element and mesh options against the CalculiX
reference (orchestrator/studies/data/limit_point_two_through.json).

``python3 -m orchestrator.studies.limit_point_options`` (``make limit-point-options``,
long) runs :func:`orchestrator.studies.fem_benchmarks.tip_driven_cantilever` for each
option, one after another, and writes orchestrator/studies/data/limit_point_options.json:
per option the peak load, F(10 mm), F(25 mm) and their errors against the reference,
Newton iterations and the time per iteration (s), and the force–travel curve. Runs
already in ``--work`` or in that file (same options) are taken from there, not run
again, and the file keeps the options not run now, their errors against the current
reference. ``--dimpled``: the options marked so on the dimpled problem (the seeded
imperfection of the CalculiX series orchestrator/studies/data/limit_point_dimple.json),
against that series, into limit_point_options_dimple.json. Units mm, N.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from orchestrator.studies.limit_point_reference import DIMPLE, DIMPLED, TWO_THROUGH

OUT = TWO_THROUGH.with_name("limit_point_options.json")
OUT_DIMPLED = TWO_THROUGH.with_name("limit_point_options_dimple.json")

# name → tip_driven_cantilever options; 32 around and 50 along (3 mm) are the default elbow's size, the graded
# two-through selective_32_t2_g0.3125 cases/elbow-fine.toml's element (fem_benchmarks.LIMIT_POINT_ELEMENT)
OPTIONS = {
    "full_32x50": dict(around=32, along=50),
    "full_64x50": dict(around=64, along=50),
    "selective_32x50": dict(around=32, along=50, volumetric_degree=2),
    "gauss5_32x50": dict(around=32, along=50, quadrature_degree=8),
    "two_through_32x50": dict(around=32, along=50, through=2),
    "full_32x100": dict(around=32, along=100),
    "selective_32x100": dict(around=32, along=100, volumetric_degree=2),
    # graded as the reference: the size from the base to 20 mm (where the kink forms), then x1.2 up to 5 mm
    "selective_32_g0.625": dict(around=32, grading=(0.625, 20.0), volumetric_degree=2),
    "full_32_g0.625": dict(around=32, grading=(0.625, 20.0)),
    "selective_32_g1.25": dict(around=32, grading=(1.25, 20.0), volumetric_degree=2),
    "selective_32_g0.3125": dict(around=32, grading=(0.3125, 20.0), volumetric_degree=2),
    # two elements through the wall: the fully plastic section's moment exact (one: 3 Gauss points, 0.86 of it)
    "selective_32_t2_g0.625": dict(around=32, through=2, grading=(0.625, 20.0), volumetric_degree=2),
    "selective_32_t2_g0.3125": dict(around=32, through=2, grading=(0.3125, 20.0), volumetric_degree=2),
}


# the options run on the dimpled problem too (--dimpled), as name_dimple
DIMPLED_OPTIONS = {f"{name}_dimple": OPTIONS[name] | {"dimple": DIMPLE}
                   for name in ("selective_32_t2_g0.625", "selective_32_t2_g0.3125")}


def errors(result: dict, reference: dict) -> dict:
    """Relative errors of the loads (NaN where the reference has none: the data files write NaN as "nan")."""
    return {k: float(result[f"{k}_N"]) / float(reference[f"{k}_N"]) - 1 for k in ("peak", "F10", "F25")}


def main(argv=None) -> int:
    from orchestrator.output import write_json
    from orchestrator.studies.fem_benchmarks import tip_driven_cantilever

    ap = argparse.ArgumentParser(prog="python3 -m orchestrator.studies.limit_point_options",
                                 description=__doc__.splitlines()[0])
    ap.add_argument("--work", type=Path, default=Path("/tmp/limit-point-options"))
    ap.add_argument("--dimpled", action="store_true", help="the dimpled problem's options and reference")
    ap.add_argument("--out", type=Path, default=None, help=f"default {OUT.name} (--dimpled: {OUT_DIMPLED.name})")
    ap.add_argument("--only", nargs="+", choices=list(OPTIONS) + list(DIMPLED_OPTIONS), default=None)
    ap.add_argument("--reference", type=Path, default=None, help="the reference JSON (default: the problem's series)")
    a = ap.parse_args(argv)
    options = DIMPLED_OPTIONS if a.dimpled else OPTIONS
    a.only = a.only or list(options)
    if not set(a.only) <= set(options):
        ap.error(f"--only: {sorted(set(a.only) - set(options))} are not options of the "
                 f"{'dimpled' if a.dimpled else 'plain'} problem (--dimpled selects the other)")
    a.out = a.out or (OUT_DIMPLED if a.dimpled else OUT)
    a.reference = a.reference or (DIMPLED if a.dimpled else TWO_THROUGH)
    if not a.reference.is_file():
        ap.error(f"--reference: {a.reference} does not exist (`make limit-point-reference` writes it)")
    reference = json.loads(a.reference.read_text())["reference"]
    a.work.mkdir(parents=True, exist_ok=True)
    table = json.loads(a.out.read_text())["options"] if a.out.exists() else {}
    for r in table.values():
        r["errors"] = errors(r, reference)
    print(f"{'option':22s} {'dofs':>7s} {'peak':>8s} {'F10':>8s} {'F25':>8s} {'s/it':>6s} {'its':>5s}")
    for name in a.only:
        saved = a.work / f"{name}.json"
        chosen = json.loads(json.dumps(options[name]))       # as saved: tuples become lists
        if saved.exists() and json.loads(saved.read_text()).get("options") == chosen:
            r = json.loads(saved.read_text())
        elif table.get(name, {}).get("options") == chosen:
            r = {**table[name], **table[name]["curve"]}
        else:
            r = {**tip_driven_cantilever(**options[name]), "options": options[name]}
            saved.write_text(json.dumps(r))
        e = errors(r, reference)
        table[name] = {**{k: r[k] for k in ("options", "dofs", "peak_N", "peak_travel_mm", "F10_N", "F25_N",
                                            "newton_iterations", "time_per_iteration_s", "time_s")},
                       "errors": e, "curve": {"travel_mm": [round(v, 4) for v in r["travel_mm"]],
                                              "force_N": [round(v, 3) for v in r["force_N"]]}}
        print(f"{name:22s} {r['dofs']:7d} {e['peak']:+8.2%} {e['F10']:+8.2%} {e['F25']:+8.2%} "
              f"{r['time_per_iteration_s']:6.2f} {r['newton_iterations']:5d}", flush=True)
    write_json(a.out, {"reference": reference, "options": table})
    print(f"wrote {a.out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
