"""Checkpoint, resume and cutback (orchestrator.checkpoint, Stage.cut_back): a coupled
run killed with SIGKILL at three points and resumed ends exactly as the uninterrupted
run; a resume that cannot be honoured is refused with a message; a checkpoint
interrupted while being written leaves the previous one valid; faults injected in the
real solvers (orchestrator.faults) are cut back and recorded, or stop the run with
their cause and a resumable checkpoint."""
from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import threading
import time
import tomllib

import h5py
import numpy as np
import pytest

from conftest import PYTHON, ROOT, cli, mpirun, write_case
from orchestrator import checkpoint
from orchestrator.case import load_case

pytestmark = [pytest.mark.slow]

INCREMENTS = 4
STEP_MM = 1.0


def short_elbow() -> dict:
    """cases/elbow-small.toml (half model, plastic, 10 mm leading plug) for 4 increments
    of 1 mm, with 24 elements around and 1 ms of relaxation at most: about 45 s."""
    data = tomllib.loads((ROOT / "cases" / "elbow-small.toml").read_text())
    data["load"].update(stroke=f"{INCREMENTS * STEP_MM:g} mm", increments=INCREMENTS, relax_time="0.25 ms")
    data["dem"].update(max_settle_time="1 ms")
    data["fem"].update(around=24, along=10)
    return data


def start(case, out):
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen([PYTHON, "-m", "orchestrator", "run", str(case), "--out", str(out)], cwd=ROOT,
                            env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
                            start_new_session=True)


def kill_after(case, out, marker: str, delay: float, before: str) -> str:
    """Start a run, SIGKILL its process group ``delay`` s after a line containing
    ``marker``, or at once on a line containing ``before`` if that comes first; its
    output until then."""
    proc = start(case, out)
    lines: queue.Queue = queue.Queue()

    def read():
        for line in proc.stdout:
            lines.put(line)
        lines.put(None)

    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    seen, deadline = [], None
    while True:
        timeout = None if deadline is None else max(0.0, deadline - time.monotonic())
        try:
            line = lines.get(timeout=timeout)
        except queue.Empty:
            break
        if line is None or (deadline is not None and before in line):
            break
        seen.append(line)
        if deadline is None and marker in line:
            deadline = time.monotonic() + delay
    if proc.poll() is None:
        os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    reader.join()
    proc.stdout.close()
    return "".join(seen)


def results(out) -> tuple[np.ndarray, np.ndarray]:
    """Forming force per increment (N) and the last increment's displacement (mm)."""
    with h5py.File(out / "history.h5") as f:
        force = f["piston_force"][()]
    with h5py.File(out / "tube.h5") as f:
        u = f["Function/displacement"]
        return force, u[sorted(u, key=float)[-1]][()]


def assert_resumes_to_the_reference(case, out, folder):
    """``--resume`` in ``out`` completes, with the forming force per increment and the final
    displacement of the run that was never stopped (folder/reference) to 1e-10 relative.
    Returns the resumed run's CompletedProcess."""
    r = cli("run", case, "--out", out, "--resume")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    force, u = results(out)
    ref_force, ref_u = results(folder / "reference")
    assert len(force) == INCREMENTS
    np.testing.assert_allclose(force, ref_force, rtol=1e-10, atol=0)
    assert np.abs(u - ref_u).max() <= 1e-10 * np.abs(ref_u).max()
    return r


def assert_stopped(r, out, reason: str, increment: int):
    """A run that ended with exit 1, ``reason`` in summary.json's, no traceback, and its
    last checkpoint that of ``increment``."""
    assert r.returncode == 1 and "Traceback" not in r.stderr, r.stderr[-2000:]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and reason in summary["reason"]
    assert checkpoint.latest(out).increment == increment


@pytest.fixture(scope="module")
def short_case(tmp_path_factory):
    folder = tmp_path_factory.mktemp("checkpoint")
    case = write_case(folder / "short-elbow.toml", short_elbow())
    r = cli("run", case, "--out", folder / "reference")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    return case, folder


# Where each run is killed: after increment k's record line (before its checkpoint is
# written) plus a delay drawn once from a seeded generator, so a kill lands anywhere from
# the checkpoint's writing to the middle of the next increment; at the latest on the next
# increment's record line, before the next checkpoint.
KILLS = [(k, float(d)) for k, d in zip((1, 2, 3), np.random.default_rng(7).uniform(0.0, 3.0, 3))]


@pytest.mark.parametrize("increment, delay", KILLS)
def test_a_killed_run_resumes_to_the_uninterrupted_result(short_case, increment, delay):
    case, folder = short_case
    out = folder / f"killed-{increment}"
    kill_after(case, out, f"stroke {STEP_MM * increment:.2f} mm, bend", delay,
               before=f"stroke {STEP_MM * (increment + 1):.2f} mm, bend")
    point = checkpoint.latest(out)
    assert increment - 1 <= point.increment <= increment + 1 and point.increment < INCREMENTS
    r = assert_resumes_to_the_reference(case, out, folder)
    assert f"resume: from the checkpoint of increment {point.increment} (" in r.stdout
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["increments_done"] == INCREMENTS


def test_resume_refuses_a_changed_case(short_case, tmp_path):
    case, folder = short_case
    data = short_elbow()
    data["tube"]["straight_length"] = "41 mm"
    data["output"]["snapshot_every"] = 2          # output options may change
    changed = write_case(tmp_path / "changed.toml", data)
    r = cli("run", changed, "--out", folder / "reference", "--resume")
    assert r.returncode == 2 and "tube.straight_length" in r.stderr and "Traceback" not in r.stderr
    assert "snapshot_every" not in r.stderr
    data["tube"]["straight_length"] = short_elbow()["tube"]["straight_length"]
    r = cli("validate", write_case(tmp_path / "output-only.toml", data))
    assert r.returncode == 0
    point = checkpoint.latest(folder / "reference")
    assert checkpoint.changes(point.case, json.loads(load_case(tmp_path / "output-only.toml").json())) == []


def test_a_setting_added_since_the_checkpoint_is_unchanged_at_its_default():
    """A checkpoint written before a setting existed (load.slide here) resumes with a case
    that holds the setting's default, and is refused with any other value."""
    from orchestrator.case import default_settings

    saved = {"load": {"stroke": 0.006}, "dem": {"seed": 1}}
    case = {"load": {"stroke": 0.006, "slide": default_settings()["load"]["slide"]}, "dem": {"seed": 1}}
    assert checkpoint.changes(saved, case, default_settings()) == []
    case["load"]["slide"] = 1e-3
    assert checkpoint.changes(saved, case, default_settings()) == ["load.slide"]
    assert checkpoint.changes(saved, {"load": {"stroke": 0.006}, "dem": {"seed": 2}}, default_settings()) == ["dem.seed"]


@pytest.mark.parametrize("damage", ["none", "truncated", "foreign", "no-restart"])
def test_resume_refuses_a_missing_or_damaged_checkpoint(short_case, tmp_path, damage):
    import shutil

    case, folder = short_case
    out = tmp_path / "run"
    if damage != "none":
        shutil.copytree(folder / "reference" / checkpoint.FOLDER, out / checkpoint.FOLDER)
        point = checkpoint.latest(out)
        state = point.folder / "state.h5"
        if damage == "truncated":
            state.write_bytes(state.read_bytes()[:1000])
        elif damage == "foreign":
            with h5py.File(state, "a") as f:
                f.attrs["format"] = "something else"
        else:
            point.dem.unlink()
    r = cli("run", case, "--out", out, "--resume")
    assert r.returncode == 2 and "--resume" in r.stderr and "Traceback" not in r.stderr, r.stderr


def test_resume_of_a_dem_only_scene_is_refused(tmp_path):
    r = cli("run", ROOT / "cases" / "compress.toml", "--out", tmp_path, "--resume")
    assert r.returncode == 2 and "writes no checkpoints" in r.stderr


def test_a_checkpoint_interrupted_while_written_leaves_the_last_one(tmp_path):
    """checkpoint.write fails half-way (the LIGGGHTS file written, then an error):
    ``latest`` still names the previous, complete checkpoint."""
    (tmp_path / "history.h5").write_bytes(b"h")

    def dem(path):
        path.write_text("restart")
    checkpoint.write(tmp_path, 1, {"scene": "elbow"}, {"k": 1}, {"a": np.arange(3.0)}, dem,
                     [tmp_path / "history.h5"])

    def broken(path):
        path.write_text("half")
        raise OSError("disk full")
    with pytest.raises(OSError):
        checkpoint.write(tmp_path, 2, {"scene": "elbow"}, {"k": 2}, {"a": np.arange(4.0)}, broken,
                         [tmp_path / "history.h5"])
    point = checkpoint.latest(tmp_path)
    assert point.increment == 1 and point.values == {"k": 1}
    np.testing.assert_array_equal(point.arrays["a"], np.arange(3.0))
    assert point.dem.read_text() == "restart"


def run_with_faults(case, out, faults: str, env_extra: dict | None = None):
    env = dict(os.environ, ORCHESTRATOR_FAULT=faults, **(env_extra or {}))
    return cli("run", case, "--out", out, env=env)


def test_each_divergence_is_cut_back_recorded_and_the_run_completes(short_case):
    """NaN in LIGGGHTS, a ball lost, an overlap above the limit and a FEM Newton failure,
    one per increment: each increment is restored from the last checkpoint and halved,
    each cutback is in history.h5 and summary.json, the run reaches the full stroke."""
    case, folder = short_case
    out = folder / "faults"
    r = run_with_faults(case, out, "nan@1,lost@2,overlap@3,fem@4")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    causes = ["non-finite state", "particles lost", "overlap above limit", "FEM Newton did not converge"]
    with h5py.File(out / "history.h5") as f:
        assert [c.decode() for c in f["cutbacks/cause"][()]] == causes
        assert list(f["cutbacks/increment"][()]) == [1, 2, 3, 4]
        stroke = f["stroke"][()]
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["cutbacks"]["count"] == 4
    assert stroke[-1] == pytest.approx(INCREMENTS * STEP_MM * 1e-3)
    assert stroke[0] == pytest.approx(STEP_MM * 0.5e-3)   # the first increment halved
    ref_force, _ = results(folder / "reference")
    assert summary["forming_force_N"] == pytest.approx(ref_force[-1], rel=0.05)


def test_a_divergence_that_persists_stops_with_its_cause_and_a_resumable_checkpoint(short_case, tmp_path):
    case, folder = short_case
    data = short_elbow()
    data["load"]["max_cutbacks"] = 1
    stubborn = write_case(tmp_path / "stubborn.toml", data)
    out = tmp_path / "run"
    r = run_with_faults(stubborn, out, "fem@2+")
    assert r.returncode == 1 and "Traceback" not in r.stderr
    assert "FEM Newton did not converge in increment 2" in r.stderr and "last good checkpoint: increment 1" in r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and "FEM Newton did not converge" in summary["reason"]
    assert checkpoint.latest(out).increment == 1


def test_a_liggghts_error_mid_run_exits_1_and_the_run_resumes(short_case):
    """A command LIGGGHTS refuses at increment 3: its ERROR text, exit 1, summary failed;
    --resume after the cause is gone ends as the uninterrupted run."""
    case, folder = short_case
    out = folder / "liggghts-error"
    r = run_with_faults(case, out, "liggghts@3")
    assert "ERROR" in r.stderr and "no_such_fix_style" in r.stderr + r.stdout
    assert_stopped(r, out, "ERROR", 2)
    assert_resumes_to_the_reference(case, out, folder)


def test_a_solver_crash_mid_run_exits_1_and_the_run_resumes(short_case):
    """The solver process dies of SIGSEGV in increment 3 (as a segfault in LIGGGHTS or
    dolfinx would end it): the signal named, exit 1, summary failed; the checkpoint of
    increment 2 is intact and --resume ends as the uninterrupted run."""
    case, folder = short_case
    out = folder / "crash"
    r = run_with_faults(case, out, "segfault@3")
    assert "killed by signal 11 (SIGSEGV)" in r.stderr
    assert_stopped(r, out, "SIGSEGV", 2)
    assert_resumes_to_the_reference(case, out, folder)


def test_an_accelerator_failure_is_cut_back(short_case, tmp_path):
    """The accelerator's relaxation fails in increment 2 (eq. 3.2): cut back from the
    checkpoint of increment 1 with the accelerator reopened, and the run completes."""
    data = short_elbow()
    data["load"].update(stroke=f"{2 * STEP_MM:g} mm", increments=2)
    data["accelerator"] = {"mode": "eq3.2"}
    case = write_case(tmp_path / "accelerated.toml", data)
    out = tmp_path / "run"
    r = run_with_faults(case, out, "accelerator@2")
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    with h5py.File(out / "history.h5") as f:
        assert [c.decode() for c in f["cutbacks/cause"][()]] == ["accelerator failed"]
        assert f["stroke"][-1] == pytest.approx(2 * STEP_MM * 1e-3)
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"].startswith("completed")
    assert ("increments not relaxed" in summary["status"]) == (summary["relaxation"]["increments_above_tolerance"] > 0)


def test_the_disk_estimate_bounds_what_a_run_wrote(short_case):
    """Case.output_bytes (checked against the free space before a run starts) is above
    what the short elbow's run wrote, and not absurdly so."""
    case, folder = short_case
    written = sum(p.stat().st_size for p in (folder / "reference").rglob("*") if p.is_file())
    assert written < load_case(case).output_bytes() < 50 * written


@pytest.fixture(scope="module")
def two_ranks(short_case):
    """The short elbow on 2 MPI ranks: run through; and stopped by a LIGGGHTS error in
    increment 3, then resumed on one rank."""
    case, folder = short_case
    through = mpirun(2, "-m", "orchestrator", "run", case, "--out", folder / "mpi")
    out = folder / "mpi-resumed"
    stopped = mpirun(2, "-m", "orchestrator", "run", case, "--out", out,
                     env=dict(os.environ, ORCHESTRATOR_FAULT="liggghts@3"))
    point = checkpoint.latest(out, arrays=False)
    resumed = cli("run", case, "--out", out, "--resume")
    return folder, through, stopped, point, resumed


@pytest.mark.mpi
def test_two_ranks_agree_with_one_within_the_fillers_spread(two_ranks):
    """Forming force per increment within 3 % of the serial run, bend angle within 0.5 %.
    Not closer: LIGGGHTS sums in another order on two ranks, and dolfinx partitions the
    mesh differently in every process, so the granular state drifts apart (the FEM side
    alone agrees to round-off, tests/test_mpi.py)."""
    folder, through, *_ = two_ranks
    assert through.returncode == 0, through.stdout[-2000:] + through.stderr[-2000:]
    par, ref = (json.loads((folder / d / "summary.json").read_text()) for d in ("mpi", "reference"))
    assert par["mpi_ranks"] == 2 and par["status"] == "completed"
    force, _ = results(folder / "mpi")
    ref_force, _ = results(folder / "reference")
    np.testing.assert_allclose(force, ref_force, rtol=0.03)
    assert par["bend_angle_deg"] == pytest.approx(ref["bend_angle_deg"], rel=0.005)


@pytest.mark.mpi
def test_a_two_rank_run_resumes_on_one_rank(two_ranks):
    """A LIGGGHTS error on 2 ranks: exit 1 with its text and the checkpoint of increment 2,
    which holds the tube whatever the partition; resumed on one rank, the run completes
    within the filler's spread of the serial run."""
    folder, _, stopped, point, resumed = two_ranks
    assert stopped.returncode == 1 and "no_such_fix_style" in stopped.stderr + stopped.stdout
    assert "Traceback" not in stopped.stderr
    assert point.increment == 2
    assert resumed.returncode == 0, resumed.stdout[-2000:] + resumed.stderr[-2000:]
    assert "resume: from the checkpoint of increment 2 (" in resumed.stdout
    summary = json.loads((folder / "mpi-resumed" / "summary.json").read_text())
    assert summary["status"] == "completed" and summary["mpi_ranks"] == 1 and summary["cutbacks"]["count"] == 0
    force, _ = results(folder / "mpi-resumed")
    ref_force, _ = results(folder / "reference")
    np.testing.assert_allclose(force, ref_force, rtol=0.03)
