"""Inputs a new user gets wrong, each class with several cases: every one exits 2 within
5 s naming the field (or what is wrong with the file), with no traceback and no solver
started; and a run whose relaxations end above their tolerance says so."""
from __future__ import annotations

import copy
import json
import os
import time
import tomllib

import h5py
import numpy as np
import pytest

from tests.conftest import ROOT, SMALL_CASE, cli, write_case

BASE = tomllib.loads((ROOT / "cases" / "compress.toml").read_text())


def refused(path, *expected, tmp_path=None):
    """``run PATH`` exits 2 within 5 s, each of ``expected`` in its message, no traceback,
    nothing written to the output folder; the message."""
    out = (tmp_path or path.parent) / "out"
    t = time.perf_counter()
    r = cli("run", path, "--out", out, timeout=60)
    elapsed = time.perf_counter() - t
    message = r.stderr
    assert r.returncode == 2, r.stdout[-1000:] + message[-1000:]
    assert elapsed < 5, elapsed
    assert "Traceback" not in message and "Traceback" not in r.stdout
    for text in expected:
        assert text in message, message[-2000:]
    assert not out.exists()
    return message


def case_with(tmp_path, section, key, value, name="bad.toml"):
    data = copy.deepcopy(BASE)
    if section is None:
        data[key] = value
    else:
        data.setdefault(section, {})[key] = value
    return write_case(tmp_path / name, data)


ARITHMETIC = ["1.58/0 mm", "9**9**9 mm", "2**100000 mm", "(1 + 1) mm", "1e999 mm", "30 mm + 1 m", "sqrt(4) mm"]


@pytest.mark.parametrize("value", ARITHMETIC)
def test_a_quantity_is_a_number_and_a_unit_and_nothing_else(tmp_path, value):
    refused(case_with(tmp_path, "tube", "outer_diameter", value), "tube.outer_diameter")


def test_a_huge_value_string_is_refused_quickly(tmp_path):
    refused(case_with(tmp_path, "tube", "outer_diameter", "3" * 10_000_000 + " mm"), "at most 256 kB")
    refused(case_with(tmp_path, "tube", "outer_diameter", "3" * 100_000 + " mm", "long.toml"),
            "tube.outer_diameter", "number and a unit")


def test_many_unknown_keys_give_a_bounded_message(tmp_path):
    path = tmp_path / "keys.toml"
    text = (ROOT / "cases" / "compress.toml").read_text()
    path.write_text(text + "\n[extra]\n" + "".join(f"k{i} = {i}\n" for i in range(1_000_000)))
    refused(path, "at most 256 kB")
    path = tmp_path / "some.toml"
    path.write_text(text.replace("[particles]", "".join(f"k{i} = {i}\n" for i in range(15_000)) + "[particles]"))
    message = refused(path, "tube.k0: unknown key", "more problems")
    assert len(message.splitlines()) <= 25


def test_files_that_are_not_case_files(tmp_path):
    (tmp_path / "latin1.toml").write_bytes('scene = "compress" # caf\xe9\n'.encode("latin-1"))
    refused(tmp_path / "latin1.toml", "not UTF-8 text", tmp_path=tmp_path)
    (tmp_path / "folder.toml").mkdir()
    refused(tmp_path / "folder.toml", "is a folder", tmp_path=tmp_path)
    os.symlink(tmp_path / "loop-b.toml", tmp_path / "loop-a.toml")
    os.symlink(tmp_path / "loop-a.toml", tmp_path / "loop-b.toml")
    refused(tmp_path / "loop-a.toml", "cannot be read", tmp_path=tmp_path)
    os.mkfifo(tmp_path / "fifo.toml")
    refused(tmp_path / "fifo.toml", "not a regular file", tmp_path=tmp_path)
    (tmp_path / "deep.toml").write_text("x = " + "[" * 5000 + "]" * 5000 + "\n")
    refused(tmp_path / "deep.toml", "nested too deeply", tmp_path=tmp_path)


def test_a_file_that_cannot_be_read():
    """/proc/self/mem is a regular file whose first page no process may read (EIO), even as root."""
    r = cli("validate", "/proc/self/mem")
    assert r.returncode == 2 and "cannot be read" in r.stderr and "Traceback" not in r.stderr


COERCIONS = [("load", "increments", 2.5, "whole number"), ("load", "increments", True, "whole number"),
             ("particles", "wall_friction", True, "expected a number"),
             ("particles", "friction", "0.05", "expected a number"),
             ("particles", "diameter", "mm", "number and a unit"),
             ("accelerator", "write_history", 1, "true or false"),
             ("dem", "check_every", 200.0, "whole number")]


@pytest.mark.parametrize("section, key, value, why", COERCIONS, ids=lambda v: str(v))
def test_values_of_the_wrong_type_are_not_coerced(tmp_path, section, key, value, why):
    data = copy.deepcopy(BASE)
    data.setdefault(section, {})[key] = value
    refused(write_case(tmp_path / "bad.toml", data), f"{section}.{key}", why)


@pytest.mark.parametrize("section, key, value", [("particles", "diameter", "1e-6 mm"),
                                                 ("particles", "diameter", "0.01 mm")])
def test_a_filler_that_does_not_fit_the_memory_is_refused(tmp_path, section, key, value):
    refused(case_with(tmp_path, section, key, value), "particles.diameter", "do not fit this machine's memory")


def test_a_ball_count_that_does_not_fit_the_memory_is_refused(tmp_path):
    data = copy.deepcopy(BASE)
    del data["particles"]["fill_fraction"]
    data["particles"]["count"] = 4_999_999
    data["tube"]["straight_length"] = "10 m"
    data["particles"]["diameter"] = "1 mm"
    from orchestrator.case import max_balls
    assert max_balls() < 4_999_999, "this machine holds that many balls: the test needs a larger count"
    refused(write_case(tmp_path / "bad.toml", data), "particles.count", "do not fit")


def test_messages_name_the_key_and_the_choices(tmp_path):
    path = tmp_path / "twice.toml"
    text = (ROOT / "cases" / "compress.toml").read_text()
    path.write_text(text.replace('kn = "2e5 N/m"', 'kn = "2e5 N/m"\nkn = "3e5 N/m"'))
    refused(path, "kn is given twice")
    refused(case_with(tmp_path, None, "scene", ["compress"], "list.toml"), "scene", "expected one of 'settle'")
    refused(case_with(tmp_path, "dem", "gravity", "9.81 m", "gravity.toml"), "dem.gravity", "is not an acceleration")
    refused(case_with(tmp_path, "accelerator", "mode", 3, "mode.toml"), "accelerator.mode", "expected one of 'off'")


def test_validate_takes_several_files_and_fails_if_one_is_bad(tmp_path):
    good = ROOT / "cases" / "compress.toml"
    bad = case_with(tmp_path, "tube", "outer_diameter", "1/0 mm")
    r = cli("validate", good, ROOT / "cases" / "elbow.toml")
    assert r.returncode == 0 and r.stdout.count(": ok") == 2
    r = cli("validate", good, bad)
    assert r.returncode == 2 and "compress.toml: ok" in r.stdout and "tube.outer_diameter" in r.stderr


def test_a_missing_package_is_one_line_naming_make_setup(tmp_path):
    """An interpreter without the Debian packages (here: pint hidden behind a module that
    fails to import) gets one line, not a traceback."""
    (tmp_path / "pint").mkdir()
    (tmp_path / "pint" / "__init__.py").write_text("raise ImportError('no pint here', name='pint')\n")
    r = cli("--help", env=dict(os.environ, PYTHONPATH=str(tmp_path)))
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert "cannot import pint" in r.stderr and "make setup" in r.stderr and "/usr/bin/python3" in r.stderr
    assert len(r.stderr.strip().splitlines()) == 1


@pytest.fixture(scope="module")
def short_settles(tmp_path_factory):
    """A small compress case whose settles are cut short (0.2 ms at most, tolerance 1e-6):
    two increments, run as asked and with dem.require_relaxed."""
    d = tmp_path_factory.mktemp("unrelaxed")
    data = copy.deepcopy(SMALL_CASE)
    data["scene"] = "compress"
    data["dem"].update(max_settle_time="0.2 ms", settle_tolerance=1e-6, check_every=100)
    data["load"] = {"stroke": "0.2 mm", "increments": 2, "piston_speed": "0.1 m/s", "relax_time": "0.1 ms"}
    runs = {}
    for name, stop in (("goes-on", False), ("stops", True)):
        data["dem"]["require_relaxed"] = stop
        case = write_case(d / f"{name}.toml", data)
        r = cli("run", case, "--out", d / name)
        runs[name] = r, json.loads((d / name / "summary.json").read_text()), d / name
    return runs, data


def test_a_run_that_did_not_relax_says_so(short_settles):
    runs, _ = short_settles
    r, summary, _ = runs["goes-on"]
    assert r.returncode == 0, r.stderr[-2000:]
    assert summary["status"] == "ok, increments not relaxed"
    relaxation = summary["relaxation"]
    assert relaxation["increments"] == 2 and relaxation["increments_above_tolerance"] == 2
    assert relaxation["above_tolerance"] == 3 and relaxation["worst_ratio"] > 1e-6
    assert relaxation["warning"].startswith("2 of 2 increments and 1 of 1 other settles ended above")
    assert "warning: 2 of 2 increments" in r.stderr
    assert "piston force" in r.stderr and "forming force" not in r.stderr     # the progress bar
    assert summary["results"]["piston_force_N"] > 0 and summary["results"]["mean_wall_pressure_Pa"] > 0


def test_a_run_asked_to_stop_on_it_stops_with_the_cause(short_settles):
    runs, _ = short_settles
    r, summary, _ = runs["stops"]
    assert r.returncode == 1 and summary["status"] == "failed"
    assert "settle: the relaxation ended at unbalanced ratio" in summary["reason"]
    assert "dem.require_relaxed = true" in summary["reason"] and "Traceback" not in r.stderr


def test_the_profile_bins_follow_the_shortening_column_and_every_dataset_has_units(short_settles):
    """The compress plot's pressure profile: each increment's bins span the column under
    the piston then (the last centre inside the column), and every history dataset names
    its unit."""
    runs, _ = short_settles
    _, _, folder = runs["goes-on"]
    with h5py.File(folder / "history.h5") as f:
        centres, stroke = f["bin_centres"][()], f["stroke"][()]
        assert f["converged"].dtype == bool
        units = {}
        f.visititems(lambda name, d: units.update({name: d.attrs.get("units")}) if isinstance(d, h5py.Dataset)
                     else None)
    length = 6e-3
    assert centres.shape == (2, 20) and np.all(np.diff(centres[:, -1]) < 0)
    assert np.all(centres[:, -1] < length - stroke) and np.all(centres[:, 0] > 0)
    assert units and all(units.values()), [k for k, u in units.items() if not u]
    assert units["piston_force"] == "N" and units["stroke"] == "m" and units["wall_pressure"] == "Pa"


def test_the_form_compilers_build_log_goes_to_a_file(tmp_path):
    """quiet_logging (set before dolfinx is imported): an INFO line, as the JIT's gcc lines
    are, lands in the log file, not on the screen; a warning still reaches the screen."""
    import subprocess
    import sys

    script = ("import logging, sys; from pathlib import Path; sys.path.insert(0, sys.argv[1]); "
              "from orchestrator.worker import quiet_logging; quiet_logging(Path(sys.argv[2])); import dolfinx; "
              "logging.getLogger().setLevel(logging.INFO); logging.info('running build_ext'); logging.warning('careful')")
    r = subprocess.run([sys.executable, "-c", script, str(ROOT), str(tmp_path / "jit.log")], capture_output=True,
                       text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "running build_ext" not in r.stderr and "careful" in r.stderr
    assert "running build_ext" in (tmp_path / "jit.log").read_text()
