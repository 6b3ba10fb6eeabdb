"""The quasi-fluid layer measure without gathering: exact sums and the distributed search for
automata bonded to a body, against the whole-graph answer."""
import math
import os
import subprocess
import sys

import numpy as np
import pytest

from helpers import MPI_TIMEOUT, ROOT, mpiexec

TESTS = os.path.dirname(os.path.abspath(__file__))


# -- exact sums ------------------------------------------------------------------------------------
def test_exact_sum_equals_fsum_whatever_the_split_and_order():
    from hpc_mca.engine.exactsum import combine_parts, exact_parts, exact_sum

    rng = np.random.default_rng(7)
    # values over 40 decades and both signs (cancellation), plus subnormals and zeros: the
    # cases where a floating-point sum depends on its order
    v = rng.standard_normal(20000) * 10.0 ** rng.uniform(-20, 20, 20000)
    v[:5] = [5e-324, -5e-324, 0.0, 1e300, -1e300]
    ref = math.fsum(v)
    assert exact_sum(v) == ref
    for trial in range(5):
        perm = rng.permutation(v)
        cuts = np.sort(rng.choice(len(v), size=trial + 1, replace=False))
        parts = [exact_parts(c) for c in np.split(perm, cuts)]
        assert combine_parts(parts[::-1]) == ref
    # a plain float sum of the same values in another order differs: the test can fail
    assert float(np.sum(v)) != ref or float(np.sum(v[::-1])) != ref
    assert exact_sum(np.zeros(0)) == 0.0
    with pytest.raises(ValueError):
        exact_parts(np.array([1.0, np.nan]))


# -- bonded to a body, distributed ----------------------------------------------------------------
def _random_scene(seed=3, n=600, segments=8, seg_len=4):
    """A random linked-pair graph of n automata on a line (pairs between near neighbours;
    many small components), anchors at both ends, volumes of many magnitudes; and a chain
    that zigzags between the two ends of the line in segments of seg_len automata, anchored
    at its first automaton only: on ranks that own strips of the line its body reaches the
    far end through pairs that no single rank holds, one exchange round per segment."""
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0.0, 1.0, n))
    i = np.repeat(np.arange(n), 3)
    j = np.clip(i + rng.integers(1, 4, i.size), 0, n - 1)
    keep = (i != j) & (rng.random(i.size) < 0.45)
    pi, pj = i[keep], j[keep]
    anchor = np.zeros(n, bool)
    anchor[:5] = anchor[-5:] = True
    m = segments * seg_len
    chain = n + np.arange(m)
    ends = np.where(np.arange(segments) % 2 == 0, 0.02, 0.92)
    xc = np.repeat(ends, seg_len) + rng.uniform(0.0, 0.06, m)
    x = np.concatenate([x, xc])
    pi = np.concatenate([pi, chain[:-1]])
    pj = np.concatenate([pj, chain[1:]])
    anchor = np.concatenate([anchor, np.arange(m) == 0])
    vol = rng.uniform(0.5, 1.5, n + m) * 10.0 ** rng.integers(-3, 3, n + m)
    return x, pi, pj, anchor, vol


def _global_free_volume(pi, pj, anchor, vol):
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    n = len(anchor)
    _, lab = connected_components(coo_matrix((np.ones(len(pi)), (pi, pj)), shape=(n, n)),
                                  directed=False)
    body = np.zeros(lab.max() + 1, bool)
    body[lab[anchor]] = True
    return math.fsum(vol[~body[lab]])


def mpi_case():
    """Run under mpiexec: each rank owns a strip of the line and holds the partners of its
    automata as ghosts (as the automata's ranks do); prints 'ok' when the distributed answer
    equals the whole-graph one on every rank."""
    from hpc_mca.engine.exactsum import combine_parts, exact_parts
    from hpc_mca.engine.friction import bonded_to_body
    from hpc_mca.parallel.comm import init

    world = init()
    x, pi, pj, anchor, vol = _random_scene()
    P, r = world.size, world.rank
    owner = np.minimum((x * P).astype(int), P - 1)
    own = np.flatnonzero(owner == r)
    mine = (owner[pi] == r) | (owner[pj] == r)
    ghosts = np.setdiff1d(np.union1d(pi[mine], pj[mine]), own)
    gid = np.concatenate([own, ghosts]).astype(np.int64)
    local = {g: k for k, g in enumerate(gid)}
    li = np.array([local[g] for g in pi[mine]], dtype=np.int64)
    lj = np.array([local[g] for g in pj[mine]], dtype=np.int64)
    neighbours = [q for q in range(P) if q != r]
    bonded = bonded_to_body(world, neighbours, gid, li, lj, anchor[gid])
    free = vol[own][~bonded[:len(own)]]
    got = combine_parts(world.allgather(exact_parts(free)))
    want = _global_free_volume(pi, pj, anchor, vol)
    assert got == want, (got, want)
    assert want > 0.0                       # some automata are free: the case means something
    # the zigzag chain is bonded (through every rank that holds a segment of it)
    n_chain = 32
    chain_gid = np.arange(len(x) - n_chain, len(x))
    held = np.isin(gid, chain_gid)
    assert bonded[held].all()
    print(f"rank {r}: ok", flush=True)


def test_bonded_to_body_one_rank_matches_the_whole_graph():
    from hpc_mca.engine.friction import bonded_to_body
    from hpc_mca.engine.exactsum import exact_sum
    from hpc_mca.parallel.comm import SerialWorld

    x, pi, pj, anchor, vol = _random_scene()
    gid = np.arange(len(x), dtype=np.int64)
    bonded = bonded_to_body(SerialWorld(), [], gid, pi, pj, anchor)
    assert exact_sum(vol[~bonded]) == _global_free_volume(pi, pj, anchor, vol)
    assert 0 < (~bonded).sum() < len(x)


@pytest.mark.mpi
@pytest.mark.parametrize("ranks", [2, 3])
def test_bonded_to_body_on_several_ranks_matches_the_whole_graph(ranks):
    code = (f"import sys; sys.path[:0] = [{TESTS!r}, {ROOT!r}]; "
            f"import test_qfl_distributed as t; t.mpi_case()")
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join([ROOT, TESTS, env.get("PYTHONPATH", "")])
    res = subprocess.run([mpiexec(), "-n", str(ranks), sys.executable, "-c", code], env=env,
                         capture_output=True, text=True, timeout=MPI_TIMEOUT)
    assert res.returncode == 0, res.stdout + res.stderr
    assert res.stdout.count(": ok") == ranks, res.stdout
