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
    zones[Z_F0 + 0, k, j] = f1x
    zones[Z_F0 + 1, k, j] = f1y
    zones[Z_F0 + 2, k, j] = f2x
    zones[Z_F0 + 3, k, j] = f2y
    zones[Z_F0 + 4, k, j] = f3x
    zones[Z_F0 + 5, k, j] = f3y
    zones[Z_F0 + 6, k, j] = f4x
    zones[Z_F0 + 7, k, j] = f4y
    return dissip


@njit(cache=True)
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
    err : int64 array of length 5, set to (code, k, j) for the first bad zone found;
        err[3], err[4] receive (k, j) of the zone with the smallest stable step.

    Returns
    -------
    Smallest Courant-limited step L/(sqrt(c^2+b^2)+b) over the zones (before the Courant
    factor), s; +inf when there are no active zones.
    """
    nzl, ny = zones.shape[1], zones.shape[2]
    dt_min = np.inf
    half_dt = 0.5 * dt
    for k in range(nzl):
        for j in range(ny):
            mf = zones[Z_MAT, k, j]
            if mf < 0.0:
                continue
            mi = int(mf)
            g = mats[mi, M_G]
            bulk = mats[mi, M_K]
            c = mats[mi, M_CP]
            # node displacements and velocities, corners 1..4 counter-clockwise
            dx1 = nodes[N_DX, k, j]
            dy1 = nodes[N_DY, k, j]
            vx1 = nodes[N_VX, k, j]
            vy1 = nodes[N_VY, k, j]
            vx2 = nodes[N_VX, k + 1, j]
            vy2 = nodes[N_VY, k + 1, j]
            vx3 = nodes[N_VX, k + 1, j + 1]
            vy3 = nodes[N_VY, k + 1, j + 1]
            vx4 = nodes[N_VX, k, j + 1]
            vy4 = nodes[N_VY, k, j + 1]
            # positions at t^{n+1} relative to node 1 (reference offsets + displacement
            # differences), so the result is independent of the periodic image
            x2 = h + (nodes[N_DX, k + 1, j] - dx1)
            y2 = nodes[N_DY, k + 1, j] - dy1
            x3 = h + (nodes[N_DX, k + 1, j + 1] - dx1)
            y3 = h + (nodes[N_DY, k + 1, j + 1] - dy1)
            x4 = nodes[N_DX, k, j + 1] - dx1
            y4 = h + (nodes[N_DY, k, j + 1] - dy1)
            # mid-step positions x^{n+1/2} = x^{n+1} - dt/2 v^{n+1/2} (relative to node 1)
            hx2 = x2 - half_dt * (vx2 - vx1)
            hy2 = y2 - half_dt * (vy2 - vy1)
            hx3 = x3 - half_dt * (vx3 - vx1)
            hy3 = y3 - half_dt * (vy3 - vy1)
            hx4 = x4 - half_dt * (vx4 - vx1)
            hy4 = y4 - half_dt * (vy4 - vy1)
            a_new = 0.5 * (x3 * (y4 - y2) - (x4 - x2) * y3)
            a_half = 0.5 * (hx3 * (hy4 - hy2) - (hx4 - hx2) * hy3)
            a_old = zones[Z_AREA, k, j]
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
            sxx = zones[Z_SXX, k, j]
            syy = zones[Z_SYY, k, j]
            sxy = zones[Z_SXY, k, j]
            szz = zones[Z_SZZ, k, j]
            p = zones[Z_P, k, j]
            q = zones[Z_Q, k, j]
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
            eps_p = zones[Z_EPSP, k, j]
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
                zones[Z_EPSP, k, j] = eps_p + deps
            # artificial viscosity (compression only)
            q_new = 0.0
            rho = zones[Z_MASS, k, j] / a_new
            if vrate < 0.0 and (cq > 0.0 or cl > 0.0):
                q_new = rho * (cq * cq * a_new * vrate * vrate
                               + cl * c * math.sqrt(a_new) * (-vrate))
            txx = nxx - (p_new + q_new)
            tyy = nyy - (p_new + q_new)
            # internal energy: mid-step stress times strain rate (plane strain: no zz work)
            power = (0.5 * (oxx + txx) * dudx + 0.5 * (oyy + tyy) * dvdy
                     + (oxy + nxy) * exy)
            e_int = zones[Z_EINT, k, j] + power * a_half * dt
            zones[Z_SXX, k, j] = nxx
            zones[Z_SYY, k, j] = nyy
            zones[Z_SXY, k, j] = nxy
            zones[Z_SZZ, k, j] = nzz
            zones[Z_P, k, j] = p_new
            zones[Z_Q, k, j] = q_new
            zones[Z_AREA, k, j] = a_new
            hg_coef = 0.0
            if kappa > 0.0:
                hg_coef = 0.25 * kappa * rho * c * math.sqrt(a_new)
            dissip = _corner_forces(zones, k, j, x2, y2, x3, y3, x4, y4, txx, tyy, nxy,
                                    a_new, vx1, vy1, vx2, vy2, vx3, vy3, vx4, vy4, hg_coef)
            zones[Z_EINT, k, j] = e_int + dissip * dt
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
# halo columns and sensor samples of one part (engine.stages calls them)
@njit(cache=True)
def pack_columns_kernel(nodes, cols, buf):
    """buf[c] <- the node column cols[c] of nodes (NODE_NF, nl, ny+1), as (NODE_NF*(ny+1),)."""
    nf, ny1 = nodes.shape[0], nodes.shape[2]
    for c in range(cols.shape[0]):
        i = cols[c]
        for f in range(nf):
            for j in range(ny1):
                buf[c, f * ny1 + j] = nodes[f, i, j]


@njit(cache=True)
def unpack_columns_kernel(buf, cols, nodes):
    """The inverse of pack_columns_kernel."""
    nf, ny1 = nodes.shape[0], nodes.shape[2]
    for c in range(cols.shape[0]):
        i = cols[c]
        for f in range(nf):
            for j in range(ny1):
                nodes[f, i, j] = buf[c, f * ny1 + j]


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
