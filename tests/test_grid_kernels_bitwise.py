"""The grid step kernels give bit for bit the results of the plain scalar loops they replaced.

``grid_reference_kernels`` keeps those loops verbatim. Every comparison here is exact
(``np.array_equal``, NaN == NaN): the rewrite promises the same floating-point operations on
the same operands in the same order, so any difference at all is a defect, and no tolerance
is allowed. The states are random deformed ones (displacements of a few per cent of a zone,
random velocities, stresses, several materials, yielding, holes), on column lengths around
the chunk size of the kernels, so that full chunks, short remainders and runs of one
material that start and end anywhere are all exercised.
"""
import re

import numpy as np
import pytest
from numba import njit

import grid_reference_kernels as REF
from hpc_mca.grid import kernels as K
from hpc_mca.grid import layout as L

H = 1e-3
# rho, G, K, Y0, H, c_p: an elastic steel, a soft plastic one that yields in these states,
# and a third with a different wave speed
MATS = np.array([[7800.0, 80.8e9, 175e9, np.inf, 0.0, 6020.0],
                 [7800.0, 80.8e9, 175e9, 2.0e8, 1.0e9, 6020.0],
                 [2700.0, 26.0e9, 68.0e9, np.inf, 0.0, 6400.0]])


def random_state(n_cols, ny, seed, holes=0.1, n_mat=3, runs=True):
    """Local arrays of a part with n_cols local node columns and ny zone rows.

    Materials come in runs along the rows (as in a layered body) or zone by zone; ``holes``
    is the fraction of inactive zones; one zone column is wholly inactive."""
    rng = np.random.default_rng(seed)
    nodes = np.zeros((L.NODE_NF, n_cols, ny + 1))
    zones = np.zeros((L.ZONE_NW, n_cols - 1, ny))
    nodes[L.N_DX:L.N_DY + 1] = rng.normal(0.0, 0.03 * H, (2, n_cols, ny + 1))
    nodes[L.N_VX:L.N_VY + 1] = rng.normal(0.0, 20.0, (2, n_cols, ny + 1))
    nodes[L.N_MASS] = 7800.0 * H * H * rng.random((n_cols, ny + 1))
    nodes[L.N_MASS][rng.random((n_cols, ny + 1)) < 0.05] = 0.0
    if runs:
        edges = np.sort(rng.integers(0, ny + 1, (n_cols - 1, 6)), axis=1)
        mat = np.zeros((n_cols - 1, ny))
        rows = np.arange(ny)
        for k in range(n_cols - 1):
            mat[k] = np.searchsorted(edges[k], rows, side="right") % n_mat
    else:
        mat = rng.integers(0, n_mat, (n_cols - 1, ny)).astype(float)
    mat[rng.random(mat.shape) < holes] = -1.0
    if n_cols > 3:
        mat[1] = -1.0
    zones[L.Z_MAT] = mat
    rho = MATS[np.maximum(mat, 0).astype(int), L.M_RHO]
    zones[L.Z_MASS] = rho * H * H
    zones[L.Z_AREA] = H * H * (1.0 + rng.normal(0.0, 1e-3, mat.shape))
    for f in (L.Z_SXX, L.Z_SYY, L.Z_SXY, L.Z_SZZ, L.Z_P):
        zones[f] = rng.normal(0.0, 1.5e8, mat.shape)
    zones[L.Z_Q] = np.abs(rng.normal(0.0, 1e6, mat.shape))
    zones[L.Z_EPSP] = np.abs(rng.normal(0.0, 1e-3, mat.shape))
    zones[L.Z_EINT] = rng.normal(0.0, 1.0, mat.shape)
    zones[L.Z_F0:L.Z_F0 + 8] = rng.normal(0.0, 1e3, (8,) + mat.shape)
    fext = rng.normal(0.0, 10.0, (2, n_cols, ny + 1))
    bc_flag = (rng.random((2, n_cols, ny + 1)) < 0.1).astype(np.int8)
    bc_val = rng.normal(0.0, 1.0, (2, n_cols, ny + 1))
    return nodes, zones, fext, bc_flag, bc_val


def assert_same(a, b, what):
    assert a.shape == b.shape
    bad = ~((a == b) | (np.isnan(a) & np.isnan(b)))
    # the same NaN-ness is not enough for "bitwise": compare the bits of the non-NaN values
    assert not bad.any(), f"{what}: {bad.sum()} values differ, first at {np.argwhere(bad)[0]}"
    assert np.array_equal(a.view(np.int64)[~np.isnan(a)], b.view(np.int64)[~np.isnan(b)]), \
        f"{what}: signed zeros differ"


def step_both(state, dt, opts, steps=1, err_len=5):
    """Run `steps` node + zone updates with the reference and the present kernels."""
    out = []
    for mod in (REF, K):
        nodes, zones, fext, bc_flag, bc_val = (x.copy() for x in state)
        log = []
        for _ in range(steps):
            ke, work = mod.node_update_kernel(nodes, zones, fext, bc_flag, bc_val, 1,
                                              nodes.shape[1] - 1, 0.9 * dt, dt)
            err = np.zeros(err_len, dtype=np.int64)
            d = mod.zone_update_kernel(nodes, zones, MATS, H, dt, *opts, err)
            log.append((ke, work, d, err.copy()))
        out.append((nodes, zones, log))
    return out


OPTS = [(2.0, 0.1, 0.05), (0.0, 0.0, 0.0), (1.5, 0.0, 0.1), (0.0, 0.2, 0.0)]


@pytest.mark.parametrize("ny", [1, 3, 4, 7, K.CHUNK - 1, K.CHUNK, K.CHUNK + 1,
                                2 * K.CHUNK + 3, 3 * K.CHUNK - 2])
@pytest.mark.parametrize("runs", [True, False])
def test_step_kernels_bitwise_on_random_states(ny, runs):
    state = random_state(6, ny, seed=ny + 1000 * runs, runs=runs)
    for opts in OPTS:
        (n_ref, z_ref, log_ref), (n_new, z_new, log_new) = step_both(state, 2e-8, opts,
                                                                      steps=3)
        assert_same(n_new, n_ref, f"nodes (ny={ny}, opts={opts})")
        assert_same(z_new[:L.ZONE_NF], z_ref[:L.ZONE_NF], f"zones (ny={ny}, opts={opts})")
        for (ke0, w0, d0, e0), (ke1, w1, d1, e1) in zip(log_ref, log_new):
            assert_same(np.array([ke1, w1, d1]), np.array([ke0, w0, d0]), "ke, work, dt")
            assert np.array_equal(e1, e0), (e1, e0)


def test_plastic_zones_yield_in_the_random_states():
    # the plastic material must really yield here, or the radial return is untested
    state = random_state(6, 300, seed=5)
    (_, z_ref, _), (_, z_new, _) = step_both(state, 2e-8, OPTS[0])
    grew = (z_ref[L.Z_EPSP] > state[1][L.Z_EPSP]) & (state[1][L.Z_MAT] == 1)
    assert grew.sum() > 50, grew.sum()
    assert_same(z_new[L.Z_EPSP], z_ref[L.Z_EPSP], "eps_p")


def test_short_error_array_is_accepted():
    state = random_state(5, 40, seed=7)
    (n0, z0, log0), (n1, z1, log1) = step_both(state, 2e-8, OPTS[0], err_len=3)
    assert_same(z1[:L.ZONE_NF], z0[:L.ZONE_NF], "zones")
    assert np.array_equal(log1[0][3], log0[0][3])


def _invert(state, k, j):
    """Fold zone (k, j) over itself: its far corner moves past the near one."""
    nodes = state[0]
    nodes[L.N_DX, k + 1, j + 1] -= 2.5 * H
    nodes[L.N_DY, k + 1, j + 1] -= 2.5 * H


@pytest.mark.parametrize("case", ["inverted", "nan_stress", "nan_position", "two_bad",
                                  "preset_error"])
def test_failing_zones_are_flagged_and_left_alone_as_before(case):
    ny = 2 * K.CHUNK + 5
    state = random_state(6, ny, seed=11, holes=0.0)
    zones = state[1]
    zones[L.Z_MAT] = 0.0
    if case in ("inverted", "two_bad", "preset_error"):
        _invert(state, 3, K.CHUNK + 2)           # in a second chunk
    if case == "two_bad":
        _invert(state, 3, 7)                     # the first one in (k, j) order
    if case == "nan_stress":
        zones[L.Z_SXY, 2, 40] = np.nan
    if case == "nan_position":
        state[0][L.N_DX, 4, 9] = np.nan
    out = []
    for mod in (REF, K):
        nodes, zz = state[0].copy(), zones.copy()
        err = np.zeros(5, dtype=np.int64)
        if case == "preset_error":
            err[:3] = (L.ERR_NONFINITE, 99, 99)  # an earlier part already failed
        d = mod.zone_update_kernel(nodes, zz, MATS, H, 2e-8, *OPTS[0], err)
        out.append((zz, d, err))
    (z0, d0, e0), (z1, d1, e1) = out
    assert e0[0] != L.ERR_NONE                    # the case really fails
    assert np.array_equal(e1, e0), (e1, e0)
    assert_same(np.array([d1]), np.array([d0]), "dt")
    assert_same(z1[:L.ZONE_NF], z0[:L.ZONE_NF], "zones")


# --------------------------------------------------------------------------------------------
# the compiled compute loops are vectorised (AVX2: 4 float64 lanes per instruction)
def _fresh_asm(dispatcher, *args):
    """Assembly of a fresh (uncached) compile of a kernel for the given arguments."""
    fn = njit(**{k: v for k, v in dispatcher.targetoptions.items() if k not in ("cache", "nopython")})(
        dispatcher.py_func)
    fn(*args)
    return fn.inspect_asm(fn.signatures[0])


def _host_has_avx2():
    import llvmlite.binding as ll
    return bool(ll.get_host_cpu_features().get("avx2"))


@pytest.mark.skipif(not _host_has_avx2(), reason="the count is for AVX2 (ymm) hosts")
@pytest.mark.parametrize("name", ["_zone_rows_elastic", "_zone_rows_plastic"])
def test_zone_compute_loops_use_packed_ymm_instructions(name):
    buf = np.zeros(K.ZONE_SLOTS * K.SLOT)
    asm = _fresh_asm(getattr(K, name), buf, 0, 8, H, 1e-8, 80e9, 170e9, 6000.0, 2e8, 1e9,
                     2.0, 0.1, 0.05)
    count = {op: len(re.findall(rf"\b{op}\s[^\n]*%ymm", asm))
             for op in ("vmulpd", "vaddpd", "vsubpd", "vdivpd", "vsqrtpd")}
    # the per-zone arithmetic has ~125 multiplies, 8 (elastic) or 10 divides and 3 or 4
    # square roots; the vector loop holds one packed instruction per scalar operation (the
    # scalar remainder loop has the scalar ones), so these floors are met only when the
    # compute loops are vectorised 4 wide
    assert count["vmulpd"] >= 100, count
    assert count["vdivpd"] >= 8, count
    assert count["vsqrtpd"] >= 3, count


def test_ties_in_the_stable_step_go_to_the_first_zone():
    # an undeformed lattice in rigid translation: every zone has the same stable step, so
    # the zone reported for it is decided by the tie rule (the first in (k, j) order)
    ny = K.CHUNK + 9
    nodes, zones, fext, bc_flag, bc_val = random_state(5, ny, seed=3, holes=0.0, n_mat=1)
    nodes[L.N_DX:L.N_DY + 1] = 0.0
    nodes[L.N_VX] = 3.0
    nodes[L.N_VY] = -1.0
    zones[L.Z_AREA] = H * H
    zones[L.Z_MAT, 0, :5] = -1.0                  # the first zones do not exist
    errs = []
    for mod in (REF, K):
        err = np.zeros(5, dtype=np.int64)
        mod.zone_update_kernel(nodes.copy(), zones.copy(), MATS, H, 2e-8, *OPTS[0], err)
        errs.append(err)
    assert tuple(errs[0][3:]) == (0, 5)
    assert np.array_equal(errs[1], errs[0]), errs
