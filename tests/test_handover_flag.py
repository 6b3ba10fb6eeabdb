"""The compiled distance to a grid strip behind the hand-over flag of the several-rank block
(engine.stages._strip_distance, used by columns_may_move) against the decomposition's own
(parallel.decomposition.Decomposition._distance, used by GridSolver.handover_counts)."""
from types import SimpleNamespace

import numpy as np
import pytest

from hpc_mca.engine import stages as S
from hpc_mca.parallel.decomposition import Decomposition


@pytest.mark.parametrize("period", [None, 1.0e-7])
def test_strip_distance_is_the_decompositions(period):
    strip = np.array([0.0, 4.0e-8, 1.0e-7])
    d = SimpleNamespace(period=period, strip=strip)
    rng = np.random.default_rng(13)
    # column centres well inside, near and beyond both edges, and wrapped by a period
    x = rng.uniform(-1.5e-7, 2.5e-7, 400)
    for lo, hi in zip(strip[:-1], strip[1:]):
        ref = Decomposition._distance(d, x, lo, hi)
        got = np.array([S._strip_distance(v, lo, hi, strip[0], period or 0.0) for v in x])
        # the same operations in the same order on the same doubles: equal, no tolerance
        assert np.array_equal(got, ref)
        assert np.any(ref > 0.0) and np.any(ref == 0.0)
