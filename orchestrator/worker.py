"""The solver process: runs what the command line validated. Started by the supervisor."""
from __future__ import annotations

import argparse
import importlib
import logging
import sys
import traceback
from pathlib import Path

from orchestrator.case import CaseError, load_case
from orchestrator.studies import SOLVER_STUDIES
from orchestrator.supervisor import EXIT_BAD_INPUT, WORKER_BUG, WORKER_REPORTED


def quiet_logging(log: Path | None):
    """Python's log on the screen from warnings up; below that (the form compiler's build
    log: a few lines of gcc per compiled form) into ``log`` (None: nowhere). Set before
    dolfinx is imported, which would add its own screen handler."""
    root = logging.getLogger()
    screen = logging.StreamHandler()
    screen.setLevel(logging.WARNING)
    root.addHandler(screen)
    if log is not None:
        log.parent.mkdir(parents=True, exist_ok=True)
        handler = logging.FileHandler(log)
        handler.setLevel(logging.INFO)
        root.addHandler(handler)


def run_case(case_path: Path, out: Path, resume: bool = False) -> int:
    from orchestrator.scenes.filler import SceneError
    from orchestrator.stage import Stage

    stage = Stage(load_case(case_path), case_path, out)
    try:
        stage.run(resume)
    except SceneError as e:
        stage.fail(e)      # collective: every rank takes part
        return WORKER_REPORTED
    return 0


def dem_script(deck: Path, log: Path) -> int:
    from adapters.liggghts import Liggghts

    with Liggghts(log=log, screen=None) as lmp:
        lmp.file(deck)
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="orchestrator.worker")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run")
    r.add_argument("case", type=Path)
    r.add_argument("--out", type=Path, required=True)
    r.add_argument("--resume", action="store_true")
    d = sub.add_parser("dem-script")
    d.add_argument("deck", type=Path)
    d.add_argument("--log", type=Path, required=True)
    s = sub.add_parser("study")
    s.add_argument("name", choices=list(SOLVER_STUDIES))
    s.add_argument("args", nargs=argparse.REMAINDER)
    a = ap.parse_args(argv)
    quiet_logging(a.out / "jit.log" if a.cmd == "run" else None)
    try:
        if a.cmd == "run":
            return run_case(a.case, a.out, a.resume)
        if a.cmd == "study":     # a study that did not pass (exit 1) has said so
            return WORKER_REPORTED if importlib.import_module(SOLVER_STUDIES[a.name][0]).main(a.args) else 0
        return dem_script(a.deck, a.log)
    except CaseError as e:
        print("\n".join(e.messages), file=sys.stderr)
        return EXIT_BAD_INPUT
    except ImportError as e:
        print(f"error: {sys.executable} cannot import {e.name or e}; the solvers are the Debian packages "
              "`make setup` installs (run with /usr/bin/python3)", file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception:
        traceback.print_exc()
        return WORKER_BUG


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.exit(code)
