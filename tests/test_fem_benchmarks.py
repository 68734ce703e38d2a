"""The tube model against analytic solutions, on the coarser meshes of ``make test``
(``make validate-fem`` runs the finer ones). Units mm, N, MPa."""
from __future__ import annotations

import pytest

from orchestrator.studies import fem_benchmarks as benchmarks
from orchestrator.studies.validate_fem import BENCHMARKS


@pytest.mark.parametrize("name", BENCHMARKS)
def test_benchmark_within_tolerance(name):
    record = getattr(benchmarks, name)(fine=False)
    assert record["passed"], record
