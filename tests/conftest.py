"""Shared fixtures. LIGGGHTS runs in-process here only for inputs known to be valid:
a LIGGGHTS ERROR would end the test process (tests of errors go through the CLI)."""
from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
sys.path.insert(0, str(ROOT))
os.environ.setdefault("XDG_CACHE_HOME", str(ROOT / ".cache"))

SMALL_CASE = {
    "scene": "settle",
    "tube": {"outer_diameter": "10 mm", "wall_thickness": "0.3 mm", "straight_length": "6 mm",
             "wall_segments": 24},
    "particles": {"diameter": "1.58 mm", "density": "7300 kg/m^3", "kn": "2e5 N/m", "kt": "2e5 N/m",
                  "friction": 0.3, "wall_friction": 0.2, "fill_fraction": 0.5},
    "dem": {"damping": 0.5, "max_settle_time": "2 ms", "check_every": 500},
}


def _env(env=None, **extra) -> dict:
    """The environment (default os.environ) with ``extra`` and the repo on PYTHONPATH."""
    env = dict(os.environ if env is None else env, **extra)
    env["PYTHONPATH"] = os.pathsep.join([str(ROOT)] + [p for p in [env.get("PYTHONPATH")] if p])
    return env


def cli(*args, cwd=ROOT, env=None, timeout=600):
    """Run ``python3 -m orchestrator ARGS``; returns the CompletedProcess (text)."""
    return subprocess.run([PYTHON, "-m", "orchestrator", *map(str, args)], cwd=cwd, env=_env(env),
                          capture_output=True, text=True, timeout=timeout)


def mpirun(ranks: int, *args, env=None, timeout=900):
    """Run ``mpirun -np RANKS python3 ARGS`` (as root, oversubscribed if the machine has
    fewer cores); returns the CompletedProcess (text)."""
    env = _env(env, OMPI_ALLOW_RUN_AS_ROOT="1", OMPI_ALLOW_RUN_AS_ROOT_CONFIRM="1",
               OMPI_MCA_rmaps_base_oversubscribe="1")
    return subprocess.run(["mpirun", "-np", str(ranks), PYTHON, *map(str, args)], cwd=ROOT,
                          env=env, capture_output=True, text=True, timeout=timeout)


def write_case(path: Path, data: dict) -> Path:
    """Write a case dict as TOML."""
    from orchestrator.case import dump_case

    path.write_text(dump_case(data))
    return path


@pytest.fixture(scope="session")
def small_scene(tmp_path_factory):
    """A small settled tube packing (about 100 balls), LIGGGHTS open in this process."""
    from orchestrator.case import parse_case
    from orchestrator.scenes.compress import CompressScene

    out = tmp_path_factory.mktemp("small")
    scene = CompressScene(parse_case(SMALL_CASE), Path("small.toml"), out)
    scene.initialise()
    yield scene
    scene.dem.lmp.close()
