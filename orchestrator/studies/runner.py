"""Run a case text into a folder as an ordinary ``orchestrator run``, or find the run
that folder already holds of the same text, so that a stopped study resumes where it
stopped; and check every case text of a study before any runs. What the studies that
sweep cases share (tradeoff, extremes, filler)."""
from __future__ import annotations

import json
import subprocess
import sys
import time
import tomllib
from pathlib import Path

from orchestrator.case import CaseError, parse_case
from orchestrator.output import write_json

ROOT = Path(__file__).resolve().parent.parent.parent
MARKER = "run.json"      # exit code, cause and time of the run in the folder


def check_all(texts: list[tuple[str, str]]) -> list:
    """The cases of the (label, case text) pairs, parsed before any of them runs; or
    CaseError with every problem, each line led by its label."""
    problems, cases = [], []
    for label, text in texts:
        try:
            cases.append(parse_case(tomllib.loads(text)))
        except CaseError as e:
            problems += [f"{label}: {m}" for m in e.messages]
    if problems:
        raise CaseError(problems)
    return cases


def finished(folder: Path, text: str) -> dict | None:
    """The result of :func:`run_case` of the case ``text`` finished in ``folder`` before, or None."""
    marker, case = folder / MARKER, folder / "case.toml"
    if marker.is_file() and case.is_file() and case.read_text() == text:
        return json.loads(marker.read_text())
    return None


def run_case(folder: Path, text: str, time_limit: float | None = None) -> dict:
    """Run the case ``text`` in ``folder`` (its case.toml; output, summary and run.log
    there). Returns {"exit_code", "cause" (None, or why it stopped: the run's own reason,
    the case check's message, the time limit), "elapsed_s"}, also kept in the folder's
    run.json for :func:`finished`."""
    case = folder / "case.toml"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "summary.json").unlink(missing_ok=True)
    case.write_text(text)
    t = time.perf_counter()
    with open(folder / "run.log", "w") as log:
        process = subprocess.Popen([sys.executable, "-m", "orchestrator", "run", str(case), "--out", str(folder)],
                                   stdout=log, stderr=subprocess.STDOUT, cwd=ROOT)
        try:
            code, cause = process.wait(timeout=time_limit), None
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
            code, cause = None, f"time limit {time_limit:g} s exceeded"
    if cause is None and code != 0:
        summary = folder / "summary.json"
        reason = json.loads(summary.read_text()).get("reason") if summary.is_file() else None
        lines = [ln.replace(f"{case}: ", "") for ln in (folder / "run.log").read_text().splitlines() if ln.strip()]
        cause = reason or next((ln for ln in lines if "must be" in ln or "error" in ln.lower()),
                               lines[-1] if lines else f"exit {code}")
    result = {"exit_code": code, "cause": cause, "elapsed_s": time.perf_counter() - t}
    write_json(folder / MARKER, result)
    return result
