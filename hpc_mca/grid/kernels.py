"""Numba kernels of the Wilkins (HEMP-type) Lagrangian grid, plane strain.

Pure functions over the local arrays described in :mod:`hpc_mca.grid.layout`; they know
nothing of MPI, files or job descriptions. ``../shared/PHYSICS.md`` §2 has the equations.

One time step is two kernels:

* :func:`node_update_kernel` — nodal force at t^n gathered from the corner forces of the
  (up to) four surrounding zones in a fixed order, velocity to t^{n+1/2}, displacement to
  t^{n+1}, prescribed-velocity boundary values;
* :func:`zone_update_kernel` — strain rates on the mid-step geometry, area and volumetric
  rate, hypoelastic deviator with Jaumann rotation, incremental elastic pressure, von Mises
  radial return with linear hardening, artificial viscosity, internal energy, and the corner
  forces (stress + Flanagan–Belytschko hourglass viscosity) that the next step gathers.

Gathering (not scattering) the force of each node makes its sum order independent of the
decomposition, so a run is bitwise identical on any number of ranks. No ``fastmath``: that
would allow reassociation that differs between vectorised and remainder loops.
"""
import math

import numpy as np
from numba import njit

from hpc_mca.grid.layout import (
    ERR_INVERTED, ERR_NONE, ERR_NONFINITE, M_CP, M_G, M_H, M_K, M_Y0, N_DX, N_DY, N_MASS,
    N_VX, N_VY, Z_AREA, Z_EINT, Z_EPSP, Z_F0, Z_MASS, Z_MAT, Z_P, Z_Q, Z_SXX, Z_SXY, Z_SYY,
    Z_SZZ,
)


@njit(cache=True)
def node_mass_kernel(nodes, zones):
    """Lumped node masses: a quarter of the mass of each active zone around the node.

    nodes: (nnl, ny+1, NODE_NF), zones: (nnl-1, ny, ZONE_NF); writes nodes[..., N_MASS].
    Ghost node columns get incomplete masses, which is harmless (only owned nodes move).
    """
    nnl, ny1 = nodes.shape[0], nodes.shape[1]
    nzl, ny = zones.shape[0], zones.shape[1]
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
                    if zones[k, l, Z_MAT] >= 0.0:
                        m += 0.25 * zones[k, l, Z_MASS]
            nodes[i, j, N_MASS] = m


@njit(cache=True)
def node_update_kernel(nodes, zones, fext, bc_flag, bc_val, i_lo, i_hi, dt_v, dt_x):
    """Advance the owned nodes (local columns i_lo <= i < i_hi) by one leapfrog step.

    Parameters
    ----------
    nodes : (nnl, ny+1, NODE_NF) float64, updated in place.
    zones : (nnl-1, ny, ZONE_NF) float64, corner forces at t^n are read.
    fext : (nnl, ny+1, 2) external force at t^n (boundary tractions), N/m.
    bc_flag : (nnl, ny+1, 2) int8, 1 where the velocity component is prescribed.
    bc_val : (nnl, ny+1, 2) prescribed velocity at t^{n+1/2}, m/s.
    dt_v : step for the velocity update (mean of the two half steps), s.
    dt_x : step for the displacement update, s.

    Returns
    -------
    (kinetic energy at t^n as 1/2 m v^{n-1/2}.v^{n+1/2}, J/m: with the mid-step stress
     work this is the energy leapfrog conserves exactly for a linear system;
     work of external forces and of boundary reactions over the step, J/m)
    """
    ny1 = nodes.shape[1]
    nzl, ny = zones.shape[0], zones.shape[1]
    ke = 0.0
    work = 0.0
    for i in range(i_lo, i_hi):
        for j in range(ny1):
            m = nodes[i, j, N_MASS]
            if m <= 0.0:
                continue
            fx = 0.0
            fy = 0.0
            # fixed gather order: zone below-left, below-right, above-left, above-right;
            # the node is corner 3, 4, 2, 1 of those zones (corners counted from 1).
            if j - 1 >= 0:
                if i - 1 >= 0 and zones[i - 1, j - 1, Z_MAT] >= 0.0:
                    fx += zones[i - 1, j - 1, Z_F0 + 4]
                    fy += zones[i - 1, j - 1, Z_F0 + 5]
                if i < nzl and zones[i, j - 1, Z_MAT] >= 0.0:
                    fx += zones[i, j - 1, Z_F0 + 6]
                    fy += zones[i, j - 1, Z_F0 + 7]
            if j < ny:
                if i - 1 >= 0 and zones[i - 1, j, Z_MAT] >= 0.0:
                    fx += zones[i - 1, j, Z_F0 + 2]
                    fy += zones[i - 1, j, Z_F0 + 3]
                if i < nzl and zones[i, j, Z_MAT] >= 0.0:
                    fx += zones[i, j, Z_F0 + 0]
                    fy += zones[i, j, Z_F0 + 1]
            ex = fext[i, j, 0]
            ey = fext[i, j, 1]
            vxo = nodes[i, j, N_VX]
            vyo = nodes[i, j, N_VY]
            vx = vxo + dt_v * (fx + ex) / m
            vy = vyo + dt_v * (fy + ey) / m
            if bc_flag[i, j, 0] != 0:
                vs = bc_val[i, j, 0]
                work += m * (vs - vx) * 0.5 * (vxo + vs)
                vx = vs
            if bc_flag[i, j, 1] != 0:
                vs = bc_val[i, j, 1]
                work += m * (vs - vy) * 0.5 * (vyo + vs)
                vy = vs
            work += dt_v * (ex * 0.5 * (vxo + vx) + ey * 0.5 * (vyo + vy))
            ke += 0.5 * m * (vxo * vx + vyo * vy)
            nodes[i, j, N_VX] = vx
            nodes[i, j, N_VY] = vy
            nodes[i, j, N_DX] += dt_x * vx
            nodes[i, j, N_DY] += dt_x * vy
    return ke, work


@njit(cache=True)
def _corner_forces(zones, k, j, x2, y2, x3, y3, x4, y4, sxx, syy, sxy, area,
                   vx1, vy1, vx2, vy2, vx3, vy3, vx4, vy4, hg_coef):
    """Corner forces of zone (k, j) from its total stress and hourglass viscosity.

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
    zones[k, j, Z_F0 + 0] = f1x
    zones[k, j, Z_F0 + 1] = f1y
    zones[k, j, Z_F0 + 2] = f2x
    zones[k, j, Z_F0 + 3] = f2y
    zones[k, j, Z_F0 + 4] = f3x
    zones[k, j, Z_F0 + 5] = f3y
    zones[k, j, Z_F0 + 6] = f4x
    zones[k, j, Z_F0 + 7] = f4y
    return dissip


@njit(cache=True)
def zone_update_kernel(nodes, zones, mats, h, dt, cq, cl, kappa, err):
    """Update every active local zone from t^n to t^{n+1}; return the stable step.

    Parameters
    ----------
    nodes : (nnl, ny+1, NODE_NF), displacements at t^{n+1} and velocities at t^{n+1/2}.
    zones : (nnl-1, ny, ZONE_NF), updated in place (stress, area, energy, corner forces).
    mats : (n_materials, MAT_NC) material table (rho, G, K, Y0, H, c_p).
    h : reference zone size, m.   dt : step t^n -> t^{n+1}, s.
    cq, cl : quadratic and linear artificial-viscosity coefficients (C_Q, C_L).
    kappa : hourglass viscosity coefficient.
    err : int64 array of length 5, set to (code, k, j) for the first bad zone found;
        err[3], err[4] receive (k, j) of the zone with the smallest stable step.

    Returns
    -------
    Smallest Courant-limited step L/(sqrt(c^2+b^2)+b) over the zones (before the Courant
    factor), s; +inf when there are no active zones.
    """
    nzl, ny = zones.shape[0], zones.shape[1]
    dt_min = np.inf
    half_dt = 0.5 * dt
    for k in range(nzl):
        for j in range(ny):
            mf = zones[k, j, Z_MAT]
            if mf < 0.0:
                continue
            mi = int(mf)
            g = mats[mi, M_G]
            bulk = mats[mi, M_K]
            c = mats[mi, M_CP]
            # node displacements and velocities, corners 1..4 counter-clockwise
            dx1 = nodes[k, j, N_DX]
            dy1 = nodes[k, j, N_DY]
            vx1 = nodes[k, j, N_VX]
            vy1 = nodes[k, j, N_VY]
            vx2 = nodes[k + 1, j, N_VX]
            vy2 = nodes[k + 1, j, N_VY]
            vx3 = nodes[k + 1, j + 1, N_VX]
            vy3 = nodes[k + 1, j + 1, N_VY]
            vx4 = nodes[k, j + 1, N_VX]
            vy4 = nodes[k, j + 1, N_VY]
            # positions at t^{n+1} relative to node 1 (reference offsets + displacement
            # differences), so the result is independent of the periodic image
            x2 = h + (nodes[k + 1, j, N_DX] - dx1)
            y2 = nodes[k + 1, j, N_DY] - dy1
            x3 = h + (nodes[k + 1, j + 1, N_DX] - dx1)
            y3 = h + (nodes[k + 1, j + 1, N_DY] - dy1)
            x4 = nodes[k, j + 1, N_DX] - dx1
            y4 = h + (nodes[k, j + 1, N_DY] - dy1)
            # mid-step positions x^{n+1/2} = x^{n+1} - dt/2 v^{n+1/2} (relative to node 1)
            hx2 = x2 - half_dt * (vx2 - vx1)
            hy2 = y2 - half_dt * (vy2 - vy1)
            hx3 = x3 - half_dt * (vx3 - vx1)
            hy3 = y3 - half_dt * (vy3 - vy1)
            hx4 = x4 - half_dt * (vx4 - vx1)
            hy4 = y4 - half_dt * (vy4 - vy1)
            a_new = 0.5 * (x3 * (y4 - y2) - (x4 - x2) * y3)
            a_half = 0.5 * (hx3 * (hy4 - hy2) - (hx4 - hx2) * hy3)
            a_old = zones[k, j, Z_AREA]
            if not (a_new > 0.0 and a_half > 0.0):
                if err[0] == ERR_NONE:
                    err[0] = ERR_INVERTED if a_new == a_new else ERR_NONFINITE
                    err[1] = k
                    err[2] = j
                continue
            inv2a = 0.5 / a_half
            # Wilkins' contour-integral strain rates on the mid-step geometry
            dudx = ((vx2 - vx4) * hy3 - (vx3 - vx1) * (hy2 - hy4)) * inv2a
            dudy = -((vx2 - vx4) * hx3 - (vx3 - vx1) * (hx2 - hx4)) * inv2a
            dvdx = ((vy2 - vy4) * hy3 - (vy3 - vy1) * (hy2 - hy4)) * inv2a
            dvdy = -((vy2 - vy4) * hx3 - (vy3 - vy1) * (hx2 - hx4)) * inv2a
            vrate = (a_new - a_old) / (dt * a_half)          # (dV/dt)/V
            exy = 0.5 * (dudy + dvdx)
            w = 0.5 * (dvdx - dudy)
            third = vrate / 3.0
            # old total stress (for the mid-step work)
            sxx = zones[k, j, Z_SXX]
            syy = zones[k, j, Z_SYY]
            sxy = zones[k, j, Z_SXY]
            szz = zones[k, j, Z_SZZ]
            p = zones[k, j, Z_P]
            q = zones[k, j, Z_Q]
            oxx = sxx - (p + q)
            oyy = syy - (p + q)
            oxy = sxy
            # hypoelastic deviator with the Jaumann rotation correction
            nxx = sxx + 2.0 * g * (dudx - third) * dt - 2.0 * w * sxy * dt
            nyy = syy + 2.0 * g * (dvdy - third) * dt + 2.0 * w * sxy * dt
            nxy = sxy + 2.0 * g * exy * dt + w * (sxx - syy) * dt
            nzz = szz - 2.0 * g * third * dt
            p_new = p - bulk * (a_new - a_old) / a_half
            # von Mises radial return with linear hardening
            j2 = 0.5 * (nxx * nxx + nyy * nyy + nzz * nzz) + nxy * nxy
            seq = math.sqrt(3.0 * j2)
            eps_p = zones[k, j, Z_EPSP]
            y0 = mats[mi, M_Y0]
            hard = mats[mi, M_H]
            yld = y0 + hard * eps_p
            if seq > yld:
                deps = (seq - yld) / (3.0 * g + hard)
                scale = (yld + hard * deps) / seq
                nxx *= scale
                nyy *= scale
                nxy *= scale
                nzz *= scale
                zones[k, j, Z_EPSP] = eps_p + deps
            # artificial viscosity (compression only)
            q_new = 0.0
            rho = zones[k, j, Z_MASS] / a_new
            if vrate < 0.0 and (cq > 0.0 or cl > 0.0):
                q_new = rho * (cq * cq * a_new * vrate * vrate
                               + cl * c * math.sqrt(a_new) * (-vrate))
            txx = nxx - (p_new + q_new)
            tyy = nyy - (p_new + q_new)
            # internal energy: mid-step stress times strain rate (plane strain: no zz work)
            power = (0.5 * (oxx + txx) * dudx + 0.5 * (oyy + tyy) * dvdy
                     + (oxy + nxy) * exy)
            e_int = zones[k, j, Z_EINT] + power * a_half * dt
            zones[k, j, Z_SXX] = nxx
            zones[k, j, Z_SYY] = nyy
            zones[k, j, Z_SXY] = nxy
            zones[k, j, Z_SZZ] = nzz
            zones[k, j, Z_P] = p_new
            zones[k, j, Z_Q] = q_new
            zones[k, j, Z_AREA] = a_new
            hg_coef = 0.0
            if kappa > 0.0:
                hg_coef = 0.25 * kappa * rho * c * math.sqrt(a_new)
            dissip = _corner_forces(zones, k, j, x2, y2, x3, y3, x4, y4, txx, tyy, nxy,
                                    a_new, vx1, vy1, vx2, vy2, vx3, vy3, vx4, vy4, hg_coef)
            zones[k, j, Z_EINT] = e_int + dissip * dt
            if not (e_int == e_int and txx == txx and tyy == tyy and nxy == nxy):
                if err[0] == ERR_NONE:
                    err[0] = ERR_NONFINITE
                    err[1] = k
                    err[2] = j
            # Courant-limited step: L = A / longest side
            s1 = x2 * x2 + y2 * y2
            s2 = (x3 - x2) * (x3 - x2) + (y3 - y2) * (y3 - y2)
            s3 = (x4 - x3) * (x4 - x3) + (y4 - y3) * (y4 - y3)
            s4 = x4 * x4 + y4 * y4
            smax = max(max(s1, s2), max(s3, s4))
            lz = a_new / math.sqrt(smax)
            b = 0.0
            if vrate < 0.0:
                b = cl * c + 2.0 * cq * cq * lz * (-vrate)
            dtz = lz / (math.sqrt(c * c + b * b) + b)
            if dtz < dt_min:
                dt_min = dtz
                if err.shape[0] >= 5:          # callers may pass the short (3) form
                    err[3] = k
                    err[4] = j
    return dt_min


@njit(cache=True)
def zone_forces_kernel(nodes, zones, mats, h):
    """Corner forces from the present stress and geometry (used at start-up).

    Same arrays as :func:`zone_update_kernel`; no hourglass term (velocities are at rest).
    """
    nzl, ny = zones.shape[0], zones.shape[1]
    for k in range(nzl):
        for j in range(ny):
            if zones[k, j, Z_MAT] < 0.0:
                continue
            dx1 = nodes[k, j, N_DX]
            dy1 = nodes[k, j, N_DY]
            x2 = h + (nodes[k + 1, j, N_DX] - dx1)
            y2 = nodes[k + 1, j, N_DY] - dy1
            x3 = h + (nodes[k + 1, j + 1, N_DX] - dx1)
            y3 = h + (nodes[k + 1, j + 1, N_DY] - dy1)
            x4 = nodes[k, j + 1, N_DX] - dx1
            y4 = h + (nodes[k, j + 1, N_DY] - dy1)
            pq = zones[k, j, Z_P] + zones[k, j, Z_Q]
            _corner_forces(zones, k, j, x2, y2, x3, y3, x4, y4,
                           zones[k, j, Z_SXX] - pq, zones[k, j, Z_SYY] - pq,
                           zones[k, j, Z_SXY], zones[k, j, Z_AREA],
                           0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


@njit(cache=True)
def zone_energy_kernel(zones, k_lo, k_hi):
    """Sum of internal energy over local zone columns k_lo <= k < k_hi, J/m."""
    ny = zones.shape[1]
    e = 0.0
    for k in range(k_lo, k_hi):
        for j in range(ny):
            if zones[k, j, Z_MAT] >= 0.0:
                e += zones[k, j, Z_EINT]
    return e


@njit(cache=True)
def stable_dt_kernel(zones, mats, h):
    """Courant-limited step of the reference (undeformed) zones, s; used before step 0."""
    nzl, ny = zones.shape[0], zones.shape[1]
    dt_min = np.inf
    for k in range(nzl):
        for j in range(ny):
            mf = zones[k, j, Z_MAT]
            if mf < 0.0:
                continue
            c = mats[int(mf), M_CP]
            lz = zones[k, j, Z_AREA] / h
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
                fext[c, r, d] = 0.0
            fext[c, r, d] += fcpl[c, r, d] + fcpl_ext[c, r, d]
            v_old[e, d] = nodes[c, r, N_VX + d]


@njit(cache=True)
def unload_interface_nodes_kernel(li, row, fext, fcpl, fcpl_ext, nodes, v_old, dt_v):
    """After the node update: remove the coupling force from fext again and return the
    work of its internal part over the step, dt_v sum F_cpl . (V_old + V_new)/2, J/m."""
    work = 0.0
    for e in range(li.shape[0]):
        c = li[e]
        r = row[e]
        for d in range(2):
            work += fcpl[c, r, d] * 0.5 * (v_old[e, d] + nodes[c, r, N_VX + d])
            fext[c, r, d] -= fcpl[c, r, d] + fcpl_ext[c, r, d]
    return dt_v * work
