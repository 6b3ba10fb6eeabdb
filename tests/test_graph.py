"""The link-graph helpers of the quasi-fluid-layer measure (hpc_mca.mca.graph): components
of known graphs, and the same partition as scipy's connected_components (an independent
implementation) on random graphs. Exact: labels are integers, no tolerance."""
import numpy as np

from hpc_mca.mca.graph import component_roots, spread_over_components


def test_components_of_known_graphs():
    # a chain 0-1-2 (given out of order), an isolated 3, a pair 4-5 with a repeated edge and
    # a self-loop at 6: roots are the smallest node of each component
    pi = np.array([2, 0, 5, 4, 6])
    pj = np.array([1, 1, 4, 5, 6])
    roots = component_roots(7, pi, pj)
    assert roots.tolist() == [0, 0, 0, 3, 4, 4, 6]
    marked = np.zeros(7, bool)
    marked[2] = marked[5] = True
    assert spread_over_components(roots, marked).tolist() == \
        [True, True, True, False, True, True, False]
    assert component_roots(0, pi[:0], pj[:0]).shape == (0,)


def test_same_partition_as_scipy_on_random_graphs():
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    rng = np.random.default_rng(7)
    for _ in range(100):
        n = int(rng.integers(1, 80))
        m = int(rng.integers(0, 2 * n))
        pi, pj = rng.integers(0, n, m), rng.integers(0, n, m)
        roots = component_roots(n, pi, pj)
        _, label = connected_components(coo_matrix((np.ones(m), (pi, pj)), shape=(n, n)),
                                        directed=False)
        # the same partition: two nodes share a root exactly when they share a label
        assert np.array_equal(roots[:, None] == roots[None, :],
                              label[:, None] == label[None, :])
        assert np.all(roots <= np.arange(n)) and np.array_equal(roots[roots], roots)
