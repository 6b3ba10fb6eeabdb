"""Compiled helpers on the link graph of the automata (no MPI, no I/O).

The graph's nodes are local automaton indices 0..n-1 and its edges the (i, j) of linked
pairs. Used by the friction monitor's quasi-fluid-layer measure (engine.friction), which
labels the components of each rank's links every few hundred steps: a union-find here
takes microseconds where scipy's sparse-matrix route cost ~0.25 ms per call at a few
hundred automata.
"""
import numpy as np

from hpc_mca.jit import njit


@njit(cache=True)
def _root(parent, i):
    while parent[i] != i:
        parent[i] = parent[parent[i]]          # path halving
        i = parent[i]
    return i


@njit(cache=True)
def component_roots(n, pi, pj):
    """The smallest node of each node's connected component, (n,) int64, over the
    undirected edges (pi[k], pj[k]) (int arrays of the same length, values in [0, n))."""
    parent = np.arange(n)
    for k in range(pi.shape[0]):
        a = _root(parent, pi[k])
        b = _root(parent, pj[k])
        if a < b:
            parent[b] = a
        elif b < a:
            parent[a] = b
    for i in range(n):
        parent[i] = _root(parent, i)
    return parent


@njit(cache=True)
def spread_over_components(roots, marked):
    """marked (n,) bool -> (n,) bool: every node whose component (``roots``, as
    component_roots gives) holds a marked node."""
    n = roots.shape[0]
    hit = np.zeros(n, np.bool_)
    for i in range(n):
        if marked[i]:
            hit[roots[i]] = True
    out = np.empty(n, np.bool_)
    for i in range(n):
        out[i] = hit[roots[i]]
    return out
