"""``make validate-fem`` (``python3 -m orchestrator validate-fem``): the tube model's benchmarks against analytic solutions
and, past the limit point, against a CalculiX reference (limit_point).

Writes runs/validate-fem/results.json as {"benchmarks": [{"name", "error", "tolerance",
"dofs", "time_s", ...}]} and prints a table. ``--coarse`` runs the meshes of the tests.
Exit code 1 if any benchmark misses its tolerance.
"""
from __future__ import annotations

import argparse
from pathlib import Path

from orchestrator.studies import fem_benchmarks as benchmarks
from orchestrator.output import write_json

BENCHMARKS = ["pressurised_cylinder", "cantilever_tube", "pinched_ring", "uniaxial_hardening", "plastic_moment",
              "die_contact", "force_transfer", "half_model", "limit_point"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator validate-fem", description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path("runs/validate-fem"))
    ap.add_argument("--coarse", action="store_true", help="the faster meshes of make test")
    ap.add_argument("--only", nargs="+", choices=BENCHMARKS, default=BENCHMARKS)
    a = ap.parse_args(argv)
    records = []
    print(f"{'benchmark':22s} {'error':>12s} {'tolerance':>10s} {'dofs':>8s} {'time (s)':>9s}")
    for name in a.only:
        r = getattr(benchmarks, name)(fine=not a.coarse)
        records.append(r)
        print(f"{r['name']:22s} {r['error']:12.3e} {r['tolerance']:10.0e} {r['dofs']:8d} {r['time_s']:9.1f}"
              f"  {'ok' if r['passed'] else 'FAILED'}", flush=True)
    a.out.mkdir(parents=True, exist_ok=True)
    write_json(a.out / "results.json", {"benchmarks": records, "mesh": "coarse" if a.coarse else "fine"})
    print(f"wrote {a.out / 'results.json'}")
    return 0 if all(r["passed"] for r in records) else 1


if __name__ == "__main__":
    raise SystemExit(main())
