"""The run's clocks (orchestrator.progress): the wall time by phase, a nested phase
counted for itself only, kept across a checkpoint."""
from __future__ import annotations

import pytest

from orchestrator import progress
from orchestrator.progress import Progress


@pytest.fixture
def clock(monkeypatch):
    """perf_counter as a clock the test moves (s); a Progress made now starts at it."""
    now = [100.0]
    monkeypatch.setattr(progress.time, "perf_counter", lambda: now[0])
    return now


def test_a_phase_inside_another_counts_for_itself_only(clock):
    p = Progress(t0=clock[0])
    with p.phase("fem"):
        clock[0] += 2.0
        with p.phase("record"):
            clock[0] += 0.5
        clock[0] += 1.0
    clock[0] += 4.0
    with p.phase("record"):
        clock[0] += 0.25
    assert p.phases == {"fem": 3.0, "record": 0.75}
    assert p.profile() == {"fem": 3.0, "record": 0.75, "other": 4.0}


def test_a_phase_left_by_an_exception_is_counted_and_closed(clock):
    p = Progress(t0=clock[0])
    with pytest.raises(RuntimeError):
        with p.phase("fem"):
            clock[0] += 1.5
            raise RuntimeError("diverged")
    with p.phase("relax"):
        clock[0] += 1.0
    assert p.phases == {"fem": 1.5, "relax": 1.0}


def test_the_phases_go_on_from_a_checkpoint(clock):
    p = Progress(t0=clock[0])
    with p.phase("relax"):
        clock[0] += 2.0
    values = p.values()
    clock[0] += 50.0           # another process, later
    q = Progress(t0=clock[0])
    q.restore(values)
    with q.phase("relax"):
        clock[0] += 1.0
    assert q.phases == {"relax": 3.0} and q.profile()["other"] == pytest.approx(0.0)
