"""`dem-script` runs plain LIGGGHTS decks in-process with the same thermo output as the binary."""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from tests.conftest import ROOT, cli

DECKS = sorted((ROOT / "tests" / "decks").glob("*.in"))


def thermo_rows(log: str) -> list[list[str]]:
    """Every thermo block of a LIGGGHTS log: header and rows, as lists of columns."""
    rows, inside = [], False
    for line in log.splitlines():
        cols = line.split()
        if cols[:1] == ["Step"]:
            inside = True
            rows.append(cols)
        elif line.startswith("Loop time"):
            inside = False
        elif inside and cols and cols[0].lstrip("-").isdigit():
            rows.append(cols)
    return rows


@pytest.mark.parametrize("deck", DECKS, ids=[d.stem for d in DECKS])
def test_dem_script_matches_binary(deck, tmp_path):
    binary = subprocess.run(["liggghts", "-in", str(deck), "-log", str(tmp_path / "bin.log")],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300)
    assert binary.returncode == 0, binary.stdout[-2000:]
    ours = cli("dem-script", deck, "--log", tmp_path / "lib.log", cwd=tmp_path)
    assert ours.returncode == 0, ours.stderr[-2000:]
    expected = thermo_rows((tmp_path / "bin.log").read_text())
    got = thermo_rows((tmp_path / "lib.log").read_text())
    assert len(expected) > 10
    assert got == expected
    # the screen output passes through too
    assert thermo_rows(ours.stdout) == thermo_rows(binary.stdout)


def test_deck_error_reaches_the_user(tmp_path):
    deck = tmp_path / "bad.in"
    deck.write_text(DECKS[0].read_text().replace("create_box\t1 reg", "create_box\t1 reg\nfix bogus all nonsense/style 1"))
    r = cli("dem-script", deck, "--log", tmp_path / "log", cwd=tmp_path)
    assert r.returncode == 1
    assert "ERROR:" in r.stderr and "nonsense/style" in r.stderr
    assert "Traceback" not in r.stderr


def test_missing_stl_is_a_liggghts_error(tmp_path):
    deck = tmp_path / "nostl.in"
    text = (ROOT / "tests" / "decks" / "moving_mesh.in").read_text()
    deck.write_text(text.replace(str(Path("/usr/share/doc/liggghts/examples/LIGGGHTS/Tutorials_public/"
                                          "movingMeshGran/meshes/bucket.stl")), str(tmp_path / "missing.stl")))
    r = cli("dem-script", deck, "--log", tmp_path / "log", cwd=tmp_path)
    assert r.returncode == 1
    # a missing file is Error::one in LIGGGHTS (MPI_Abort): "ERROR on proc 0: Cannot open ..."
    assert "ERROR on proc 0: Cannot open mesh file" in r.stderr and "missing.stl" in r.stderr
    assert "Traceback" not in r.stderr and "Segmentation" not in r.stderr
