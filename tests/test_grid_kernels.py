"""Unit checks of the grid kernels: patch test, rigid rotation, mass lumping."""
import numpy as np
import pytest

from hpc_mca.grid import layout as L
from hpc_mca.grid.kernels import node_update_kernel, zone_update_kernel
from hpc_mca.grid.part import GridPart, PartGeometry

MATS = np.array([[7800.0, 80.8e9, 175e9, np.inf, 0.0, 6020.0]])


def _part(nx, ny, h=1e-3):
    geom = PartGeometry(0, 0.0, 0.0, h, nx, ny, False, np.zeros((nx, ny), dtype=np.int32))
    return GridPart.standalone(geom, MATS)


def _node_forces(part):
    """Net force on every owned node (one velocity update from rest with dt = 1, m = 1)."""
    part.nodes[L.N_MASS] = np.where(part.nodes[L.N_MASS] > 0, 1.0, 0.0)
    part.nodes[L.N_VX:L.N_VY + 1] = 0.0
    node_update_kernel(part.nodes, part.zones, part.fext, part.bc_flag, part.bc_val,
                       1, 1 + part.n_owned, 1.0, 0.0)
    # (n, ny+1, 2): node column, row, component
    return np.moveaxis(part.nodes[L.N_VX:L.N_VY + 1, 1:1 + part.n_owned], 0, -1)


def test_patch_uniform_stress():
    # a uniform stress gives zero force on interior nodes and traction x half side lengths
    # on boundary nodes (docs/theory.md#node-forces-and-leapfrog) — exact up to round-off
    h = 1e-3
    part = _part(3, 3, h)
    sxx, syy, sxy = 2e8, -1e8, 5e7
    p = -(sxx + syy) / 3                     # choose deviator + pressure for that stress
    part.zones[L.Z_SXX] = sxx + p
    part.zones[L.Z_SYY] = syy + p
    part.zones[L.Z_SZZ] = p
    part.zones[L.Z_SXY] = sxy
    part.zones[L.Z_P] = p
    part.refresh_derived(MATS)
    f = _node_forces(part)
    tol = 1e-12 * abs(sxx) * h
    assert np.abs(f[1:3, 1:3]).max() < tol                      # interior
    # top middle nodes: the body pulls them inward with -sigma . n * h (n = +y)
    assert np.allclose(f[1:3, 3, 0], -sxy * h, atol=tol)
    assert np.allclose(f[1:3, 3, 1], -syy * h, atol=tol)
    # right middle nodes (n = +x)
    assert np.allclose(f[3, 1:3, 0], -sxx * h, atol=tol)
    assert np.allclose(f[3, 1:3, 1], -sxy * h, atol=tol)
    # corner (3,3): half side on each face
    assert np.allclose(f[3, 3], [-(sxx + sxy) * h / 2, -(sxy + syy) * h / 2], atol=tol)
    # every zone's corner forces sum to zero (momentum)
    assert np.abs(f.sum(axis=(0, 1))).max() < tol


def _rotate_zone(n_steps, total_angle=np.pi / 2, s0=1e8):
    """One zone under uniaxial sigma_xx, rotated rigidly by total_angle in n_steps."""
    h = 1e-3
    part = _part(1, 1, h)
    z = part.zones
    k = 1
    z[L.Z_SXX, k, 0] = 2 * s0 / 3
    z[L.Z_SYY, k, 0] = -s0 / 3
    z[L.Z_SZZ, k, 0] = -s0 / 3
    z[L.Z_P, k, 0] = -s0 / 3
    ref = np.array([[0, 0], [h, 0], [0, h], [h, h]], dtype=float) - 0.5 * h
    idx = [(1, 0), (2, 0), (1, 1), (2, 1)]
    dth = total_angle / n_steps
    err = np.zeros(5, dtype=np.int64)        # (code, k, j, k_min_dt, j_min_dt)
    dt = 1e-9
    for n in range(n_steps):
        c0, s0_ = np.cos(n * dth), np.sin(n * dth)
        c1, s1 = np.cos((n + 1) * dth), np.sin((n + 1) * dth)
        for (i, j), (X, Y_) in zip(idx, ref):
            # exact rigid positions at t^n and t^{n+1} about the zone centre; the chord
            # velocity on the mid-step geometry has exactly zero strain rate (Cayley)
            x0 = np.array([c0 * X - s0_ * Y_, s0_ * X + c0 * Y_])
            x1 = np.array([c1 * X - s1 * Y_, s1 * X + c1 * Y_])
            part.nodes[L.N_VX:L.N_VY + 1, i, j] = (x1 - x0) / dt
            # displacement from the node's reference lattice position (local column i-1)
            part.nodes[L.N_DX:L.N_DY + 1, i, j] = x1 + 0.5 * h - np.array([(i - 1) * h, j * h])
        zone_update_kernel(part.nodes, part.zones, MATS, h, dt, 0.0, 0.0, 0.0, err)
    assert err[0] == 0
    s = z[:, k, 0]
    p = s[L.Z_P]
    return s[L.Z_SXX] - p, s[L.Z_SYY] - p, s[L.Z_SXY], s[L.Z_AREA]


def test_rigid_rotation_rotates_the_stress():
    # Jaumann correction: a 90-degree rigid rotation turns sigma_xx into sigma_yy; the
    # explicit update is first order in the step angle, so the error falls ~ 1/N
    errs = []
    for n in (100, 1000):
        sxx, syy, sxy, area = _rotate_zone(n)
        assert abs(area - 1e-6) < 1e-18           # a rigid motion keeps the area
        errs.append(np.hypot(syy - 1e8, sxy) / 1e8 + abs(sxx) / 1e8)
    assert errs[1] < 0.02, errs
    assert errs[0] / errs[1] > 5, errs               # ~10x for 10x more steps


def test_lumped_mass_is_quarter_of_zone_masses():
    part = _part(3, 2, 1e-3)
    m = part.nodes[L.N_MASS, 1:5, :]
    mz = 7800.0 * 1e-6
    assert np.isclose(m[1, 1], mz) and np.isclose(m[0, 0], mz / 4) and np.isclose(m[1, 0], mz / 2)
    assert np.isclose(m.sum(), 6 * mz)
