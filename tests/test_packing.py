"""Initial packing generator (pure numpy/scipy)."""
import numpy as np
import pytest
from scipy.spatial.distance import pdist

from orchestrator.packing import random_cylinder_packing


def test_packing_has_no_overlaps_and_stays_inside():
    r, bore, lo, hi = 0.5e-3, 5e-3, 0.0, 8e-3
    x = random_cylinder_packing(150, r, bore, lo, hi, seed=3)
    assert x.shape == (150, 3)
    assert pdist(x).min() >= 2 * r
    assert np.all(np.hypot(x[:, 1], x[:, 2]) <= bore - r + 1e-15)
    assert x[:, 0].min() >= lo + r and x[:, 0].max() <= hi - r
    assert np.array_equal(x, random_cylinder_packing(150, r, bore, lo, hi, seed=3))


def test_impossible_packing_is_refused():
    with pytest.raises(ValueError, match="balls fit"):
        random_cylinder_packing(500, 1e-3, 3e-3, 0.0, 6e-3, seed=1, max_batches=20)


def test_half_packing_keeps_behind_the_symmetry_plane():
    r, bore = 0.5e-3, 5e-3
    x = random_cylinder_packing(80, r, bore, 0.0, 8e-3, seed=3, half=True)
    assert pdist(x).min() >= 2 * r and x[:, 2].min() >= r
    assert np.all(np.hypot(x[:, 1], x[:, 2]) <= bore - r + 1e-15)
