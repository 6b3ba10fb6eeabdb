"""Numba kernels of the Wilkins (HEMP-type) Lagrangian grid, plane strain.

Pure functions over the local arrays described in :mod:`hpc_mca.grid.layout`; they know
nothing of MPI, files or job descriptions.

One time step is two kernels:

* :func:`node_update_kernel` — nodal force at t^n gathered from the corner forces of the
  (up to) four surrounding zones in a fixed order, velocity to t^{n+1/2}, displacement to
  t^{n+1}, prescribed-velocity boundary values;
* :func:`zone_update_kernel` — strain rates on the mid-step geometry, area and volumetric
  rate, hypoelastic deviator with Jaumann rotation, incremental elastic pressure, von Mises
  radial return with linear hardening, artificial viscosity, internal energy, and the corner
  forces (stress + Flanagan–Belytschko hourglass viscosity) that the next step gathers.

Gathering (not scattering) the force of each node makes its sum order independent of the
decomposition, so a run is bitwise identical on any number of ranks.

How the zone update is written for the compiler. Its results are bitwise those of the plain
per-zone loop it replaced (the same floating-point operations on the same operands in the
same order; no ``fastmath``, so no reassociation and no FMA contraction; the smallest step
and the first failing zone found in the same (k, j) order):

* A zone column is processed in chunks of up to ``CHUNK`` rows through one scratch buffer
  (float64; slot ``s`` of row ``t`` of the chunk is ``buf[s * SLOT + t]``). The slots lie at
  constant distances in one allocation, so LLVM proves that a loop over the rows carries no
  dependence and vectorises it (4 rows per AVX2 instruction) with no run-time alias check;
  a loop over the many field rows of the arrays themselves would need more run-time checks
  than LLVM makes, and would stay scalar.
* A chunk is three kinds of loops: copies of field rows into slots (unit stride); four
  compute loops over the rows (strain rates, stress, corner forces, stable step: slots in,
  slots out, each branch of the per-zone code a select between values both sides compute,
  which is exact per lane; four short loops rather than one long one, so that the core
  overlaps iterations instead of waiting on the latency of the divides and square roots);
  and copies of the results back. A chunk is cut into runs of zones of one material whose
  constants (and the products of them that the formulas form first, such as ``2 G``) are
  loop invariants, with a compiled form without the radial return for materials that
  cannot yield.
* What does not vectorise runs over the chunk's results afterwards: the smallest stable
  step and its zone (strict ``<`` in row order) and, only when the compute loops counted a
  failing zone, the search for the first one.
* Buffer indices are ``uint64`` (numba then emits no negative-index wraparound), and
  ``error_model="numpy"`` makes a float division one instruction (no zero test; every
  divisor is positive in a valid state, and an invalid state is flagged, not raised).

The node update stays a scalar loop: it does about 35 flops per node against some 25 loads,
and the vectorised forms tried (through the buffer, or reading the arrays in several short
loops) moved more data than they saved and ran slower.
"""
import math

import numpy as np

from hpc_mca.grid.layout import (
    ERR_INVERTED, ERR_NONE, ERR_NONFINITE, M_CP, M_G, M_H, M_K, M_Y0, N_DX, N_DY, N_MASS,
    N_VX, N_VY, Z_AREA, Z_EINT, Z_EPSP, Z_F0, Z_MASS, Z_MAT, Z_P, Z_Q, Z_SXX, Z_SXY, Z_SYY,
    Z_SZZ,
)
from hpc_mca.jit import njit

CHUNK = 256        # rows of a column per chunk (the chunks of a column are of equal size)
# elements per buffer slot: at least CHUNK + 1 rows (node slots), and at least 256 apart:
# LLVM limits the vector width to 2 when a store and a later load of the loop lie less than
# 64 vectors apart at a distance that is not a multiple of the vector (store-to-load
# forwarding), as slot s at row t and slot s' at row t + 1 always are
SLOT = 264
_U1 = np.uint64(1)


def _at(slot):
    """Offset of a buffer slot, uint64 (a compile-time constant in the kernels)."""
    return np.uint64(slot * SLOT)


# --- zone update: buffer slots ---------------------------------------------------------------
# node rows j0 .. j0+m of node column k (left, "L") and k+1 (right, "R")
ZN_LDX, ZN_LDY, ZN_LVX, ZN_LVY, ZN_RDX, ZN_RDY, ZN_RVX, ZN_RVY = range(8)
# zone rows j0 .. j0+m-1: slot ZS_STATE + f holds zone field f (fields Z_SXX .. Z_F0+7), the
# state in place (inputs overwritten by the results), then the step and the error code
ZS_STATE = 8
ZS_DT = ZS_STATE + Z_F0 + 8
ZS_CODE = ZS_DT + 1
# scratch between the compute loops: hourglass coefficient, volumetric strain rate, areas
# at t^{n+1} and t^{n+1/2}, velocity gradient
ZS_HGC, ZS_VRATE, ZS_ANEW, ZS_AHALF, ZS_DUDX, ZS_DUDY, ZS_DVDX, ZS_DVDY = \
    range(ZS_CODE + 1, ZS_CODE + 9)
ZONE_SLOTS = ZS_DVDY + 1
_LDX, _LDY, _LVX, _LVY = _at(ZN_LDX), _at(ZN_LDY), _at(ZN_LVX), _at(ZN_LVY)
_RDX, _RDY, _RVX, _RVY = _at(ZN_RDX), _at(ZN_RDY), _at(ZN_RVX), _at(ZN_RVY)
_SXX, _SYY, _SXY, _SZZ = (_at(ZS_STATE + f) for f in (Z_SXX, Z_SYY, Z_SXY, Z_SZZ))
_P, _Q, _AREA, _EPSP = (_at(ZS_STATE + f) for f in (Z_P, Z_Q, Z_AREA, Z_EPSP))
_EINT, _ZMASS = _at(ZS_STATE + Z_EINT), _at(ZS_STATE + Z_MASS)
_F1X, _F1Y, _F2X, _F2Y, _F3X, _F3Y, _F4X, _F4Y = (_at(ZS_STATE + Z_F0 + c) for c in range(8))
_DT, _CODE, _HGC, _VRATE = _at(ZS_DT), _at(ZS_CODE), _at(ZS_HGC), _at(ZS_VRATE)
_ANEW, _AHALF = _at(ZS_ANEW), _at(ZS_AHALF)
_DUDX, _DUDY, _DVDX, _DVDY = _at(ZS_DUDX), _at(ZS_DUDY), _at(ZS_DVDX), _at(ZS_DVDY)
# zone fields read into the buffer, and written back (eps_p only where plasticity can act)
ZONE_IN = np.array([Z_SXX, Z_SYY, Z_SXY, Z_SZZ, Z_P, Z_Q, Z_AREA, Z_EPSP, Z_EINT, Z_MASS])
ZONE_OUT = np.array([Z_SXX, Z_SYY, Z_SXY, Z_SZZ, Z_P, Z_Q, Z_AREA, Z_EINT]
                    + [Z_F0 + c for c in range(8)])
# error codes in the code slot: 0 none; -ERR_*: the zone's area test failed (nothing of the
# zone is stored); +ERR_NONFINITE: a non-finite result (the zone is stored, as before)


# --------------------------------------------------------------------------------------------
# row copies between field columns of the (F, columns, rows) arrays and buffer slots
@njit(cache=True, error_model="numpy")
def _load(buf, slot, t0, src, f, k, lo, m):
    """buf[slot*SLOT + t0 + t] = src[f, k, lo + t], t < m."""
    o = np.uint64(slot * SLOT + t0)
    ulo = np.uint64(lo)
    for t in range(np.uint64(m)):
        buf[o + t] = src[f, k, ulo + t]


@njit(cache=True, error_model="numpy")
def _load_nodes(buf, nodes, k, lo, m):
    """The eight node slots: dx, dy, vx, vy of node rows lo .. lo+m-1 of node columns k and
    k + 1 (one loop over eight rows of the array: within the eight run-time overlap checks
    that LLVM makes, and eight streams in flight instead of one)."""
    ulo = np.uint64(lo)
    for t in range(np.uint64(m)):
        j = ulo + t
        buf[_LDX + t] = nodes[N_DX, k, j]
        buf[_LDY + t] = nodes[N_DY, k, j]
        buf[_LVX + t] = nodes[N_VX, k, j]
        buf[_LVY + t] = nodes[N_VY, k, j]
        buf[_RDX + t] = nodes[N_DX, k + 1, j]
        buf[_RDY + t] = nodes[N_DY, k + 1, j]
        buf[_RVX + t] = nodes[N_VX, k + 1, j]
        buf[_RVY + t] = nodes[N_VY, k + 1, j]


@njit(cache=True, error_model="numpy")
def _load_zone_state(buf, zones, k, lo, m, eps_p):
    """The zone-state slots of zone rows lo .. lo+m-1 of column k (eps_p only if asked), in
    two loops of at most five array rows."""
    ulo = np.uint64(lo)
    for t in range(np.uint64(m)):
        j = ulo + t
        buf[_SXX + t] = zones[Z_SXX, k, j]
        buf[_SYY + t] = zones[Z_SYY, k, j]
        buf[_SXY + t] = zones[Z_SXY, k, j]
        buf[_SZZ + t] = zones[Z_SZZ, k, j]
        buf[_P + t] = zones[Z_P, k, j]
    for t in range(np.uint64(m)):
        j = ulo + t
        buf[_Q + t] = zones[Z_Q, k, j]
        buf[_AREA + t] = zones[Z_AREA, k, j]
        buf[_EINT + t] = zones[Z_EINT, k, j]
        buf[_ZMASS + t] = zones[Z_MASS, k, j]
    if eps_p:
        _load(buf, ZS_STATE + Z_EPSP, 0, zones, Z_EPSP, k, lo, m)


@njit(cache=True, error_model="numpy")
def _store3(buf, zones, f0, f1, f2, k, lo, a, b):
    """zones[f, k, lo + t] = slot ZS_STATE + f, a <= t < b, for three fields in one loop
    (three written array rows need six run-time overlap checks; four would need ten)."""
    o0 = np.uint64((ZS_STATE + f0) * SLOT)
    o1 = np.uint64((ZS_STATE + f1) * SLOT)
    o2 = np.uint64((ZS_STATE + f2) * SLOT)
    ulo = np.uint64(lo)
    for t in range(np.uint64(a), np.uint64(b)):
        j = ulo + t
        zones[f0, k, j] = buf[o0 + t]
        zones[f1, k, j] = buf[o1 + t]
        zones[f2, k, j] = buf[o2 + t]


@njit(cache=True, error_model="numpy")
def _store(buf, slot, dst, f, k, lo, a, b):
    """dst[f, k, lo + t] = buf[slot*SLOT + t], a <= t < b."""
    o = np.uint64(slot * SLOT)
    ulo = np.uint64(lo)
    for t in range(np.uint64(a), np.uint64(b)):
        dst[f, k, ulo + t] = buf[o + t]


# --------------------------------------------------------------------------------------------
# node masses (set-up)
@njit(cache=True)
def node_mass_kernel(nodes, zones):
    """Lumped node masses: a quarter of the mass of each active zone around the node.

    nodes: (NODE_NF, nnl, ny+1), zones: (ZONE_NW, nnl-1, ny); writes nodes[N_MASS].
    Ghost node columns get incomplete masses, which is harmless (only owned nodes move).
    """
    nnl, ny1 = nodes.shape[1], nodes.shape[2]
    nzl, ny = zones.shape[1], zones.shape[2]
    for i in range(nnl):
        for j in range(ny1):
            m = 0.0
            for dk in range(2):
                k = i - 1 + dk
                if k < 0 or k >= nzl:
                    continue
                for dl in range(2):
                    l = j - 1 + dl
                    if l < 0 or l >= ny:
                        continue
                    if zones[Z_MAT, k, l] >= 0.0:
                        m += 0.25 * zones[Z_MASS, k, l]
            nodes[N_MASS, i, j] = m


# --------------------------------------------------------------------------------------------
# node update (a scalar loop: see the module docstring)
@njit(cache=True)
def node_update_kernel(nodes, zones, fext, bc_flag, bc_val, i_lo, i_hi, dt_v, dt_x):
    """Advance the owned nodes (local columns i_lo <= i < i_hi) by one leapfrog step.

    Parameters
    ----------
    nodes : (NODE_NF, nnl, ny+1) float64, updated in place.
    zones : (ZONE_NW, nnl-1, ny) float64, corner forces at t^n are read.
    fext : (2, nnl, ny+1) external force at t^n (boundary tractions), N/m.
    bc_flag : (2, nnl, ny+1) int8, 1 where the velocity component is prescribed.
    bc_val : (2, nnl, ny+1) prescribed velocity at t^{n+1/2}, m/s.
    dt_v : step for the velocity update (mean of the two half steps), s.
    dt_x : step for the displacement update, s.

    Returns
    -------
    (kinetic energy at t^n as 1/2 m v^{n-1/2}.v^{n+1/2}, J/m: with the mid-step stress
     work this is the energy leapfrog conserves exactly for a linear system;
     work of external forces and of boundary reactions over the step, J/m)
    """
    ny1 = nodes.shape[2]
    nzl, ny = zones.shape[1], zones.shape[2]
    ke = 0.0
    work = 0.0
    for i in range(i_lo, i_hi):
        for j in range(ny1):
            m = nodes[N_MASS, i, j]
            if m <= 0.0:
                continue
            fx = 0.0
            fy = 0.0
            # fixed gather order: zone below-left, below-right, above-left, above-right;
            # the node is corner 3, 4, 2, 1 of those zones (corners counted from 1).
            if j - 1 >= 0:
                if i - 1 >= 0 and zones[Z_MAT, i - 1, j - 1] >= 0.0:
                    fx += zones[Z_F0 + 4, i - 1, j - 1]
                    fy += zones[Z_F0 + 5, i - 1, j - 1]
                if i < nzl and zones[Z_MAT, i, j - 1] >= 0.0:
                    fx += zones[Z_F0 + 6, i, j - 1]
                    fy += zones[Z_F0 + 7, i, j - 1]
            if j < ny:
                if i - 1 >= 0 and zones[Z_MAT, i - 1, j] >= 0.0:
                    fx += zones[Z_F0 + 2, i - 1, j]
                    fy += zones[Z_F0 + 3, i - 1, j]
                if i < nzl and zones[Z_MAT, i, j] >= 0.0:
                    fx += zones[Z_F0 + 0, i, j]
                    fy += zones[Z_F0 + 1, i, j]
            ex = fext[0, i, j]
            ey = fext[1, i, j]
            vxo = nodes[N_VX, i, j]
            vyo = nodes[N_VY, i, j]
            vx = vxo + dt_v * (fx + ex) / m
            vy = vyo + dt_v * (fy + ey) / m
            if bc_flag[0, i, j] != 0:
                vs = bc_val[0, i, j]
                work += m * (vs - vx) * 0.5 * (vxo + vs)
                vx = vs
            if bc_flag[1, i, j] != 0:
                vs = bc_val[1, i, j]
                work += m * (vs - vy) * 0.5 * (vyo + vs)
                vy = vs
            work += dt_v * (ex * 0.5 * (vxo + vx) + ey * 0.5 * (vyo + vy))
            ke += 0.5 * m * (vxo * vx + vyo * vy)
            nodes[N_VX, i, j] = vx
            nodes[N_VY, i, j] = vy
            nodes[N_DX, i, j] += dt_x * vx
            nodes[N_DY, i, j] += dt_x * vy
    return ke, work


# --------------------------------------------------------------------------------------------
# zone update
@njit(cache=True)
def _corner_forces(zones, k, j, x2, y2, x3, y3, x4, y4, sxx, syy, sxy, area,
                   vx1, vy1, vx2, vy2, vx3, vy3, vx4, vy4, hg_coef):
    """Corner forces of zone (k, j) from its total stress and hourglass viscosity (the
    scalar form, used at start-up by :func:`zone_forces_kernel`).

    Node 1 is the origin of the local coordinates (x1 = y1 = 0). ``hg_coef`` is
    (kappa/4) rho c sqrt(A); returns the hourglass dissipation rate, W/m.
    """
    # B_a = dA/dx_a = 1/2 (y_{a+1} - y_{a-1}, x_{a-1} - x_{a+1})
    b1x = 0.5 * (y2 - y4)
    b1y = 0.5 * (x4 - x2)
    b2x = 0.5 * (y3 - 0.0)
    b2y = 0.5 * (0.0 - x3)
    b3x = 0.5 * (y4 - y2)
    b3y = 0.5 * (x2 - x4)
    b4x = 0.5 * (0.0 - y3)
    b4y = 0.5 * (x3 - 0.0)
    f1x = -(sxx * b1x + sxy * b1y)
    f1y = -(sxy * b1x + syy * b1y)
    f2x = -(sxx * b2x + sxy * b2y)
    f2y = -(sxy * b2x + syy * b2y)
    f3x = -(sxx * b3x + sxy * b3y)
    f3y = -(sxy * b3x + syy * b3y)
    f4x = -(sxx * b4x + sxy * b4y)
    f4y = -(sxy * b4x + syy * b4y)
    dissip = 0.0
    if hg_coef > 0.0:
        # Flanagan-Belytschko: gamma_a = Gamma_a - (1/A)[(sum Gamma_b x_b) B_ax + (..y..) B_ay]
        hx = 0.0 - x2 + x3 - x4
        hy = 0.0 - y2 + y3 - y4
        inv_a = 1.0 / area
        g1 = 1.0 - (hx * b1x + hy * b1y) * inv_a
        g2 = -1.0 - (hx * b2x + hy * b2y) * inv_a
        g3 = 1.0 - (hx * b3x + hy * b3y) * inv_a
        g4 = -1.0 - (hx * b4x + hy * b4y) * inv_a
        gdx = g1 * vx1 + g2 * vx2 + g3 * vx3 + g4 * vx4
        gdy = g1 * vy1 + g2 * vy2 + g3 * vy3 + g4 * vy4
        f1x -= hg_coef * gdx * g1
        f1y -= hg_coef * gdy * g1
        f2x -= hg_coef * gdx * g2
        f2y -= hg_coef * gdy * g2
        f3x -= hg_coef * gdx * g3
        f3y -= hg_coef * gdy * g3
        f4x -= hg_coef * gdx * g4
        f4y -= hg_coef * gdy * g4
        dissip = hg_coef * (gdx * gdx + gdy * gdy)
    zones[Z_F0 + 0, k, j] = f1x
    zones[Z_F0 + 1, k, j] = f1y
    zones[Z_F0 + 2, k, j] = f2x
    zones[Z_F0 + 3, k, j] = f2y
    zones[Z_F0 + 4, k, j] = f3x
    zones[Z_F0 + 5, k, j] = f3y
    zones[Z_F0 + 6, k, j] = f4x
    zones[Z_F0 + 7, k, j] = f4y
    return dissip


# The per-zone arithmetic runs in four loops over the rows of a run. Each loop body is short
# enough for the core to overlap several iterations (one long body with divides and square
# roots on its critical path left the core waiting on their latency); what a later loop needs
# is either kept in a scratch slot or recomputed from the same operands by the same
# operations (the geometry from the node slots), which gives the same bits.
@njit(inline="always", error_model="numpy")
def _geometry(buf, t, h):
    """Positions at t^{n+1} of corners 2..4 relative to corner 1 (reference offsets plus
    displacement differences, so the result does not depend on the periodic image)."""
    t1 = t + _U1
    dx1 = buf[_LDX + t]
    dy1 = buf[_LDY + t]
    x2 = h + (buf[_RDX + t] - dx1)
    y2 = buf[_RDY + t] - dy1
    x3 = h + (buf[_RDX + t1] - dx1)
    y3 = h + (buf[_RDY + t1] - dy1)
    x4 = buf[_LDX + t1] - dx1
    y4 = h + (buf[_LDY + t1] - dy1)
    return x2, y2, x3, y3, x4, y4


@njit(inline="always", error_model="numpy")
def _strain_rate_rows(buf, a, b, h, dt):
    """Loop 1: areas at t^{n+1} and t^{n+1/2} and the velocity gradient on the mid-step
    geometry (Wilkins' contour integral), into scratch slots."""
    half_dt = 0.5 * dt
    for t in range(np.uint64(a), np.uint64(b)):
        t1 = t + _U1
        # velocities of corners 1..4 (counter-clockwise): node rows j and j + 1 of the left
        # (corners 1, 4) and the right (2, 3) node column
        vx1 = buf[_LVX + t]
        vy1 = buf[_LVY + t]
        vx2 = buf[_RVX + t]
        vy2 = buf[_RVY + t]
        vx3 = buf[_RVX + t1]
        vy3 = buf[_RVY + t1]
        vx4 = buf[_LVX + t1]
        vy4 = buf[_LVY + t1]
        x2, y2, x3, y3, x4, y4 = _geometry(buf, t, h)
        # mid-step positions x^{n+1/2} = x^{n+1} - dt/2 v^{n+1/2} (relative to node 1)
        hx2 = x2 - half_dt * (vx2 - vx1)
        hy2 = y2 - half_dt * (vy2 - vy1)
        hx3 = x3 - half_dt * (vx3 - vx1)
        hy3 = y3 - half_dt * (vy3 - vy1)
        hx4 = x4 - half_dt * (vx4 - vx1)
        hy4 = y4 - half_dt * (vy4 - vy1)
        a_half = 0.5 * (hx3 * (hy4 - hy2) - (hx4 - hx2) * hy3)
        inv2a = 0.5 / a_half
        buf[_ANEW + t] = 0.5 * (x3 * (y4 - y2) - (x4 - x2) * y3)
        buf[_AHALF + t] = a_half
        buf[_DUDX + t] = ((vx2 - vx4) * hy3 - (vx3 - vx1) * (hy2 - hy4)) * inv2a
        buf[_DUDY + t] = -((vx2 - vx4) * hx3 - (vx3 - vx1) * (hx2 - hx4)) * inv2a
        buf[_DVDX + t] = ((vy2 - vy4) * hy3 - (vy3 - vy1) * (hy2 - hy4)) * inv2a
        buf[_DVDY + t] = -((vy2 - vy4) * hx3 - (vy3 - vy1) * (hx2 - hx4)) * inv2a


@njit(inline="always", error_model="numpy")
def _stress_rows(buf, a, b, dt, g, bulk, c, y0, hard, cq, cl, kappa, plastic):
    """Loop 2: stress deviator (hypoelastic, Jaumann rotation), pressure, radial return
    (only where ``plastic``, a constant of the compiled form), artificial viscosity and
    internal energy (before the hourglass dissipation) into the state slots; the hourglass
    coefficient, the volumetric rate and the area test into scratch slots."""
    # products of run constants, formed as the per-zone formulas form them first
    two_g = 2.0 * g
    g3h = 3.0 * g + hard
    clc = cl * c
    cq2 = cq * cq
    k4 = 0.25 * kappa
    visc = cq > 0.0 or cl > 0.0
    hg = kappa > 0.0
    for t in range(np.uint64(a), np.uint64(b)):
        a_new = buf[_ANEW + t]
        a_half = buf[_AHALF + t]
        dudx = buf[_DUDX + t]
        dudy = buf[_DUDY + t]
        dvdx = buf[_DVDX + t]
        dvdy = buf[_DVDY + t]
        a_old = buf[_AREA + t]
        vrate = (a_new - a_old) / (dt * a_half)          # (dV/dt)/V
        exy = 0.5 * (dudy + dvdx)
        w = 0.5 * (dvdx - dudy)
        third = vrate / 3.0
        # old total stress (for the mid-step work)
        sxx = buf[_SXX + t]
        syy = buf[_SYY + t]
        sxy = buf[_SXY + t]
        szz = buf[_SZZ + t]
        p = buf[_P + t]
        q = buf[_Q + t]
        oxx = sxx - (p + q)
        oyy = syy - (p + q)
        oxy = sxy
        nxx = sxx + two_g * (dudx - third) * dt - 2.0 * w * sxy * dt
        nyy = syy + two_g * (dvdy - third) * dt + 2.0 * w * sxy * dt
        nxy = sxy + two_g * exy * dt + w * (sxx - syy) * dt
        nzz = szz - two_g * third * dt
        p_new = p - bulk * (a_new - a_old) / a_half
        if plastic:
            # von Mises radial return with linear hardening
            eps_p = buf[_EPSP + t]
            j2 = 0.5 * (nxx * nxx + nyy * nyy + nzz * nzz) + nxy * nxy
            seq = math.sqrt(3.0 * j2)
            yld = y0 + hard * eps_p
            deps = (seq - yld) / g3h
            scale = (yld + hard * deps) / seq
            yielded = seq > yld
            nxx = nxx * scale if yielded else nxx
            nyy = nyy * scale if yielded else nyy
            nxy = nxy * scale if yielded else nxy
            nzz = nzz * scale if yielded else nzz
            buf[_EPSP + t] = eps_p + deps if yielded else eps_p
        # artificial viscosity (compression only)
        rho = buf[_ZMASS + t] / a_new
        sqa = math.sqrt(a_new)
        q_new = rho * (cq2 * a_new * vrate * vrate + clc * sqa * (-vrate)) \
            if (vrate < 0.0) & visc else 0.0
        txx = nxx - (p_new + q_new)
        tyy = nyy - (p_new + q_new)
        # internal energy: mid-step stress times strain rate (plane strain: no zz work)
        power = (0.5 * (oxx + txx) * dudx + 0.5 * (oyy + tyy) * dvdy
                 + (oxy + nxy) * exy)
        buf[_SXX + t] = nxx
        buf[_SYY + t] = nyy
        buf[_SXY + t] = nxy
        buf[_SZZ + t] = nzz
        buf[_P + t] = p_new
        buf[_Q + t] = q_new
        buf[_AREA + t] = a_new
        buf[_EINT + t] = buf[_EINT + t] + power * a_half * dt
        buf[_HGC + t] = k4 * rho * c * sqa if hg else 0.0
        buf[_VRATE + t] = vrate
        # the area test: a zone that fails it is left as it was (no state stored, no step)
        ok = (a_new > 0.0) & (a_half > 0.0)
        buf[_CODE + t] = 0.0 if ok else (-float(ERR_INVERTED) if a_new == a_new
                                         else -float(ERR_NONFINITE))


@njit(inline="always", error_model="numpy")
def _force_rows(buf, a, b, h, dt, kappa):
    """Loop 3: corner forces (stress and Flanagan-Belytschko hourglass viscosity), the
    hourglass dissipation added to the internal energy, and the non-finite test."""
    hg = kappa > 0.0
    for t in range(np.uint64(a), np.uint64(b)):
        t1 = t + _U1
        x2, y2, x3, y3, x4, y4 = _geometry(buf, t, h)
        nxy = buf[_SXY + t]
        pq = buf[_P + t] + buf[_Q + t]
        txx = buf[_SXX + t] - pq
        tyy = buf[_SYY + t] - pq
        e_int = buf[_EINT + t]
        # B_a = dA/dx_a = 1/2 (y_{a+1} - y_{a-1}, x_{a-1} - x_{a+1})
        b1x = 0.5 * (y2 - y4)
        b1y = 0.5 * (x4 - x2)
        b2x = 0.5 * (y3 - 0.0)
        b2y = 0.5 * (0.0 - x3)
        b3x = 0.5 * (y4 - y2)
        b3y = 0.5 * (x2 - x4)
        b4x = 0.5 * (0.0 - y3)
        b4y = 0.5 * (x3 - 0.0)
        f1x = -(txx * b1x + nxy * b1y)
        f1y = -(nxy * b1x + tyy * b1y)
        f2x = -(txx * b2x + nxy * b2y)
        f2y = -(nxy * b2x + tyy * b2y)
        f3x = -(txx * b3x + nxy * b3y)
        f3y = -(nxy * b3x + tyy * b3y)
        f4x = -(txx * b4x + nxy * b4y)
        f4y = -(nxy * b4x + tyy * b4y)
        dissip = 0.0
        if hg:
            # where hg_coef > 0: gamma_a = Gamma_a - (1/A)[(sum Gamma_b x_b) B_ax + (..y..) B_ay]
            hg_coef = buf[_HGC + t]
            hx = 0.0 - x2 + x3 - x4
            hy = 0.0 - y2 + y3 - y4
            inv_a = 1.0 / buf[_AREA + t]
            g1 = 1.0 - (hx * b1x + hy * b1y) * inv_a
            g2 = -1.0 - (hx * b2x + hy * b2y) * inv_a
            g3 = 1.0 - (hx * b3x + hy * b3y) * inv_a
            g4 = -1.0 - (hx * b4x + hy * b4y) * inv_a
            gdx = (g1 * buf[_LVX + t] + g2 * buf[_RVX + t] + g3 * buf[_RVX + t1]
                   + g4 * buf[_LVX + t1])
            gdy = (g1 * buf[_LVY + t] + g2 * buf[_RVY + t] + g3 * buf[_RVY + t1]
                   + g4 * buf[_LVY + t1])
            use = hg_coef > 0.0
            f1x = f1x - hg_coef * gdx * g1 if use else f1x
            f1y = f1y - hg_coef * gdy * g1 if use else f1y
            f2x = f2x - hg_coef * gdx * g2 if use else f2x
            f2y = f2y - hg_coef * gdy * g2 if use else f2y
            f3x = f3x - hg_coef * gdx * g3 if use else f3x
            f3y = f3y - hg_coef * gdy * g3 if use else f3y
            f4x = f4x - hg_coef * gdx * g4 if use else f4x
            f4y = f4y - hg_coef * gdy * g4 if use else f4y
            dissip = hg_coef * (gdx * gdx + gdy * gdy) if use else 0.0
        buf[_F1X + t] = f1x
        buf[_F1Y + t] = f1y
        buf[_F2X + t] = f2x
        buf[_F2Y + t] = f2y
        buf[_F3X + t] = f3x
        buf[_F3Y + t] = f3y
        buf[_F4X + t] = f4x
        buf[_F4Y + t] = f4y
        buf[_EINT + t] = e_int + dissip * dt
        nonfinite = (e_int != e_int) | (txx != txx) | (tyy != tyy) | (nxy != nxy)
        code = buf[_CODE + t]
        buf[_CODE + t] = float(ERR_NONFINITE) if (code == 0.0) & nonfinite else code


@njit(inline="always", error_model="numpy")
def _step_rows(buf, a, b, h, c, cq, cl):
    """Loop 4: the Courant-limited step L/(sqrt(c^2+b^2)+b), L = A / longest side (+inf for
    a zone that failed the area test). Returns the number of zones with an error code."""
    cc = c * c
    clc = cl * c
    cq2x = 2.0 * cq * cq
    nbad = 0
    for t in range(np.uint64(a), np.uint64(b)):
        x2, y2, x3, y3, x4, y4 = _geometry(buf, t, h)
        s1 = x2 * x2 + y2 * y2
        s2 = (x3 - x2) * (x3 - x2) + (y3 - y2) * (y3 - y2)
        s3 = (x4 - x3) * (x4 - x3) + (y4 - y3) * (y4 - y3)
        s4 = x4 * x4 + y4 * y4
        smax = max(max(s1, s2), max(s3, s4))
        lz = buf[_AREA + t] / math.sqrt(smax)
        vrate = buf[_VRATE + t]
        bq = clc + cq2x * lz * (-vrate) if vrate < 0.0 else 0.0
        dtz = lz / (math.sqrt(cc + bq * bq) + bq)
        code = buf[_CODE + t]
        buf[_DT + t] = dtz if code >= 0.0 else np.inf
        nbad += 0 if code == 0.0 else 1
    return nbad


@njit(cache=True, error_model="numpy")
def _zone_rows_elastic(buf, a, b, h, dt, g, bulk, c, y0, hard, cq, cl, kappa):
    """The compute loops of the zone update for a material without yield (rows a..b-1);
    returns the number of zones with an error code."""
    _strain_rate_rows(buf, a, b, h, dt)
    _stress_rows(buf, a, b, dt, g, bulk, c, y0, hard, cq, cl, kappa, False)
    _force_rows(buf, a, b, h, dt, kappa)
    return _step_rows(buf, a, b, h, c, cq, cl)


@njit(cache=True, error_model="numpy")
def _zone_rows_plastic(buf, a, b, h, dt, g, bulk, c, y0, hard, cq, cl, kappa):
    """As _zone_rows_elastic, for a material with a finite yield stress."""
    _strain_rate_rows(buf, a, b, h, dt)
    _stress_rows(buf, a, b, dt, g, bulk, c, y0, hard, cq, cl, kappa, True)
    _force_rows(buf, a, b, h, dt, kappa)
    return _step_rows(buf, a, b, h, c, cq, cl)


@njit(cache=True, error_model="numpy")
def _store_zone_rows(buf, zones, k, j0, a, b, plastic, masked):
    """Zone fields of rows a <= t < b of the chunk back from the buffer; ``masked``: skip
    the zones whose area test failed (error code < 0), as the scalar update did."""
    if not masked:
        _store3(buf, zones, Z_SXX, Z_SYY, Z_SXY, k, j0, a, b)
        _store3(buf, zones, Z_SZZ, Z_P, Z_Q, k, j0, a, b)
        _store3(buf, zones, Z_AREA, Z_EINT, Z_F0, k, j0, a, b)
        _store3(buf, zones, Z_F0 + 1, Z_F0 + 2, Z_F0 + 3, k, j0, a, b)
        _store3(buf, zones, Z_F0 + 4, Z_F0 + 5, Z_F0 + 6, k, j0, a, b)
        _store(buf, ZS_STATE + Z_F0 + 7, zones, Z_F0 + 7, k, j0, a, b)
        if plastic:
            _store(buf, ZS_STATE + Z_EPSP, zones, Z_EPSP, k, j0, a, b)
        return
    for t in range(a, b):
        if buf[ZS_CODE * SLOT + t] < 0.0:
            continue
        for e in range(ZONE_OUT.shape[0]):
            f = ZONE_OUT[e]
            zones[f, k, j0 + t] = buf[(ZS_STATE + f) * SLOT + t]
        if plastic:
            zones[Z_EPSP, k, j0 + t] = buf[(ZS_STATE + Z_EPSP) * SLOT + t]


@njit(cache=True)
def _can_yield(y0):
    """Whether a material with yield stress y0 can yield: seq > y0 + H eps_p is false for
    every seq (NaN included) when y0 = +inf, so the radial return is skipped exactly."""
    return not (y0 == np.inf)


@njit(cache=True, error_model="numpy")
def _zone_chunk(nodes, zones, mats, h, dt, cq, cl, kappa, err, buf, k, j0, m, any_plastic,
                dt_min):
    """Zone update of rows j0 .. j0+m-1 of zone column k (see zone_update_kernel); returns
    the smallest stable step so far (dt_min: the one before this chunk)."""
    loaded = False
    a = 0
    while a < m:
        mf = zones[Z_MAT, k, j0 + a]
        if mf < 0.0:                      # no zone here
            a += 1
            continue
        b = a + 1                         # a run of zones of one material: rows a .. b-1
        while b < m and zones[Z_MAT, k, j0 + b] == mf:
            b += 1
        if not loaded:
            _load_nodes(buf, nodes, k, j0, m + 1)       # node rows j0 .. j0+m
            _load_zone_state(buf, zones, k, j0, m, any_plastic)
            loaded = True
        mi = int(mf)
        g, bulk, c = mats[mi, M_G], mats[mi, M_K], mats[mi, M_CP]
        y0, hard = mats[mi, M_Y0], mats[mi, M_H]
        plastic = _can_yield(y0)
        if plastic:
            nbad = _zone_rows_plastic(buf, a, b, h, dt, g, bulk, c, y0, hard, cq, cl, kappa)
        else:
            nbad = _zone_rows_elastic(buf, a, b, h, dt, g, bulk, c, y0, hard, cq, cl, kappa)
        _store_zone_rows(buf, zones, k, j0, a, b, plastic, nbad > 0)
        # the smallest stable step and its zone: the first smallest in (k, j) order
        for t in range(a, b):
            d = buf[ZS_DT * SLOT + t]
            if d < dt_min:
                dt_min = d
                if err.shape[0] >= 5:
                    err[3] = k
                    err[4] = j0 + t
        if nbad > 0 and err[0] == ERR_NONE:
            for t in range(a, b):
                code = buf[ZS_CODE * SLOT + t]
                if code != 0.0:
                    err[0] = int(abs(code))
                    err[1] = k
                    err[2] = j0 + t
                    break
        a = b
    return dt_min


@njit(cache=True, error_model="numpy")
def zone_update_kernel(nodes, zones, mats, h, dt, cq, cl, kappa, err):
    """Update every active local zone from t^n to t^{n+1}; return the stable step.

    Parameters
    ----------
    nodes : (NODE_NF, nnl, ny+1), displacements at t^{n+1} and velocities at t^{n+1/2}.
    zones : (ZONE_NW, nnl-1, ny), updated in place (stress, area, energy, corner forces).
    mats : (n_materials, MAT_NC) material table (rho, G, K, Y0, H, c_p).
    h : reference zone size, m.   dt : step t^n -> t^{n+1}, s.
    cq, cl : quadratic and linear artificial-viscosity coefficients (C_Q, C_L).
    kappa : hourglass viscosity coefficient.
    err : int64 array of length 5, set to (code, k, j) for the first bad zone found (in
        column-major (k, j) order, if err[0] is ERR_NONE on entry); err[3], err[4] receive
        (k, j) of the zone with the smallest stable step. The short form (3) is accepted.

    Returns
    -------
    Smallest Courant-limited step L/(sqrt(c^2+b^2)+b) over the zones (before the Courant
    factor), s; +inf when there are no active zones. A zone whose area turned non-positive
    (or non-finite) is left as it was and does not count in the step.
    """
    return zone_update_range(nodes, zones, mats, h, dt, cq, cl, kappa, err, 0,
                             zones.shape[1], 0, zones.shape[2])


@njit(cache=True, error_model="numpy")
def zone_update_range(nodes, zones, mats, h, dt, cq, cl, kappa, err, k0, k1, j0, j1):
    """:func:`zone_update_kernel` of the zones [k0, k1) x [j0, j1) only (the Wilkins pieces
    of a part with linear zones, grid.linear): the same arrays, chunks of the rows j0 ..
    j1-1 as the kernel makes them of a view of those rows, so bitwise the kernel on that
    view; (k, j) in err are of the whole arrays. (On the arrays themselves rather than on
    views: views of the pieces have another numba layout and were a second compilation.)"""
    ny = j1 - j0
    buf = np.empty(ZONE_SLOTS * SLOT)
    any_plastic = False                   # eps_p is read only if some material can yield
    for mi in range(mats.shape[0]):
        any_plastic = any_plastic or _can_yield(mats[mi, M_Y0])
    n_chunks = (ny + CHUNK - 1) // CHUNK  # chunks of (nearly) equal size
    dt_min = np.inf
    for k in range(k0, k1):
        for c in range(n_chunks):
            lo = c * ny // n_chunks
            dt_min = _zone_chunk(nodes, zones, mats, h, dt, cq, cl, kappa, err, buf, k,
                                 j0 + lo, (c + 1) * ny // n_chunks - lo, any_plastic, dt_min)
    return dt_min


@njit(cache=True)
def zone_forces_kernel(nodes, zones, mats, h):
    """Corner forces from the present stress and geometry (used at start-up).

    Same arrays as :func:`zone_update_kernel`; no hourglass term (velocities are at rest).
    """
    nzl, ny = zones.shape[1], zones.shape[2]
    for k in range(nzl):
        for j in range(ny):
            if zones[Z_MAT, k, j] < 0.0:
                continue
            dx1 = nodes[N_DX, k, j]
            dy1 = nodes[N_DY, k, j]
            x2 = h + (nodes[N_DX, k + 1, j] - dx1)
            y2 = nodes[N_DY, k + 1, j] - dy1
            x3 = h + (nodes[N_DX, k + 1, j + 1] - dx1)
            y3 = h + (nodes[N_DY, k + 1, j + 1] - dy1)
            x4 = nodes[N_DX, k, j + 1] - dx1
            y4 = h + (nodes[N_DY, k, j + 1] - dy1)
            pq = zones[Z_P, k, j] + zones[Z_Q, k, j]
            _corner_forces(zones, k, j, x2, y2, x3, y3, x4, y4,
                           zones[Z_SXX, k, j] - pq, zones[Z_SYY, k, j] - pq,
                           zones[Z_SXY, k, j], zones[Z_AREA, k, j],
                           0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True)
def zone_energy_kernel(zones, k_lo, k_hi):
    """Sum of internal energy over local zone columns k_lo <= k < k_hi, J/m."""
    ny = zones.shape[2]
    e = 0.0
    for k in range(k_lo, k_hi):
        for j in range(ny):
            if zones[Z_MAT, k, j] >= 0.0:
                e += zones[Z_EINT, k, j]
    return e


@njit(cache=True)
def stable_dt_kernel(zones, mats, h):
    """Courant-limited step of the reference (undeformed) zones, s; used before step 0."""
    nzl, ny = zones.shape[1], zones.shape[2]
    dt_min = np.inf
    for k in range(nzl):
        for j in range(ny):
            mf = zones[Z_MAT, k, j]
            if mf < 0.0:
                continue
            c = mats[int(mf), M_CP]
            lz = zones[Z_AREA, k, j] / h
            if lz / c < dt_min:
                dt_min = lz / c
    return dt_min


@njit(cache=True)
def load_interface_nodes_kernel(li, row, fext, fcpl, fcpl_ext, nodes, zero_fext, v_old):
    """Before the node update: fext[node] (+)= fcpl + fcpl_ext on the interface nodes
    (``zero_fext``: there is no other external force there); v_old (n, 2) gets their
    velocities at t^{n-1/2}."""
    for e in range(li.shape[0]):
        c = li[e]
        r = row[e]
        for d in range(2):
            if zero_fext:
                fext[d, c, r] = 0.0
            fext[d, c, r] += fcpl[d, c, r] + fcpl_ext[d, c, r]
            v_old[e, d] = nodes[N_VX + d, c, r]


@njit(cache=True)
def unload_interface_nodes_kernel(li, row, fext, fcpl, fcpl_ext, nodes, v_old, dt_v):
    """After the node update: remove the coupling force from fext again and return the
    work of its internal part over the step, dt_v sum F_cpl . (V_old + V_new)/2, J/m."""
    work = 0.0
    for e in range(li.shape[0]):
        c = li[e]
        r = row[e]
        for d in range(2):
            work += fcpl[d, c, r] * 0.5 * (v_old[e, d] + nodes[N_VX + d, c, r])
            fext[d, c, r] -= fcpl[d, c, r] + fcpl_ext[d, c, r]
    return dt_v * work


# --------------------------------------------------------------------------------------------
# sensor samples of one part (engine.stages calls it; the halo is grid/halo.py)
@njit(cache=True)
def sample_part_kernel(nodes, zones, li, row, lk, zrow, out):
    """One sensor of one part: out (4,) <- v_x, v_y of local node (li, row) and stress
    intensity and pressure (Pa, without artificial viscosity) of local zone (lk, zrow); a
    negative index leaves its entries alone (another rank owns it)."""
    if li >= 0:
        out[0] = nodes[N_VX, li, row]
        out[1] = nodes[N_VY, li, row]
    if lk >= 0:
        p = zones[Z_P, lk, zrow]
        sxx = zones[Z_SXX, lk, zrow] - p
        syy = zones[Z_SYY, lk, zrow] - p
        szz = zones[Z_SZZ, lk, zrow] - p
        sxy = zones[Z_SXY, lk, zrow]
        out[2] = math.sqrt(0.5 * ((sxx - syy) ** 2 + (syy - szz) ** 2 + (szz - sxx) ** 2)
                           + 3.0 * sxy ** 2)
        out[3] = p
