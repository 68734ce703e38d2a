"""The solver process: runs what the command line validated. Started by the supervisor."""
from __future__ import annotations

import argparse
import sys
import traceback
from pathlib import Path

from orchestrator.case import CaseError, load_case
from orchestrator.supervisor import EXIT_BAD_INPUT, WORKER_BUG, WORKER_REPORTED


def run_case(case_path: Path, out: Path, resume: bool = False) -> int:
    from orchestrator import checkpoint
    from orchestrator.output import write_json
    from orchestrator.scenes import DemScene, SceneError

    case = load_case(case_path)
    if case.scene == "bulge":
        from orchestrator.coupling import BulgeScene as Scene
    elif case.scene == "elbow":
        from orchestrator.coupling import ElbowScene as Scene
    else:
        Scene = DemScene
    scene = Scene(case, case_path, out)
    try:
        if resume:
            scene.resume(checkpoint.latest(out))
        else:
            scene.initialise()
        scene.solve_increments()
        scene.finalise()
    except SceneError as e:
        summary = scene.summary("failed", str(e))  # collective: every rank takes part
        if scene.root:
            print(f"error: {e}", file=sys.stderr)
            write_json(out / "summary.json", summary)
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
    a = ap.parse_args(argv)
    try:
        if a.cmd == "run":
            return run_case(a.case, a.out, a.resume)
        return dem_script(a.deck, a.log)
    except CaseError as e:
        print("\n".join(e.messages), file=sys.stderr)
        return EXIT_BAD_INPUT
    except Exception:
        traceback.print_exc()
        return WORKER_BUG


if __name__ == "__main__":
    code = main()
    sys.stdout.flush()
    sys.exit(code)
