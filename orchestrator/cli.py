"""Command line: ``python3 -m orchestrator COMMAND ...``, one entry point for runs and
studies: validate, run, compare, tradeoff, extremes, filler-study, the solver studies
(:data:`orchestrator.studies.SOLVER_STUDIES`: bench-accel, validate-fem, perf-fem,
push-bend; their options after the command, ``COMMAND --help``) and dem-script.

Exit codes: 0 ok, 1 runtime failure, 2 bad input.
"""
from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

from orchestrator.case import CaseError, default_settings, load_case
from orchestrator.studies import SOLVER_STUDIES
from orchestrator.supervisor import (EXIT_BAD_INPUT, EXIT_FAILED, EXIT_OK, WORKER_BUG, SolverError,
                                     mpi_rank, run_worker)


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="python3 -m orchestrator",
                                 description="Granular-media push-bending: LIGGGHTS DEM (+ dolfinx FEM).")
    sub = ap.add_subparsers(dest="cmd", required=True, metavar="COMMAND")
    v = sub.add_parser("validate", help="check case files; exit 0, or 2 with the problems",
                       description="Check case files. Exit 0 if every one can run, 2 with one line per problem.")
    v.add_argument("cases", type=Path, nargs="+", help="case files (TOML), e.g. cases/*.toml")
    r = sub.add_parser("run", help="run a case and write DIR/summary.json",
                       description="Validate and run a case. Writes summary.json, history.h5, plots "
                                   "and the LIGGGHTS log into the output folder.")
    r.add_argument("case", type=Path, help="case file (TOML)")
    r.add_argument("--out", type=Path, default=None, help="output folder (default runs/<case name>)")
    r.add_argument("--resume", action="store_true",
                   help="continue from the last checkpoint in the output folder (coupled scenes write one "
                        "after every increment); the case may differ only in its [output] section")
    c = sub.add_parser("compare", help="plot runs of one case side by side",
                       description="Plot finished runs of one case side by side: force against stroke, "
                                   "wall time per increment and cumulative, unbalanced ratio; writes the PNG "
                                   "and a JSON table beside it.")
    c.add_argument("runs", type=Path, nargs="+", help="run folders (with summary.json and history.h5)")
    c.add_argument("--out", type=Path, default=Path("runs/compare.png"), help="PNG file (default runs/compare.png)")
    c.add_argument("--table", type=Path, default=None,
                   help="also a JSON table by accelerator mode: wall_time_s, cpu_time_min, forming_force_N "
                        "(e.g. table.json)")
    p = sub.add_parser("report", help="an elbow run's increments as a table (Markdown)",
                       description="Print an elbow run's increments as one Markdown table (stroke, bend, "
                                   "forming force, ovality, thickness, energy residual, die penetration, "
                                   "wrinkle, interface solves, wall time), running or finished.")
    p.add_argument("run", type=Path, help="run folder (with summary.json, history.h5, checkpoint/)")
    p.add_argument("--every", type=int, default=1, help="every N-th increment and the last (default 1)")
    p.add_argument("--out", type=Path, default=None, help="also write the table to this file")
    t = sub.add_parser("tradeoff", help="sweep settings of a case: wall time against error, Pareto plot",
                       description="Run a case with settings varied one at a time around their finest "
                                   "values (and all at their coarsest), measure wall time and the error "
                                   "against the finest run; writes DIR/table.json and DIR/tradeoff.png.")
    t.add_argument("case", type=Path, help="case file (TOML)")
    t.add_argument("--vary", nargs="+", action="append", metavar=("KEY", "VALUE"), required=True,
                   help="a setting (section.key) and its values, the finest first, "
                        "e.g. --vary load.increments 8 4 2 (repeatable)")
    t.add_argument("--set", nargs=2, action="append", default=[], metavar=("KEY", "VALUE"),
                   help="a setting changed in every run of the sweep, e.g. --set load.stroke '7.85 mm'")
    t.add_argument("--out", type=Path, default=None, help="output folder (default runs/tradeoff-<case name>)")
    x = sub.add_parser("extremes", help="the elbow at the edges of the process window: results.json and a table",
                       description="Run the short coupled elbow with its settings at the edges of the process "
                                   "window, one at a time (orchestrator.studies.extremes); writes DIR/results.json and "
                                   "DIR/extremes.png.")
    x.add_argument("--out", type=Path, default=Path("runs/extremes"), help="output folder (default runs/extremes)")
    x.add_argument("--only", nargs="+", default=None, metavar="LABEL", help="only these cases, e.g. default kn/10")
    x.add_argument("--time-limit", type=float, default=None, help="s per case (default 1800)")
    f = sub.add_parser("filler-study", help="the elbow at the filler's real stiffness: kn sweep, or the strong "
                                            "scheme's independence of its settings",
                       description="stiffness: cases/elbow-small.toml strongly coupled at kn 2e5, 2e6, 2e7 N/m and "
                                   "the material's (Hertz), and staggered at 2e7; scheme: the same cut to 6 mm at "
                                   "the material's stiffness, the coupling's tolerances x0.5 and x2 and the "
                                   "increment halved (orchestrator.studies.filler). Writes DIR/results.json "
                                   "(and DIR/stiffness.png).")
    f.add_argument("study", choices=["stiffness", "scheme"])
    f.add_argument("--out", type=Path, default=None, help="output folder (default runs/kn-sweep or "
                                                          "runs/scheme-independence, as the make targets)")
    f.add_argument("--time-limit", type=float, default=None, help="s per run (default 3600)")
    f.add_argument("--only", nargs="+", default=None, metavar="LABEL", help="only these runs, e.g. material")
    for name, (_, text) in SOLVER_STUDIES.items():
        sub.add_parser(name, help=text, add_help=False)
    d = sub.add_parser("dem-script", help="run a plain LIGGGHTS input deck through the binding",
                       description="Run an ordinary LIGGGHTS input file in-process through libliggghts, "
                                   "with the same screen and log output as the liggghts binary.")
    d.add_argument("deck", type=Path, help="LIGGGHTS input file")
    d.add_argument("--log", type=Path, default=Path("log.liggghts"), help="log file (default log.liggghts)")
    return ap


def _report(text: str):
    if mpi_rank() == 0:
        print(text, file=sys.stderr, flush=True)


def _validate(case: Path) -> int:
    try:
        load_case(case)
    except CaseError as e:
        _report("\n".join(f"{case}: {m}" for m in e.messages))
        return EXIT_BAD_INPUT
    return EXIT_OK


def _check_disk(case_path: Path, out: Path) -> int:
    """Free space in ``out`` for the run's outputs (Case.output_bytes)."""
    import shutil

    need, free = load_case(case_path).output_bytes(), shutil.disk_usage(out).free
    if free < need:
        _report(f"--out {out}: {free / 1e6:.0f} MB free, the outputs of {case_path} need up to about "
                f"{need / 1e6:.0f} MB; free some space or choose another folder")
        return EXIT_BAD_INPUT
    return EXIT_OK


def _check_resume(case_path: Path, out: Path) -> int:
    """A resumable run: a coupled scene, a complete checkpoint of this tool in ``out``,
    the same case apart from checkpoint.SAFE_SECTIONS."""
    import json

    from orchestrator import checkpoint

    case = load_case(case_path)
    if case.scene not in ("bulge", "elbow"):
        _report(f"--resume: the DEM-only scene {case.scene!r} writes no checkpoints (the coupled scenes bulge "
                "and elbow do); run it again without --resume")
        return EXIT_BAD_INPUT
    try:
        point = checkpoint.latest(out, arrays=False)
    except checkpoint.CheckpointError as e:
        _report(str(e))
        return EXIT_BAD_INPUT
    changed = checkpoint.changes(point.case, json.loads(case.json()), default_settings())
    if changed:
        _report(f"--resume: {case_path} differs from the case of the checkpoint in {point.folder} in: "
                f"{', '.join(changed)} (a resumed run may change only "
                f"{', '.join(f'[{s}]' for s in checkpoint.SAFE_SECTIONS)}); run it afresh without --resume")
        return EXIT_BAD_INPUT
    return EXIT_OK


def _failed(out: Path, reason: str):
    """Mark the run failed in summary.json, keeping whatever the run already wrote."""
    from orchestrator.output import write_json
    import json

    summary = {}
    path = out / "summary.json"
    if path.is_file():
        try:
            summary = json.loads(path.read_text())
        except ValueError:
            summary = {}
    summary.update({"status": "failed", "reason": reason})
    write_json(path, summary)


def _supervise(args: list[str], logs: list[Path], out: Path | None) -> int:
    try:
        code = run_worker(args, logs)
    except SolverError as e:
        liggghts = e.text.startswith("ERROR")     # LIGGGHTS' own message, else how the process ended
        _report(f"error: {'LIGGGHTS stopped the run' if liggghts else 'the run stopped'}: {e.text}")
        if out is not None and mpi_rank() == 0:
            _failed(out, f"LIGGGHTS: {e.text}" if liggghts else e.text)
        return EXIT_FAILED
    if code == WORKER_BUG:
        _report("error: internal error in the orchestrator (traceback above)")
    return {EXIT_OK: EXIT_OK, EXIT_BAD_INPUT: EXIT_BAD_INPUT}.get(code, EXIT_FAILED)


def _warnings(out: Path):
    """The run's warnings (summary.json), repeated at its end where they are seen."""
    import json

    path = out / "summary.json"
    if mpi_rank() != 0 or not path.is_file():
        return
    try:
        summary = json.loads(path.read_text())
    except ValueError:
        return
    for part in ("relaxation", "interface", "fem_resolution"):
        warning = (summary.get(part) or {}).get("warning")
        if warning:
            _report(f"warning: {warning}")


def _setting(text: str):
    """A --vary value: a TOML literal (number, boolean, quoted string), else the text as a string."""
    import tomllib

    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _run_report(a) -> int:
    from orchestrator.report import ReportError, markdown
    if a.every < 1:
        _report(f"report: --every {a.every}: must be 1 or more")
        return EXIT_BAD_INPUT
    try:
        text = markdown(a.run, a.every)
    except ReportError as e:
        _report(f"report: {e}")
        return EXIT_BAD_INPUT
    print(text, end="")
    if a.out is not None:
        a.out.parent.mkdir(parents=True, exist_ok=True)
        a.out.write_text(text)
    return EXIT_OK


def _tradeoff(a) -> int:
    from orchestrator.studies.tradeoff import report, sweep

    code = _validate(a.case)
    if code != EXIT_OK:
        return code
    bad = [v[0] for v in a.vary if len(v) < 2]
    if bad:
        _report(f"--vary {bad[0]}: give the setting and at least one value, the finest first")
        return EXIT_BAD_INPUT
    out = a.out or Path("runs") / f"tradeoff-{a.case.stem}"
    try:
        rows = sweep(a.case, {v[0]: [_setting(x) for x in v[1:]] for v in a.vary}, out,
                     fixed={k: _setting(v) for k, v in a.set})
    except CaseError as e:
        _report("\n".join(f"{a.case}: {m}" for m in e.messages))
        return EXIT_BAD_INPUT
    except RuntimeError as e:
        _report(f"tradeoff: {e}")
        return EXIT_FAILED
    report(rows, out)
    return EXIT_OK


def _extremes(a) -> int:
    from orchestrator.studies import extremes

    if a.time_limit is not None and not a.time_limit > 0:
        _report(f"--time-limit {a.time_limit:g}: must be > 0 (s)")
        return EXIT_BAD_INPUT
    try:
        rows = extremes.run_all(a.out, a.only, a.time_limit or extremes.TIME_LIMIT)
    except CaseError as e:
        _report("\n".join(e.messages))
        return EXIT_BAD_INPUT
    extremes.report(rows, a.out)
    return EXIT_OK


def _filler_study(a) -> int:
    from orchestrator.studies import filler

    if a.time_limit is not None and not a.time_limit > 0:
        _report(f"--time-limit {a.time_limit:g}: must be > 0 (s)")
        return EXIT_BAD_INPUT
    try:
        results = filler.study(a.study, a.out or Path(filler.OUT[a.study]), a.time_limit or filler.TIME_LIMIT,
                               a.only)
    except CaseError as e:
        _report("\n".join(e.messages))
        return EXIT_BAD_INPUT
    return EXIT_OK if results.get("verdict", {"passed": True})["passed"] else EXIT_FAILED


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in SOLVER_STUDIES:     # the study's own options, parsed in the solver process
        return _supervise(["study", *argv], [], None)
    a = _parser().parse_args(argv)
    if a.cmd == "validate":
        codes = [_validate(case) for case in a.cases]
        for case, code in zip(a.cases, codes):
            if code == EXIT_OK:
                print(f"{case}: ok")
        return max(codes)
    if a.cmd == "run":
        code = _validate(a.case)
        if code != EXIT_OK:
            return code
        out = a.out or Path("runs") / a.case.stem
        wildcard = sorted(set("*%") & set(str(out)))
        if wildcard:
            _report(f"--out {out}: contains {' and '.join(repr(c) for c in wildcard)}, which LIGGGHTS replaces in "
                    "the file names of its restart files (the time step, the rank); name the folder without them")
            return EXIT_BAD_INPUT
        try:
            out.mkdir(parents=True, exist_ok=True)
            if not os.access(out, os.W_OK):
                raise PermissionError(out)
        except OSError as e:
            _report(f"--out {out}: cannot write there ({e.strerror or 'not writable'})")
            return EXIT_BAD_INPUT
        code = _check_disk(a.case, out)
        if code == EXIT_OK and a.resume:
            code = _check_resume(a.case, out)
        if code != EXIT_OK:
            return code
        code = _supervise(["run", str(a.case), "--out", str(out)] + (["--resume"] if a.resume else []),
                          [out / "liggghts.screen", out / "liggghts.log"], out)
        _warnings(out)
        return code
    if a.cmd == "compare":
        from orchestrator.studies.compare import CompareError, compare
        try:
            rows = compare(a.runs, a.out, a.table)
        except CompareError as e:
            _report(f"compare: {e}")
            return EXIT_BAD_INPUT
        for r in rows:
            print(f"{r['run']}: accelerator {r['accelerator']}, {r['wall_time_s']:.1f} s ({r['cpu_time_s']:.1f} s of "
                  f"CPU), final piston force "
                  f"{r['final_piston_force_N']:.4g} N ({100 * r['force_difference_vs_first']:+.2f} % vs the first)")
        print(f"wrote {a.out} and {a.out.with_suffix('.json')}")
        return EXIT_OK
    if a.cmd == "report":
        return _run_report(a)
    if a.cmd == "tradeoff":
        return _tradeoff(a)
    if a.cmd == "extremes":
        return _extremes(a)
    if a.cmd == "filler-study":
        return _filler_study(a)
    if not a.deck.is_file():
        _report(f"{a.deck}: no such LIGGGHTS input file")
        return EXIT_BAD_INPUT
    return _supervise(["dem-script", str(a.deck), "--log", str(a.log)], [a.log], None)
