"""Process boundary around the solvers.

LIGGGHTS ends the process on any ``ERROR`` (``exit(1)`` after ``MPI_Finalize``, or
``MPI_Abort``). So the command line never loads LIGGGHTS itself: it starts
``python3 -m orchestrator.worker`` as a child, passes its output through, and when the
child dies recovers LIGGGHTS' own ``ERROR:`` line from that output or from the log files.
Under ``mpirun`` each rank's front process starts its own worker, which joins the MPI
job in its place (the front never initialises MPI).

Worker exit codes: 0 done, 2 bad input, 3 failure already reported by the worker,
4 internal error (traceback printed). Anything else means the solver ended the process.
"""
from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
from pathlib import Path

EXIT_OK, EXIT_FAILED, EXIT_BAD_INPUT = 0, 1, 2
WORKER_REPORTED, WORKER_BUG = 3, 4
ROOT = Path(__file__).resolve().parent.parent
ERROR_LINE = re.compile(r"^ERROR( on proc \d+)?:.*$", re.M)


class SolverError(RuntimeError):
    """The solver process ended; ``text`` is the solver's own ``ERROR:`` line when found."""

    def __init__(self, text: str, returncode: int):
        super().__init__(text)
        self.text, self.returncode = text, returncode


def mpi_rank() -> int:
    """This process's rank under mpirun (from the launcher's environment), else 0."""
    for var in ("OMPI_COMM_WORLD_RANK", "PMI_RANK", "PMIX_RANK"):
        if var in os.environ:
            return int(os.environ[var])
    return 0


def find_error(texts: list[str]) -> str | None:
    """The first LIGGGHTS ``ERROR:`` line in any of ``texts``."""
    for text in texts:
        m = ERROR_LINE.search(text)
        if m:
            return m.group(0).strip()
    return None


def describe_exit(returncode: int) -> str:
    if returncode < 0:
        return f"the solver process was killed by signal {-returncode} ({signal.Signals(-returncode).name})"
    return f"the solver process exited with code {returncode} without a LIGGGHTS ERROR message"


def run_worker(args: list[str], logs: list[Path]) -> int:
    """Run ``orchestrator.worker`` with ``args``; output passes through.

    Returns the worker's code for 0, 2, 3 and 4; raises :class:`SolverError` otherwise.
    A SIGTERM to this process is passed on to the worker, which would otherwise run on.
    """
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    # A crash kills the worker with its signal, named here, and Python prints where it was
    # (PETSc's handler would turn it into an MPI_Abort with code 59).
    env["PETSC_OPTIONS"] = " ".join(filter(None, [env.get("PETSC_OPTIONS"), "-no_signal_handler"]))
    proc = subprocess.Popen([sys.executable, "-X", "faulthandler", "-m", "orchestrator.worker", *args], env=env,
                            stdout=subprocess.PIPE, text=True, errors="replace", bufsize=1)
    seen: list[str] = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: proc.send_signal(signum))
    try:
        for line in proc.stdout:
            sys.stdout.write(line)
            sys.stdout.flush()
            if line.startswith("ERROR"):
                seen.append(line)
        code = proc.wait()
    finally:
        signal.signal(signal.SIGTERM, previous)
    if code in (EXIT_OK, EXIT_BAD_INPUT, WORKER_REPORTED, WORKER_BUG):
        return code
    texts = ["".join(seen)] + [Path(p).read_text(errors="replace") for p in logs if Path(p).is_file()]
    raise SolverError(find_error(texts) or describe_exit(code), code)
