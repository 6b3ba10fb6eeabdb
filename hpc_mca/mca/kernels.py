"""Numba stage kernels of the MCA step (docs/theory.md#movable-cellular-automata).

All kernels are pure functions over arrays (no globals, no allocation inside the loops, no
fastmath). Pair states are written as literals: 1 = LINKED, 0 = CONTACT, -1 = NEAR (see
:mod:`hpc_mca.mca.fields`).

Stage order of one step (t^n -> t^{n+1}); each per-automaton sum over pairs runs over the CSR
adjacency ``row_ptr/col_pair/col_side`` whose rows are sorted by partner gid, so every sum is
accumulated in a fixed order that does not depend on storage order:

(a) ``pair_kinematics_kernel``   per pair: r, n, dh, dl, contact on/off, elastic partition de0
(b) ``mean_stress_kernel``       per automaton: d(sigma_mean) closed form (1.4), W_i
(c) ``pair_update_kernel``       per pair: equal-force split (1.3), pair stresses, q, contact
                                  rules (no tension, Coulomb), work, r_prev
(d) ``automaton_stress_kernel``  per automaton: Love stress (1.5), sigma_zz, von Mises return
                                  mapped to the automaton's own pair halves (1.11)
(e) ``fracture_bonding_kernel``  per pair: fracture of linked pairs (1.12), bonding (1.14)
(f) ``force_kernel``             per automaton: forces and torques (1.8)
(g) ``integrate_kernel``         per automaton: leapfrog (translation of non-coupled only)

Performance conventions (results are bitwise those of the plain formulation):

* Indices loaded from arrays (pair members, CSR entries, material ids) are cast to uint64
  before indexing: numba then emits no negative-index wraparound code (about 4 instructions
  and two stack loads per access, which made the gather loops instruction bound). All such
  indices are valid non-negative indices by construction.
* Each loop iteration loads its inputs first and stores its results last (numba cannot tell
  that arrays do not alias, so a store forces every later load to be repeated), and loop
  invariants (box entries) are hoisted.
* Work that cannot change a result is skipped (stage (e) without any fracture criterion or
  bondable material, the pair stress for criteria that do not use it).
* The floating-point operations, their operands and their order are exactly those of the
  reference formulation (no fastmath, no FMA contraction), so every per-pair value and every
  per-automaton sum is bitwise unchanged.

Box: ``box`` is a float64[12] array: H (row-major 2x2, columns = periodic lattice vectors),
H^-1, and dH/dt (affine box velocity, used for the relative velocity of periodic images).
"""
from __future__ import annotations

import numpy as np

from hpc_mca.jit import njit


# --------------------------------------------------------------------------------------------
# helpers
@njit(cache=True)
def min_image(dx, dy, box, px, py):
    """Minimum-image separation and the integer image shift (k0, k1) removed from it."""
    k0 = 0.0
    k1 = 0.0
    if px != 0 or py != 0:
        s0 = box[4] * dx + box[5] * dy
        s1 = box[6] * dx + box[7] * dy
        if px != 0:
            k0 = np.floor(s0 + 0.5)
        if py != 0:
            k1 = np.floor(s1 + 0.5)
        dx = dx - (box[0] * k0 + box[1] * k1)
        dy = dy - (box[2] * k0 + box[3] * k1)
    return dx, dy, k0, k1


@njit(cache=True)
def von_mises(sxx, syy, szz, sxy):
    """Stress intensity sqrt(1/2[(sxx-syy)^2+(syy-szz)^2+(szz-sxx)^2] + 3 sxy^2)."""
    a = sxx - syy
    b = syy - szz
    c = szz - sxx
    return np.sqrt(0.5 * (a * a + b * b + c * c) + 3.0 * sxy * sxy)


# --------------------------------------------------------------------------------------------
# adjacency (rebuilt only when the pair list changes)
@njit(cache=True)
def build_adjacency_kernel(n_auto, pi, pj, gid, row_ptr, col_pair, col_side, col_gid):
    """Per-automaton CSR adjacency of the pair list, each row sorted by partner gid.

    Outputs (preallocated): row_ptr[n_auto+1], col_pair/col_side/col_gid[2*n_pairs].
    ``col_side`` is 0 when the automaton is the pair's first member (i), 1 when it is j.
    """
    npair = pi.shape[0]
    for a in range(n_auto + 1):
        row_ptr[a] = 0
    for p in range(npair):
        row_ptr[pi[p] + 1] += 1
        row_ptr[pj[p] + 1] += 1
    for a in range(n_auto):
        row_ptr[a + 1] += row_ptr[a]
    # fill, using col_gid temporarily as a per-row cursor start
    fill = np.zeros(n_auto, dtype=np.int64)
    for p in range(npair):
        i = pi[p]
        j = pj[p]
        k = row_ptr[i] + fill[i]
        fill[i] += 1
        col_pair[k] = p
        col_side[k] = 0
        col_gid[k] = gid[j]
        k = row_ptr[j] + fill[j]
        fill[j] += 1
        col_pair[k] = p
        col_side[k] = 1
        col_gid[k] = gid[i]
    # insertion sort of each (short) row by partner gid
    for a in range(n_auto):
        lo = row_ptr[a]
        hi = row_ptr[a + 1]
        for k in range(lo + 1, hi):
            g = col_gid[k]
            pp = col_pair[k]
            ss = col_side[k]
            m = k - 1
            while m >= lo and col_gid[m] > g:
                col_gid[m + 1] = col_gid[m]
                col_pair[m + 1] = col_pair[m]
                col_side[m + 1] = col_side[m]
                m -= 1
            col_gid[m + 1] = g
            col_pair[m + 1] = pp
            col_side[m + 1] = ss


# --------------------------------------------------------------------------------------------
# neighbour search (cell list); orthogonal box only (H diagonal)
@njit(cache=True)
def candidate_pairs_kernel(x, y, gid, rad, skin, box, px, py, cell, out_i, out_j):
    """All pairs with r < rad_i + rad_j + skin (minimum image), found with a cell list.

    Each pair is reported once, as (a, b) local indices with gid[a] < gid[b]. Returns the
    number of pairs found; if it exceeds ``out_i.size`` only the count is exact and the caller
    must retry with larger outputs. Positions need not be wrapped into the box.
    """
    n = x.shape[0]
    if n == 0:
        return 0
    Lx = box[0]
    Ly = box[3]
    # extent per dimension
    if px != 0:
        x_lo = 0.0
        ext_x = Lx
    else:
        x_lo = x[0]
        x_hi = x[0]
        for a in range(n):
            x_lo = min(x_lo, x[a])
            x_hi = max(x_hi, x[a])
        ext_x = x_hi - x_lo
    if py != 0:
        y_lo = 0.0
        ext_y = Ly
    else:
        y_lo = y[0]
        y_hi = y[0]
        for a in range(n):
            y_lo = min(y_lo, y[a])
            y_hi = max(y_hi, y[a])
        ext_y = y_hi - y_lo
    if px != 0:
        ncx = max(1, int(np.floor(ext_x / cell)))
    else:
        ncx = int(np.floor(ext_x / cell)) + 1
    if py != 0:
        ncy = max(1, int(np.floor(ext_y / cell)))
    else:
        ncy = int(np.floor(ext_y / cell)) + 1
    wx = ext_x / ncx if px != 0 else cell
    wy = ext_y / ncy if py != 0 else cell
    ncell = ncx * ncy
    head = np.zeros(ncell + 1, dtype=np.int64)
    cid = np.empty(n, dtype=np.int64)
    for a in range(n):
        if px != 0:
            sx = x[a] - Lx * np.floor(x[a] / Lx)
        else:
            sx = x[a] - x_lo
        if py != 0:
            sy = y[a] - Ly * np.floor(y[a] / Ly)
        else:
            sy = y[a] - y_lo
        cx = min(ncx - 1, max(0, int(np.floor(sx / wx))))
        cy = min(ncy - 1, max(0, int(np.floor(sy / wy))))
        c = cx * ncy + cy
        cid[a] = c
        head[c + 1] += 1
    for c in range(ncell):
        head[c + 1] += head[c]
    order = np.empty(n, dtype=np.int64)
    cur = head[:ncell].copy()
    for a in range(n):
        c = cid[a]
        order[cur[c]] = a
        cur[c] += 1
    # unique neighbour offsets per dimension (periodic with < 3 cells: no double visits)
    offx = np.empty(3, dtype=np.int64)
    offy = np.empty(3, dtype=np.int64)
    if px != 0 and ncx < 3:
        nox = ncx
        for k in range(ncx):
            offx[k] = k
    else:
        nox = 3
        offx[0] = -1
        offx[1] = 0
        offx[2] = 1
    if py != 0 and ncy < 3:
        noy = ncy
        for k in range(ncy):
            offy[k] = k
    else:
        noy = 3
        offy[0] = -1
        offy[1] = 0
        offy[2] = 1
    cap = out_i.shape[0]
    count = 0
    for a in range(n):
        ca = cid[a]
        cxa = ca // ncy
        cya = ca - cxa * ncy
        for ix in range(nox):
            cx = cxa + offx[ix] if not (px != 0 and ncx < 3) else offx[ix]
            if px != 0:
                cx = cx % ncx
            elif cx < 0 or cx >= ncx:
                continue
            for iy in range(noy):
                cy = cya + offy[iy] if not (py != 0 and ncy < 3) else offy[iy]
                if py != 0:
                    cy = cy % ncy
                elif cy < 0 or cy >= ncy:
                    continue
                c = cx * ncy + cy
                for kk in range(head[c], head[c + 1]):
                    b = order[kk]
                    if gid[b] <= gid[a]:
                        continue
                    ddx, ddy, k0, k1 = min_image(x[b] - x[a], y[b] - y[a], box, px, py)
                    cut = rad[a] + rad[b] + skin
                    if ddx * ddx + ddy * ddy < cut * cut:
                        if count < cap:
                            out_i[count] = a
                            out_j[count] = b
                        count += 1
    return count


@njit(cache=True)
def max_disp2_kernel(x, y, xb, yb):
    """Maximum squared displacement since the last neighbour rebuild."""
    m = 0.0
    for a in range(x.shape[0]):
        dx = x[a] - xb[a]
        dy = y[a] - yb[a]
        d2 = dx * dx + dy * dy
        if d2 > m:
            m = d2
    return m


# --------------------------------------------------------------------------------------------
# chunked loops
#
# The pair stages run over chunks of CHUNK pairs in three kinds of loops, so that the
# arithmetic runs in loops LLVM vectorises (4 pairs per AVX2 instruction) while the
# operations of the scalar formulation are kept exactly:
#   1. a gather loop (scalar): the values reached through an index (automaton fields, material
#      table) are copied into the chunk buffer ``buf`` (one float64 array; slot s of pair k at
#      s * _SLOT + k: one allocation, so LLVM sees constant distances between the slots);
#   2. compute loops over the chunk (vectorised): contiguous pair arrays and buffer slots in,
#      buffer slots out; every branch of the scalar code is a select between the values both
#      branches compute, which is the same arithmetic (IEEE operations are exact per lane);
#   3. store loops (vectorised) and, only where a compute loop counted one, a scalar loop
#      over the chunk for the rare events (contacts opening or closing, overlaps).
# Each loop touches few arrays: LLVM gives up vectorising when too many runtime alias checks
# would be needed. Indices are uint64 (numba then emits no negative-index wraparound, which
# also stops the vectoriser). Slots are CHUNK + 8 apart so that they fall in different L1
# cache sets.
#
# Stage groups pipeline a pair stage with the per-automaton stage that follows it: after
# each block of PIPE pairs, the automata whose rows only reference pairs already done are
# processed while their pairs are still in the cache (the row functions take a ``limit``:
# they stop at the first automaton whose row holds a pair index >= limit and return it).
CHUNK = 256
_SLOT = CHUNK + 8
# pairs per pipeline step of the stage groups: a call of a numba function costs a
# reference-count update per array argument, so the groups alternate in blocks of chunks
PIPE = 16 * CHUNK


# --------------------------------------------------------------------------------------------
# (a) pair kinematics
# buffer slots: gathered ...
_A_DX, _A_DY, _A_DVX, _A_DVY, _A_WI, _A_WJ, _A_GI, _A_GJ, _A_OV = 0, 1, 2, 3, 4, 5, 6, 7, 8
# ... and computed
_A_R, _A_EX, _A_EY, _A_H, _A_LIM, _A_K0, _A_K1, _A_DH, _A_DL, _A_E0, _A_E1 = (
    9, 10, 11, 12, 13, 14, 15, 16, 17, 18, 19)
_A_SLOTS = 20


@njit(cache=True, error_model="numpy")
def _kinematics_range(lo, hi, bad, KA, px, py, dt, buf):
    """Stage (a) on pairs lo..hi-1, chunk by chunk in the loops described above. ``KA``: the
    arrays of pair_kinematics_kernel in its argument order, the box last. Returns the
    updated overlapping pair ``bad``."""
    (pi, pj, gid, state, q_ij, q_ji, q0_ij, q0_ji, r_prev, sig_ij, sig_ji, tau_ij, tau_ji,
     work, eps_ij, eps_ji, gam_ij, gam_ji, strength, x, y, vx, vy, omega, mat, mat_G,
     mat_overlap, nx, ny, dh, dl, de0_ij, de0_ji, box) = KA
    H0 = box[0]
    H1 = box[1]
    H2 = box[2]
    H3 = box[3]
    I0 = box[4]
    I1 = box[5]
    I2 = box[6]
    I3 = box[7]
    D0 = box[8]
    D1 = box[9]
    D2 = box[10]
    D3 = box[11]
    ux = px != 0
    uy = py != 0
    per = ux or uy
    one = mat_G.shape[0] == 1         # one material: no material lookups
    g0 = mat_G[0]
    ov0 = mat_overlap[0] + mat_overlap[0]
    for c0 in range(lo, hi, CHUNK):
        m = min(CHUNK, hi - c0)
        uc = np.uint64(c0)
        um = np.uint64(m)
        # gather: member differences, spins, material values
        for k in range(um):
            p = uc + k
            i = np.uint64(pi[p])
            j = np.uint64(pj[p])
            buf[_A_DX * _SLOT + k] = x[j] - x[i]
            buf[_A_DY * _SLOT + k] = y[j] - y[i]
            buf[_A_DVX * _SLOT + k] = vx[j] - vx[i]
            buf[_A_DVY * _SLOT + k] = vy[j] - vy[i]
            buf[_A_WI * _SLOT + k] = omega[i]
            buf[_A_WJ * _SLOT + k] = omega[j]
            if one:
                buf[_A_GI * _SLOT + k] = g0
                buf[_A_GJ * _SLOT + k] = g0
                buf[_A_OV * _SLOT + k] = ov0
            else:
                mi = np.uint64(mat[i])
                mj = np.uint64(mat[j])
                buf[_A_GI * _SLOT + k] = mat_G[mi]
                buf[_A_GJ * _SLOT + k] = mat_G[mj]
                buf[_A_OV * _SLOT + k] = mat_overlap[mi] + mat_overlap[mj]
        # vectorised: minimum image, r, n, h, the overlap limit, dh, dl, de0 as if no contact
        # opens or closes (dh, dl, de0 = 0 for pairs that carry nothing); count the events
        nev = 0
        for k in range(um):
            p = uc + k
            dx = buf[_A_DX * _SLOT + k]
            dy = buf[_A_DY * _SLOT + k]
            # minimum image, the arithmetic of min_image()
            f0 = np.floor((I0 * dx + I1 * dy) + 0.5)
            f1 = np.floor((I2 * dx + I3 * dy) + 0.5)
            k0 = f0 if ux else 0.0
            k1 = f1 if uy else 0.0
            mx = dx - (H0 * k0 + H1 * k1)
            my = dy - (H2 * k0 + H3 * k1)
            dx = mx if per else dx
            dy = my if per else dy
            r = np.sqrt(dx * dx + dy * dy)
            pos = r > 0.0
            ex = dx / r if pos else 1.0
            ey = dy / r if pos else 0.0
            r0 = q0_ij[p] + q0_ji[p]
            h = r - r0
            lim = 0.5 * buf[_A_OV * _SLOT + k] * r0
            st = state[p]
            carries = (st == 1) | ((st == 0) & (h < 0.0))
            event = (r < lim) | ((st == -1) & (h < 0.0)) | ((st == 0) & (h >= 0.0))
            nev += np.int64(event)
            qi = q_ij[p]
            qj = q_ji[p]
            gi = buf[_A_GI * _SLOT + k]
            gj = buf[_A_GJ * _SLOT + k]
            dhp = r - r_prev[p]
            dvx = buf[_A_DVX * _SLOT + k] - (D0 * k0 + D1 * k1)
            dvy = buf[_A_DVY * _SLOT + k] - (D2 * k0 + D3 * k1)
            # t = e_z x n = (-n_y, n_x)
            dlp = ((dvx * (-ey) + dvy * ex)
                   - (buf[_A_WI * _SLOT + k] * qi + buf[_A_WJ * _SLOT + k] * qj)) * dt
            e0 = 2.0 * gj * dhp / (2.0 * gi * qj + 2.0 * gj * qi)
            e1 = (dhp - qi * e0) / qj
            buf[_A_R * _SLOT + k] = r
            buf[_A_EX * _SLOT + k] = ex
            buf[_A_EY * _SLOT + k] = ey
            buf[_A_H * _SLOT + k] = h
            buf[_A_LIM * _SLOT + k] = lim
            buf[_A_K0 * _SLOT + k] = k0
            buf[_A_K1 * _SLOT + k] = k1
            buf[_A_DH * _SLOT + k] = dhp if carries else 0.0
            buf[_A_DL * _SLOT + k] = dlp if carries else 0.0
            buf[_A_E0 * _SLOT + k] = e0 if carries else 0.0
            buf[_A_E1 * _SLOT + k] = e1 if carries else 0.0
        # stores (r_prev <- r^n)
        for k in range(um):
            nx[uc + k] = buf[_A_EX * _SLOT + k]
            ny[uc + k] = buf[_A_EY * _SLOT + k]
        for k in range(um):
            r_prev[uc + k] = buf[_A_R * _SLOT + k]
            dh[uc + k] = buf[_A_DH * _SLOT + k]
        for k in range(um):
            dl[uc + k] = buf[_A_DL * _SLOT + k]
            de0_ij[uc + k] = buf[_A_E0 * _SLOT + k]
        for k in range(um):
            de0_ji[uc + k] = buf[_A_E1 * _SLOT + k]
        if nev == 0:
            continue
        # scalar: overlaps, contacts opening and closing
        for k in range(m):
            p = c0 + k
            st = state[p]
            r = buf[_A_R * _SLOT + k]
            h = buf[_A_H * _SLOT + k]
            if r < buf[_A_LIM * _SLOT + k]:
                if bad < 0:
                    bad = p
                else:
                    gb = gid[pi[bad]]
                    gp = gid[pi[p]]
                    if gp < gb or (gp == gb and gid[pj[p]] < gid[pj[bad]]):
                        bad = p
            if st == -1 and h < 0.0:
                # NEAR -> CONTACT: the new contact starts without history, q = q0, and the
                # increment is taken from q0_ij + q0_ji, so the first one is the overlap
                q0i = q0_ij[p]
                q0j = q0_ji[p]
                r0 = q0i + q0j
                state[p] = 0
                sig_ij[p] = 0.0
                sig_ji[p] = 0.0
                tau_ij[p] = 0.0
                tau_ji[p] = 0.0
                work[p] = 0.0
                eps_ij[p] = 0.0
                eps_ji[p] = 0.0
                gam_ij[p] = 0.0
                gam_ji[p] = 0.0
                strength[p] = 1.0
                q_ij[p] = q0i
                q_ji[p] = q0j
                ex = buf[_A_EX * _SLOT + k]
                ey = buf[_A_EY * _SLOT + k]
                k0 = buf[_A_K0 * _SLOT + k]
                k1 = buf[_A_K1 * _SLOT + k]
                gi = buf[_A_GI * _SLOT + k]
                gj = buf[_A_GJ * _SLOT + k]
                dhp = r - r0
                dvx = buf[_A_DVX * _SLOT + k] - (D0 * k0 + D1 * k1)
                dvy = buf[_A_DVY * _SLOT + k] - (D2 * k0 + D3 * k1)
                dlp = ((dvx * (-ey) + dvy * ex)
                       - (buf[_A_WI * _SLOT + k] * q0i + buf[_A_WJ * _SLOT + k] * q0j)) * dt
                e0 = 2.0 * gj * dhp / (2.0 * gi * q0j + 2.0 * gj * q0i)
                dh[p] = dhp
                dl[p] = dlp
                de0_ij[p] = e0
                de0_ji[p] = (dhp - q0i * e0) / q0j
            elif st == 0 and h >= 0.0:
                # CONTACT -> NEAR (dh, dl, de0 are already 0)
                state[p] = -1
                sig_ij[p] = 0.0
                sig_ji[p] = 0.0
                tau_ij[p] = 0.0
                tau_ji[p] = 0.0
                work[p] = 0.0
    return bad


@njit(cache=True, error_model="numpy")
def pair_kinematics_kernel(pi, pj, gid, state, q_ij, q_ji, q0_ij, q0_ji, r_prev,
                           sig_ij, sig_ji, tau_ij, tau_ji, work, eps_ij, eps_ji, gam_ij,
                           gam_ji, strength, x, y, vx, vy, omega, mat, mat_G, mat_overlap,
                           box, px, py, dt,
                           nx, ny, dh, dl, de0_ij, de0_ji):
    """Stage (a). Reads positions R^n, velocities V^{n-1/2}, omega^{n-1/2} of both members.

    Writes n, dh = r^n - r^{n-1}, dl (1.3 kinematics, rotation included), the elastic
    partition de0 (scheme E step 1), and r_prev <- r^n (the centre distance of this step:
    dh has been taken from the previous one; stage (e) reads it as the current distance).
    Switches NEAR -> CONTACT on touch (h < 0; q set to q0 and the increment taken from
    q0_ij + q0_ji, so the first increment is the overlap) and CONTACT -> NEAR on separation
    (sigma = tau = 0). A new contact starts without history (accumulated pair strains and work
    zeroed, strength 1), so nothing depends on when a NEAR candidate was created by a neighbour
    rebuild. Pairs that carry nothing (NEAR) get dh = dl = de0 = 0. Returns the index of the
    overlapping pair with the smallest (gid_i, gid_j), or -1.
    """
    KA = (pi, pj, gid, state, q_ij, q_ji, q0_ij, q0_ji, r_prev, sig_ij, sig_ji, tau_ij,
          tau_ji, work, eps_ij, eps_ji, gam_ij, gam_ji, strength, x, y, vx, vy, omega, mat,
          mat_G, mat_overlap, nx, ny, dh, dl, de0_ij, de0_ji, box)
    npair = pi.shape[0]
    bad = -1
    buf = np.empty(_A_SLOTS * _SLOT)
    return _kinematics_range(0, npair, bad, KA, px, py, dt, buf)


# --------------------------------------------------------------------------------------------
# (b) mean-stress increment, scheme E closed form (1.4)
@njit(cache=True, error_model="numpy")
def _mean_stress_rows(a0, a1, limit, KB):
    """Stage (b) for automata a0..a1-1, stopping before the first one whose row holds a pair
    index >= ``limit`` (returned; a1 if none). ``KB``: the arrays of mean_stress_kernel."""
    row_ptr, col_pair, col_side, state, w_ij, w_ji, de0_ij, de0_ji, mat, mat_G, mat_D, dsm, \
        wsum = KB
    one = mat_G.shape[0] == 1
    ulim = np.uint64(limit)
    for a in range(np.uint64(a0), np.uint64(a1)):
        s = 0.0
        W = 0.0
        for k in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
            p = np.uint64(col_pair[k])
            if p >= ulim:
                return np.int64(a)
            if state[p] < 0:
                continue
            if col_side[k] == 0:
                w = w_ij[p]
                s += w * de0_ij[p]
            else:
                w = w_ji[p]
                s += w * de0_ji[p]
            W += w
        m = np.uint64(0) if one else np.uint64(mat[a])
        dsm[a] = 2.0 * mat_G[m] * s / (3.0 - mat_D[m] * (1.0 + W))
        wsum[a] = W
    return a1


@njit(cache=True, error_model="numpy")
def mean_stress_kernel(row_ptr, col_pair, col_side, state, w_ij, w_ji, de0_ij, de0_ji,
                       mat, mat_G, mat_D, dsm, wsum):
    """Stage (b). d(sigma_mean)_i = 2 G_i sum_c w_ic de0_ic / (3 - D_i (1 + W_i)).

    Reads de0 of all pairs of i (so pairs with ghost partners must have been through (a)).
    """
    _mean_stress_rows(0, row_ptr.shape[0] - 1, state.shape[0],
                      (row_ptr, col_pair, col_side, state, w_ij, w_ji, de0_ij, de0_ji, mat,
                       mat_G, mat_D, dsm, wsum))


# --------------------------------------------------------------------------------------------
# (c) split and pair update
# buffer slots: gathered ...
_C_GI, _C_GJ, _C_DI, _C_DJ, _C_MU = 0, 1, 2, 3, 4
# ... and computed
_C_DEI, _C_DEJ, _C_DGI, _C_DGJ, _C_SIJ, _C_SJI, _C_TIJ, _C_TJI, _C_SO, _C_TO = (
    5, 6, 7, 8, 9, 10, 11, 12, 13, 14)
_C_SLOTS = 15


@njit(cache=True, error_model="numpy")
def _update_range(lo, hi, KC, buf):
    """Stage (c) on pairs lo..hi-1, chunk by chunk; ``KC``: the arrays of
    pair_update_kernel."""
    (pi, pj, state, q_ij, q_ji, dh, dl, sig_ij, sig_ji, tau_ij, tau_ji, eps_ij, eps_ji,
     gam_ij, gam_ji, work, S, mat, mat_G, mat_D, mat_mu, dsm) = KC
    one = mat_G.shape[0] == 1
    g0 = mat_G[0]
    d0 = mat_D[0]
    mu0 = 0.5 * (mat_mu[0] + mat_mu[0])
    for c0 in range(lo, hi, CHUNK):
        uc = np.uint64(c0)
        um = np.uint64(min(CHUNK, hi - c0))
        # gather: G, D * d(sigma_mean) of both members, the mean friction
        for k in range(um):
            p = uc + k
            i = np.uint64(pi[p])
            j = np.uint64(pj[p])
            if one:
                buf[_C_GI * _SLOT + k] = g0
                buf[_C_GJ * _SLOT + k] = g0
                buf[_C_DI * _SLOT + k] = d0 * dsm[i]
                buf[_C_DJ * _SLOT + k] = d0 * dsm[j]
                buf[_C_MU * _SLOT + k] = mu0
            else:
                mi = np.uint64(mat[i])
                mj = np.uint64(mat[j])
                buf[_C_GI * _SLOT + k] = mat_G[mi]
                buf[_C_GJ * _SLOT + k] = mat_G[mj]
                buf[_C_DI * _SLOT + k] = mat_D[mi] * dsm[i]
                buf[_C_DJ * _SLOT + k] = mat_D[mj] * dsm[j]
                buf[_C_MU * _SLOT + k] = 0.5 * (mat_mu[mi] + mat_mu[mj])
        # vectorised: split (1.3), Hooke increments (1.2), the contact rules as selects
        for k in range(um):
            p = uc + k
            contact = state[p] == 0
            gi = buf[_C_GI * _SLOT + k]
            gj = buf[_C_GJ * _SLOT + k]
            di = buf[_C_DI * _SLOT + k]
            dj = buf[_C_DJ * _SLOT + k]
            qi = q_ij[p]
            qj = q_ji[p]
            dhp = dh[p]
            dlp = dl[p]
            sij0 = sig_ij[p]
            sji0 = sig_ji[p]
            tij0 = tau_ij[p]
            tji0 = tau_ji[p]
            den = 2.0 * gi * qj + 2.0 * gj * qi
            dei = (2.0 * gj * dhp + qj * (sji0 - sij0 + dj - di)) / den
            dej = (dhp - qi * dei) / qj
            dgi = (2.0 * gj * dlp + qj * (tji0 - tij0)) / den
            dgj = (dlp - qi * dgi) / qj
            sij = sij0 + 2.0 * gi * dei + di
            sji = sji0 + 2.0 * gj * dej + dj
            tij = tij0 + 2.0 * gi * dgi
            tji = tji0 + 2.0 * gj * dgj
            # contacts: no tension, Coulomb on both halves
            mu = buf[_C_MU * _SLOT + k]
            cij = 0.0 if sij > 0.0 else sij
            cji = 0.0 if sji > 0.0 else sji
            lim = -mu * cij
            uij = lim if tij > lim else (-lim if tij < -lim else tij)
            lim = -mu * cji
            uji = lim if tji > lim else (-lim if tji < -lim else tji)
            buf[_C_DEI * _SLOT + k] = dei
            buf[_C_DEJ * _SLOT + k] = dej
            buf[_C_DGI * _SLOT + k] = dgi
            buf[_C_DGJ * _SLOT + k] = dgj
            buf[_C_SIJ * _SLOT + k] = cij if contact else sij
            buf[_C_SJI * _SLOT + k] = cji if contact else sji
            buf[_C_TIJ * _SLOT + k] = uij if contact else tij
            buf[_C_TJI * _SLOT + k] = uji if contact else tji
            buf[_C_SO * _SLOT + k] = 0.5 * (sij0 + sji0)
            buf[_C_TO * _SLOT + k] = 0.5 * (tij0 + tji0)
        # stores (NEAR pairs keep their values): q and the normal pair strains ...
        for k in range(um):
            p = uc + k
            act = state[p] >= 0
            dei = buf[_C_DEI * _SLOT + k]
            dej = buf[_C_DEJ * _SLOT + k]
            qi = q_ij[p]
            qj = q_ji[p]
            ei = eps_ij[p]
            ej = eps_ji[p]
            q_ij[p] = qi * (1.0 + dei) if act else qi
            q_ji[p] = qj * (1.0 + dej) if act else qj
            eps_ij[p] = ei + dei if act else ei
            eps_ji[p] = ej + dej if act else ej
        # ... pair stresses, shear strains, the trapezoidal work of the pair force
        for k in range(um):
            p = uc + k
            act = state[p] >= 0
            sij = buf[_C_SIJ * _SLOT + k]
            sji = buf[_C_SJI * _SLOT + k]
            tij = buf[_C_TIJ * _SLOT + k]
            tji = buf[_C_TJI * _SLOT + k]
            si = sig_ij[p]
            sj = sig_ji[p]
            ti = tau_ij[p]
            tj = tau_ji[p]
            gi = gam_ij[p]
            gj = gam_ji[p]
            wk = work[p]
            wn = wk + S[p] * (0.5 * (buf[_C_SO * _SLOT + k] + 0.5 * (sij + sji)) * dh[p]
                              + 0.5 * (buf[_C_TO * _SLOT + k] + 0.5 * (tij + tji)) * dl[p])
            sig_ij[p] = sij if act else si
            sig_ji[p] = sji if act else sj
            tau_ij[p] = tij if act else ti
            tau_ji[p] = tji if act else tj
            gam_ij[p] = gi + buf[_C_DGI * _SLOT + k] if act else gi
            gam_ji[p] = gj + buf[_C_DGJ * _SLOT + k] if act else gj
            work[p] = wn if act else wk


@njit(cache=True, error_model="numpy")
def pair_update_kernel(pi, pj, state, q_ij, q_ji, dh, dl, sig_ij, sig_ji, tau_ij, tau_ji,
                       eps_ij, eps_ji, gam_ij, gam_ji, work, S, mat, mat_G, mat_D, mat_mu,
                       dsm):
    """Stage (c). Equal-force split (1.3) with this step's d(sigma_mean) of both members,
    incremental Hooke law (1.2), q update, contact rules for unlinked contacts (sigma <= 0,
    |tau| <= mu |sigma| on both halves), trapezoidal work of the pair force. NEAR pairs are
    left unchanged (their r_prev was set by stage (a)).
    """
    KC = (pi, pj, state, q_ij, q_ji, dh, dl, sig_ij, sig_ji, tau_ij, tau_ji, eps_ij, eps_ji,
          gam_ij, gam_ji, work, S, mat, mat_G, mat_D, mat_mu, dsm)
    _update_range(0, pi.shape[0], KC, np.empty(_C_SLOTS * _SLOT))


# --------------------------------------------------------------------------------------------
# (d) averaged stress, sigma_zz, plasticity
# Blocks of at most STRESS_CHUNK automata: the Love sums of each automaton (scalar, along its
# row), then the rest of the stage for the whole block in vectorised loops, then the plastic
# return (scalar) of the automata that yield. Buffer slots (automaton k of the block at
# s * _DSLOT + k):
STRESS_CHUNK = 128
_DSLOT = STRESS_CHUNK + 8
(_D_XX, _D_YY, _D_XY, _D_YX, _D_FXX, _D_FYY, _D_FXY, _D_D, _D_Y0, _D_H, _D_DSM, _D_SZZ,
 _D_ACC, _D_EPS, _D_BXY, _D_ZZ, _D_SM, _D_SI, _D_Y) = range(19)
_D_SLOTS = 19


@njit(cache=True, error_model="numpy")
def _stress_range(a0, a1, limit, KD, buf):
    """Stage (d) for automata a0..a1-1, block by block, stopping before the first one whose
    row holds a pair index >= ``limit`` (returned; a1 if none). ``KD``: the arrays of
    automaton_stress_kernel."""
    (row_ptr, col_pair, col_side, state, nx, ny, w_ij, w_ji, sig_ij, sig_ji, tau_ij, tau_ji,
     mat, mat_G, mat_D, mat_Y0, mat_H, dsm, sxx, syy, sxy, szz, smean, sint, smean_acc, eps_p,
     rsm, rM) = KD
    C = _DSLOT
    one = mat_D.shape[0] == 1
    ulim = np.uint64(limit)
    stop = a1
    for b0 in range(a0, a1, STRESS_CHUNK):
        ub = np.uint64(b0)
        na = min(STRESS_CHUNK, a1 - b0)
        # scalar: Love sums along each row (1.5) and the inputs of the rest of the stage
        for k in range(np.uint64(na)):
            a = ub + k
            axx = 0.0
            ayy = 0.0
            axy = 0.0
            ayx = 0.0
            fxx = 0.0
            fyy = 0.0
            fxy = 0.0
            ready = True
            for e in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
                p = np.uint64(col_pair[e])
                if p >= ulim:
                    ready = False
                    break
                if state[p] < 0:
                    continue
                ex = nx[p]
                ey = ny[p]
                # n_ji = -n_ij and t_ji = -t_ij: n n and n t products are side independent
                tx = -ey
                ty = ex
                if col_side[e] == 0:
                    w = w_ij[p]
                    s = sig_ij[p]
                    t = tau_ij[p]
                else:
                    w = w_ji[p]
                    s = sig_ji[p]
                    t = tau_ji[p]
                axx += w * (s * ex * ex + t * ex * tx)
                ayy += w * (s * ey * ey + t * ey * ty)
                axy += w * (s * ex * ey + t * ex * ty)
                ayx += w * (s * ey * ex + t * ey * tx)
                fxx += w * ex * ex
                fyy += w * ey * ey
                fxy += w * ex * ey
            if not ready:
                # the rest of the block waits: finish the first k automata and stop
                na = np.int64(k)
                stop = b0 + na
                break
            m = np.uint64(0) if one else np.uint64(mat[a])
            buf[_D_XX * C + k] = axx
            buf[_D_YY * C + k] = ayy
            buf[_D_XY * C + k] = axy
            buf[_D_YX * C + k] = ayx
            buf[_D_FXX * C + k] = fxx
            buf[_D_FYY * C + k] = fyy
            buf[_D_FXY * C + k] = fxy
            buf[_D_D * C + k] = mat_D[m]
            buf[_D_Y0 * C + k] = mat_Y0[m]
            buf[_D_H * C + k] = mat_H[m]
            buf[_D_DSM * C + k] = dsm[a]
            buf[_D_SZZ * C + k] = szz[a]
            buf[_D_ACC * C + k] = smean_acc[a]
            buf[_D_EPS * C + k] = eps_p[a]
        una = np.uint64(na)
        # vectorised: symmetrised Love stress, sigma_zz += D d(sigma_mean), mean stress,
        # stress intensity, yield stress; count the automata that yield
        nyield = 0
        for k in range(una):
            axx = buf[_D_XX * C + k]
            ayy = buf[_D_YY * C + k]
            da = buf[_D_DSM * C + k]
            bxy = 0.5 * (buf[_D_XY * C + k] + buf[_D_YX * C + k])
            zz = buf[_D_SZZ * C + k] + buf[_D_D * C + k] * da
            sm = (axx + ayy + zz) / 3.0
            # von_mises(axx, ayy, zz, bxy)
            b1 = axx - ayy
            b2 = ayy - zz
            b3 = zz - axx
            si = np.sqrt(0.5 * (b1 * b1 + b2 * b2 + b3 * b3) + 3.0 * bxy * bxy)
            Y = buf[_D_Y0 * C + k] + buf[_D_H * C + k] * buf[_D_EPS * C + k]
            buf[_D_ACC * C + k] += da
            buf[_D_BXY * C + k] = bxy
            buf[_D_ZZ * C + k] = zz
            buf[_D_SM * C + k] = sm
            buf[_D_SI * C + k] = si
            buf[_D_Y * C + k] = Y
            nyield += np.int64(si > Y)
        # stores of the elastic results
        for k in range(una):
            sxx[ub + k] = buf[_D_XX * C + k]
            syy[ub + k] = buf[_D_YY * C + k]
            sxy[ub + k] = buf[_D_BXY * C + k]
        for k in range(una):
            szz[ub + k] = buf[_D_ZZ * C + k]
            smean[ub + k] = buf[_D_SM * C + k]
            sint[ub + k] = buf[_D_SI * C + k]
        for k in range(una):
            smean_acc[ub + k] = buf[_D_ACC * C + k]
            rsm[ub + k] = buf[_D_SM * C + k]
            rM[ub + k] = 1.0
        # scalar: von Mises radial return (1.11) of the automata that yield, mapped back to
        # their own pair halves; overwrites their elastic results
        for k in range(na if nyield > 0 else 0):
            si = buf[_D_SI * C + k]
            Y = buf[_D_Y * C + k]
            if not si > Y:
                continue
            a = b0 + k
            m = np.uint64(mat[a])
            sm = buf[_D_SM * C + k]
            Hm = mat_H[m]
            dep = (si - Y) / (3.0 * mat_G[m] + Hm)
            M = (Y + Hm * dep) / si
            rM[a] = M
            for e in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
                p = np.uint64(col_pair[e])
                if state[p] < 0:
                    continue
                if col_side[e] == 0:
                    sig_ij[p] = sm + M * (sig_ij[p] - sm)
                    tau_ij[p] = M * tau_ij[p]
                else:
                    sig_ji[p] = sm + M * (sig_ji[p] - sm)
                    tau_ji[p] = M * tau_ji[p]
            # Love sum of the corrected halves: s_m A + M (sigma - s_m A), A = sum w n n
            fxx = buf[_D_FXX * C + k]
            fyy = buf[_D_FYY * C + k]
            fxy = buf[_D_FXY * C + k]
            axx = sm * fxx + M * (buf[_D_XX * C + k] - sm * fxx)
            ayy = sm * fyy + M * (buf[_D_YY * C + k] - sm * fyy)
            bxy = sm * fxy + M * (buf[_D_BXY * C + k] - sm * fxy)
            zz = sm + M * (buf[_D_ZZ * C + k] - sm)
            eps_p[a] += dep
            sm = (axx + ayy + zz) / 3.0
            sxx[a] = axx
            syy[a] = ayy
            sxy[a] = bxy
            szz[a] = zz
            smean[a] = sm
            sint[a] = von_mises(axx, ayy, zz, bxy)
        if stop < a1:
            return stop
    return a1


@njit(cache=True, error_model="numpy")
def automaton_stress_kernel(row_ptr, col_pair, col_side, state, nx, ny, w_ij, w_ji,
                            sig_ij, sig_ji, tau_ij, tau_ji, mat, mat_G, mat_D, mat_Y0, mat_H,
                            dsm, sxx, syy, sxy, szz, smean, sint, smean_acc, eps_p, rsm, rM):
    """Stage (d). Love stress (1.5) with reference weights from i's own half values,
    symmetrised; sigma_zz += D d(sigma_mean); von Mises radial return (1.11) on
    (sxx, syy, sxy, szz) mapped back to i's halves: sigma_ic <- s_m + M(sigma_ic - s_m),
    tau_ic <- M tau_ic. Writes only i's own pair halves (no race between automata), and the
    return parameters rsm (s_m used) and rM (M, 1 if elastic) so that a rank holding i as a
    ghost can apply the same correction to i's halves (``ghost_return_kernel``).
    """
    KD = (row_ptr, col_pair, col_side, state, nx, ny, w_ij, w_ji, sig_ij, sig_ji, tau_ij,
          tau_ji, mat, mat_G, mat_D, mat_Y0, mat_H, dsm, sxx, syy, sxy, szz, smean, sint,
          smean_acc, eps_p, rsm, rM)
    _stress_range(0, row_ptr.shape[0] - 1, state.shape[0], KD, np.empty(_D_SLOTS * _DSLOT))


@njit(cache=True, error_model="numpy")
def _ghost_return_range(lo, hi, n_owned, KG):
    """ghost_return_kernel for pairs lo..hi-1; ``KG`` = (pi, pj, state, rsm, rM, sig_ij,
    sig_ji, tau_ij, tau_ji)."""
    pi, pj, state, rsm, rM, sig_ij, sig_ji, tau_ij, tau_ji = KG
    for p in range(lo, hi):
        if state[p] < 0:
            continue
        i = pi[p]
        j = pj[p]
        if i >= n_owned:
            ui = np.uint64(i)
            Mi = rM[ui]
            if Mi != 1.0:
                si = rsm[ui]
                sig_ij[p] = si + Mi * (sig_ij[p] - si)
                tau_ij[p] = Mi * tau_ij[p]
        if j >= n_owned:
            uj = np.uint64(j)
            Mj = rM[uj]
            if Mj != 1.0:
                sj = rsm[uj]
                sig_ji[p] = sj + Mj * (sig_ji[p] - sj)
                tau_ji[p] = Mj * tau_ji[p]


@njit(cache=True, error_model="numpy")
def ghost_return_kernel(pi, pj, state, n_owned, rsm, rM, sig_ij, sig_ji, tau_ij, tau_ji):
    """MPI helper for stage (d): apply the plastic return of ghost automata (local index >=
    n_owned, rsm/rM received from their owners) to the ghosts' halves of local pairs, with
    the same arithmetic as ``automaton_stress_kernel`` (bitwise identical to the owner's)."""
    _ghost_return_range(0, pi.shape[0], n_owned,
                        (pi, pj, state, rsm, rM, sig_ij, sig_ji, tau_ij, tau_ji))


# --------------------------------------------------------------------------------------------
# (e) fracture and bonding
@njit(cache=True, error_model="numpy")
def _breaks(c, f, sm, si, h, sc, st, scrit, hbreak):
    if c == 1:
        alpha = sc / st
        seq = 0.5 * (alpha + 1.0) * si + 1.5 * (alpha - 1.0) * sm
        return seq >= f * sc
    elif c == 2:
        return si >= f * scrit
    elif c == 3:
        return h >= f * hbreak
    return False


@njit(cache=True, error_model="numpy")
def links_can_change(mat_fcrit, mat_bond):
    """True if some material has a fracture criterion or bonds (else stage (e) is a no-op)."""
    for m in range(mat_fcrit.shape[0]):
        if mat_fcrit[m] != 0 or mat_bond[m] != 0:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _fracture_range(lo, hi, KE, dt):
    """Stage (e) for pairs lo..hi-1; returns (n_broken, n_bonded). ``KE``: the arrays of
    fracture_bonding_kernel."""
    (pi, pj, state, r_prev, q0_ij, q0_ji, dl, sig_ij, sig_ji, tau_ij, tau_ji, strength, work,
     mat, mat_fcrit, mat_sc, mat_st, mat_scrit, mat_hbreak, mat_mu, mat_bond, mat_sbond,
     mat_hbond, mat_vbond, mat_weld, sxx, syy, sxy, szz) = KE
    nb = 0
    nw = 0
    for p in range(lo, hi):
        st = state[p]
        if st < 0:
            continue
        i = np.uint64(pi[p])
        j = np.uint64(pj[p])
        mi = np.uint64(mat[i])
        mj = np.uint64(mat[j])
        if st == 1:
            ci = mat_fcrit[mi]
            cj = mat_fcrit[mj]
            if ci == 0 and cj == 0:
                continue            # no criterion: the pair cannot break
            h = r_prev[p] - (q0_ij[p] + q0_ji[p])
            sm = 0.0
            si = 0.0
            if ci == 1 or ci == 2 or cj == 1 or cj == 2:
                # the pair stress is used by the stress criteria only
                axx = 0.5 * (sxx[i] + sxx[j])
                ayy = 0.5 * (syy[i] + syy[j])
                axy = 0.5 * (sxy[i] + sxy[j])
                azz = 0.5 * (szz[i] + szz[j])
                sm = (axx + ayy + azz) / 3.0
                si = von_mises(axx, ayy, azz, axy)
            f = strength[p]
            brk = _breaks(ci, f, sm, si, h, mat_sc[mi], mat_st[mi],
                          mat_scrit[mi], mat_hbreak[mi])
            if not brk:
                brk = _breaks(cj, f, sm, si, h, mat_sc[mj], mat_st[mj],
                              mat_scrit[mj], mat_hbreak[mj])
            if brk:
                nb += 1
                if h >= 0.0:
                    state[p] = -1
                    sig_ij[p] = 0.0
                    sig_ji[p] = 0.0
                    tau_ij[p] = 0.0
                    tau_ji[p] = 0.0
                    work[p] = 0.0
                else:
                    state[p] = 0
                    mu = 0.5 * (mat_mu[mi] + mat_mu[mj])
                    sij = min(sig_ij[p], 0.0)
                    sji = min(sig_ji[p], 0.0)
                    lim = -mu * sij
                    tij = min(max(tau_ij[p], -lim), lim)
                    lim = -mu * sji
                    tji = min(max(tau_ji[p], -lim), lim)
                    sig_ij[p] = sij
                    sig_ji[p] = sji
                    tau_ij[p] = tij
                    tau_ji[p] = tji
        elif mat_bond[mi] != 0 and mat_bond[mj] != 0:
            h = r_prev[p] - (q0_ij[p] + q0_ji[p])
            sb = 0.5 * (mat_sbond[mi] + mat_sbond[mj])
            hb = 0.5 * (mat_hbond[mi] + mat_hbond[mj])
            vb = 0.5 * (mat_vbond[mi] + mat_vbond[mj])
            shat = 0.5 * (sig_ij[p] + sig_ji[p])
            if (-shat >= sb or h <= -hb) and abs(dl[p]) <= vb * dt:
                state[p] = 1
                strength[p] = min(mat_weld[mi], mat_weld[mj])
                nw += 1
    return nb, nw


@njit(cache=True, error_model="numpy")
def fracture_bonding_kernel(pi, pj, state, r_prev, q0_ij, q0_ji, dl, sig_ij, sig_ji,
                            tau_ij, tau_ji, strength, work, mat,
                            mat_fcrit, mat_sc, mat_st, mat_scrit, mat_hbreak, mat_mu,
                            mat_bond, mat_sbond, mat_hbond, mat_vbond, mat_weld,
                            sxx, syy, sxy, szz, dt):
    """Stage (e). Linked pairs: criterion of either member's material on the symmetric pair
    stress 1/2(sigma^i + sigma^j) (Love stresses after (d)); a broken pair becomes a contact
    if h < 0 (tension dropped, Coulomb applied) else NEAR. Contacts present at entry of two
    bondable materials link when (-sigma_hat >= sigma_bond or h <= -h_bond) and
    |dl|/dt <= v_bond (thresholds: mean of the two materials). h is taken from r_prev, which
    holds r^n after stage (a).
    Returns (n_broken, n_bonded).
    """
    if not links_can_change(mat_fcrit, mat_bond):
        return 0, 0
    KE = (pi, pj, state, r_prev, q0_ij, q0_ji, dl, sig_ij, sig_ji, tau_ij, tau_ji, strength,
          work, mat, mat_fcrit, mat_sc, mat_st, mat_scrit, mat_hbreak, mat_mu, mat_bond,
          mat_sbond, mat_hbond, mat_vbond, mat_weld, sxx, syy, sxy, szz)
    return _fracture_range(0, pi.shape[0], KE, dt)


@njit(cache=True)
def count_link_events_kernel(before, after, pi, pj, gid, n_owned):
    """(links broken, links welded) among the pairs this rank accounts for.

    before, after : (n_pairs,) pair states around the fracture/bonding stage (1 = linked);
    pi, pj : local automaton indices of the pairs; gid : (n_local,) global ids. A pair that
    spans two ranks is held by both: it is counted by the rank that owns the automaton of
    the smaller gid (local index < n_owned), so a sum over ranks counts it once.
    """
    nb = 0
    nw = 0
    for p in range(before.shape[0]):
        if before[p] == after[p]:
            continue
        i = pi[p]
        j = pj[p]
        first = i if gid[i] < gid[j] else j
        if first >= n_owned:
            continue
        if before[p] == 1:
            nb += 1
        elif after[p] == 1:
            nw += 1
    return nb, nw


# --------------------------------------------------------------------------------------------
# (f) forces and torques
@njit(cache=True, error_model="numpy")
def _force_rows(a0, a1, limit, KF):
    """Stage (f) for automata a0..a1-1, stopping before the first one whose row holds a pair
    index >= ``limit`` (returned; a1 if none). ``KF``: the arrays of force_kernel."""
    (row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji, sig_ij, sig_ji, tau_ij, tau_ji,
     fx_ext, fy_ext, tq_ext, fx, fy, tq) = KF
    ulim = np.uint64(limit)
    for a in range(np.uint64(a0), np.uint64(a1)):
        fxa = 0.0
        fya = 0.0
        ta = 0.0
        for k in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
            p = np.uint64(col_pair[k])
            if p >= ulim:
                return np.int64(a)
            if state[p] < 0:
                continue
            sh = 0.5 * (sig_ij[p] + sig_ji[p])
            th = 0.5 * (tau_ij[p] + tau_ji[p])
            if col_side[k] == 0:
                ex = nx[p]
                ey = ny[p]
                q = q_ij[p]
            else:
                ex = -nx[p]
                ey = -ny[p]
                q = q_ji[p]
            sp = S[p]
            fxa += sp * (sh * ex - th * ey)
            fya += sp * (sh * ey + th * ex)
            ta += q * sp * th
        fx[a] = fxa + fx_ext[a]
        fy[a] = fya + fy_ext[a]
        tq[a] = ta + tq_ext[a]
    return a1


@njit(cache=True, error_model="numpy")
def force_kernel(row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji,
                 sig_ij, sig_ji, tau_ij, tau_ji, fx_ext, fy_ext, tq_ext, fx, fy, tq):
    """Stage (f). F_i = sum_c S (sigma_hat n_ic + tau_hat t_ic) + F_ext,
    T_i = sum_c q_ic S tau_hat + T_ext, sigma_hat/tau_hat = pair averages of the halves.
    """
    _force_rows(0, row_ptr.shape[0] - 1, state.shape[0],
                (row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji, sig_ij, sig_ji,
                 tau_ij, tau_ji, fx_ext, fy_ext, tq_ext, fx, fy, tq))


# --------------------------------------------------------------------------------------------
# (g) leapfrog
@njit(cache=True, error_model="numpy")
def integrate_kernel(coupled, mass, inertia, fx, fy, tq, x, y, vx, vy, theta, omega, dt,
                     advance_coupled):
    """Stage (g). V^{n+1/2} = V^{n-1/2} + dt F/m, R^{n+1} = R^n + dt V^{n+1/2} for
    non-coupled automata; rotation (omega, theta) for all automata (coupled ones keep their
    own rotation, docs/theory.md#interface-nodes-and-half-automata). With ``advance_coupled`` != 0 coupled automata are moved
    kinematically, R += dt V (V unchanged). Returns the kinetic energy at t^n in the leapfrog
    product form 1/2 sum m V^{n-1/2} . V^{n+1/2} + 1/2 sum J omega^{n-1/2} omega^{n+1/2}.
    """
    ke = 0.0
    for a in range(x.shape[0]):
        w0 = omega[a]
        w1 = w0 + dt * tq[a] / inertia[a]
        omega[a] = w1
        theta[a] += dt * w1
        ke += 0.5 * inertia[a] * w0 * w1
        if coupled[a] == 0:
            ux0 = vx[a]
            uy0 = vy[a]
            ux1 = ux0 + dt * fx[a] / mass[a]
            uy1 = uy0 + dt * fy[a] / mass[a]
            vx[a] = ux1
            vy[a] = uy1
            x[a] += dt * ux1
            y[a] += dt * uy1
            ke += 0.5 * mass[a] * (ux0 * ux1 + uy0 * uy1)
        else:
            ke += 0.5 * mass[a] * (vx[a] * vx[a] + vy[a] * vy[a])
            if advance_coupled != 0:
                x[a] += dt * vx[a]
                y[a] += dt * vy[a]
    return ke


# --------------------------------------------------------------------------------------------
# diagnostics
@njit(cache=True)
def rot_stiffness_kernel(row_ptr, col_pair, col_side, state, S, q_ij, q_ji, out):
    """out[i] = sum over active pairs of q_ic S_ic (rotational stiffness / 2G, section 1.9)."""
    n = row_ptr.shape[0] - 1
    for a in range(n):
        s = 0.0
        for k in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
            p = np.uint64(col_pair[k])
            if state[p] < 0:
                continue
            if col_side[k] == 0:
                s += q_ij[p] * S[p]
            else:
                s += q_ji[p] * S[p]
        out[a] = s


@njit(cache=True)
def pair_energy_kernel(state, work):
    e = 0.0
    for p in range(state.shape[0]):
        if state[p] >= 0:
            e += work[p]
    return e


# --------------------------------------------------------------------------------------------
# serial driver: (f) and (g) and the displacement check in one pass over the automata
@njit(cache=True, error_model="numpy")
def _force_integrate_rows(a0, a1, limit, ke, m2, KF, KI, dt, advance_coupled):
    """force_kernel + integrate_kernel + max_disp2_kernel for automata a0..a1-1 (every
    automaton has a row: serial driver only). The per-automaton arithmetic and the order of
    the kinetic-energy sum (``ke`` carried in and returned, in storage order) are those of
    the three kernels, so the results are bitwise identical. Stops before the first automaton
    whose row holds a pair index >= ``limit``. Returns (that automaton (a1 if none), ke,
    max(m2, |R - R_b|^2 after the step)). ``KF``: the arrays of force_kernel; ``KI`` =
    (coupled, mass, inertia, x, y, vx, vy, theta, omega, xb, yb)."""
    (row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji, sig_ij, sig_ji, tau_ij, tau_ji,
     fx_ext, fy_ext, tq_ext, fx, fy, tq) = KF
    coupled, mass, inertia, x, y, vx, vy, theta, omega, xb, yb = KI
    ulim = np.uint64(limit)
    for a in range(np.uint64(a0), np.uint64(a1)):
        # (f)
        fxa = 0.0
        fya = 0.0
        ta = 0.0
        for k in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
            p = np.uint64(col_pair[k])
            if p >= ulim:
                return np.int64(a), ke, m2
            if state[p] < 0:
                continue
            sh = 0.5 * (sig_ij[p] + sig_ji[p])
            th = 0.5 * (tau_ij[p] + tau_ji[p])
            if col_side[k] == 0:
                ex = nx[p]
                ey = ny[p]
                q = q_ij[p]
            else:
                ex = -nx[p]
                ey = -ny[p]
                q = q_ji[p]
            sp = S[p]
            fxa += sp * (sh * ex - th * ey)
            fya += sp * (sh * ey + th * ex)
            ta += q * sp * th
        fxt = fxa + fx_ext[a]
        fyt = fya + fy_ext[a]
        tqt = ta + tq_ext[a]
        fx[a] = fxt
        fy[a] = fyt
        tq[a] = tqt
        # (g)
        w0 = omega[a]
        w1 = w0 + dt * tqt / inertia[a]
        omega[a] = w1
        theta[a] += dt * w1
        ke += 0.5 * inertia[a] * w0 * w1
        xa = x[a]
        ya = y[a]
        if coupled[a] == 0:
            ux0 = vx[a]
            uy0 = vy[a]
            ux1 = ux0 + dt * fxt / mass[a]
            uy1 = uy0 + dt * fyt / mass[a]
            vx[a] = ux1
            vy[a] = uy1
            xa += dt * ux1
            ya += dt * uy1
            x[a] = xa
            y[a] = ya
            ke += 0.5 * mass[a] * (ux0 * ux1 + uy0 * uy1)
        else:
            ux = vx[a]
            uy = vy[a]
            ke += 0.5 * mass[a] * (ux * ux + uy * uy)
            if advance_coupled != 0:
                xa += dt * ux
                ya += dt * uy
                x[a] = xa
                y[a] = ya
        # displacement since the last neighbour rebuild (max_disp2_kernel)
        ddx = xa - xb[a]
        ddy = ya - yb[a]
        d2 = ddx * ddx + ddy * ddy
        if d2 > m2:
            m2 = d2
    return a1, ke, m2


# --------------------------------------------------------------------------------------------
# elastic steps without link changes: (d) + (f) [+ (g)] in one pass along the rows
@njit(cache=True, error_model="numpy")
def can_yield(mat_Y0):
    """False if every material is elastic (Y0 = +inf: Y = Y0 + H eps_p is never exceeded),
    so that stage (d) never changes a pair half."""
    for m in range(mat_Y0.shape[0]):
        if not mat_Y0[m] == np.inf:
            return True
    return False


@njit(cache=True, error_model="numpy")
def _stress_force_range(a0, a1, limit, KD, KF, buf):
    """Stages (d) and (f) of automata a0..a1-1 in one pass along their rows, stopping before the first automaton whose row
    holds a pair index >= ``limit``. Valid only when no automaton can yield (``can_yield``
    false) and no link can break or weld: then (d) changes no pair half and (f) of an
    automaton needs nothing but its own pairs after (c). Each automaton's Love sums, force
    and torque sums run along its row in the order of the separate stages, so the results
    are bitwise those of (d) and (f) one after the other. Returns the automaton it stopped at
    (a1 if none)."""
    (row_ptr, col_pair, col_side, state, nx, ny, w_ij, w_ji, sig_ij, sig_ji, tau_ij, tau_ji,
     mat, mat_G, mat_D, mat_Y0, mat_H, dsm, sxx, syy, sxy, szz, smean, sint, smean_acc, eps_p,
     rsm, rM) = KD
    (row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji, sig_ij, sig_ji, tau_ij, tau_ji,
     fx_ext, fy_ext, tq_ext, fx, fy, tq) = KF
    C = _DSLOT
    one = mat_D.shape[0] == 1
    ulim = np.uint64(limit)
    stop = a1
    for b0 in range(a0, a1, STRESS_CHUNK):
        ub = np.uint64(b0)
        na = min(STRESS_CHUNK, a1 - b0)
        for k in range(np.uint64(na)):
            a = ub + k
            axx = 0.0
            ayy = 0.0
            axy = 0.0
            ayx = 0.0
            fxa = 0.0
            fya = 0.0
            ta = 0.0
            ready = True
            for e in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
                p = np.uint64(col_pair[e])
                if p >= ulim:
                    ready = False
                    break
                if state[p] < 0:
                    continue
                ex = nx[p]
                ey = ny[p]
                sij = sig_ij[p]
                sji = sig_ji[p]
                tij = tau_ij[p]
                tji = tau_ji[p]
                sp = S[p]
                # (d): own half, n n and n t products are side independent
                tx = -ey
                ty = ex
                if col_side[e] == 0:
                    w = w_ij[p]
                    s = sij
                    t = tij
                    fex = ex
                    fey = ey
                    q = q_ij[p]
                else:
                    w = w_ji[p]
                    s = sji
                    t = tji
                    fex = -ex
                    fey = -ey
                    q = q_ji[p]
                axx += w * (s * ex * ex + t * ex * tx)
                ayy += w * (s * ey * ey + t * ey * ty)
                axy += w * (s * ex * ey + t * ex * ty)
                ayx += w * (s * ey * ex + t * ey * tx)
                # (the sums of w n n only serve the plastic return)
                # (f): pair averages of the halves, the automaton's own normal
                sh = 0.5 * (sij + sji)
                th = 0.5 * (tij + tji)
                fxa += sp * (sh * fex - th * fey)
                fya += sp * (sh * fey + th * fex)
                ta += q * sp * th
            if not ready:
                # the rest of the block waits: finish the first k automata and stop
                na = np.int64(k)
                stop = b0 + na
                break
            m = np.uint64(0) if one else np.uint64(mat[a])
            buf[_D_XX * C + k] = axx
            buf[_D_YY * C + k] = ayy
            buf[_D_XY * C + k] = axy
            buf[_D_YX * C + k] = ayx
            buf[_D_D * C + k] = mat_D[m]
            buf[_D_DSM * C + k] = dsm[a]
            buf[_D_SZZ * C + k] = szz[a]
            buf[_D_ACC * C + k] = smean_acc[a]
            fxt = fxa + fx_ext[a]
            fyt = fya + fy_ext[a]
            tqt = ta + tq_ext[a]
            fx[a] = fxt
            fy[a] = fyt
            tq[a] = tqt
        una = np.uint64(na)
        # the rest of (d), as in _stress_range (elastic: nobody yields)
        for k in range(una):
            axx = buf[_D_XX * C + k]
            ayy = buf[_D_YY * C + k]
            da = buf[_D_DSM * C + k]
            bxy = 0.5 * (buf[_D_XY * C + k] + buf[_D_YX * C + k])
            zz = buf[_D_SZZ * C + k] + buf[_D_D * C + k] * da
            sm = (axx + ayy + zz) / 3.0
            b1 = axx - ayy
            b2 = ayy - zz
            b3 = zz - axx
            si = np.sqrt(0.5 * (b1 * b1 + b2 * b2 + b3 * b3) + 3.0 * bxy * bxy)
            buf[_D_ACC * C + k] += da
            buf[_D_BXY * C + k] = bxy
            buf[_D_ZZ * C + k] = zz
            buf[_D_SM * C + k] = sm
            buf[_D_SI * C + k] = si
        for k in range(una):
            sxx[ub + k] = buf[_D_XX * C + k]
            syy[ub + k] = buf[_D_YY * C + k]
            sxy[ub + k] = buf[_D_BXY * C + k]
        for k in range(una):
            szz[ub + k] = buf[_D_ZZ * C + k]
            smean[ub + k] = buf[_D_SM * C + k]
            sint[ub + k] = buf[_D_SI * C + k]
        for k in range(una):
            smean_acc[ub + k] = buf[_D_ACC * C + k]
            rsm[ub + k] = buf[_D_SM * C + k]
            rM[ub + k] = 1.0
        if stop < a1:
            return stop
    return a1


# --------------------------------------------------------------------------------------------
# The kernel argument tuples (the engine builds them from these lists of field names, in
# this order; the kernels unpack them next to each list).
DRIVER_A = ("gid", "x", "y", "vx", "vy", "theta", "omega", "mass", "inertia", "mat",
            "coupled", "sxx", "syy", "sxy", "szz", "smean", "sint", "smean_acc", "eps_p",
            "fx_ext", "fy_ext", "tq_ext", "dsm", "wsum", "rsm", "rM", "fx", "fy", "tq", "xb",
            "yb")
DRIVER_P = ("i", "j", "state", "q_ij", "q_ji", "q0_ij", "q0_ji", "r_prev", "sig_ij",
            "sig_ji", "tau_ij", "tau_ji", "S", "w_ij", "w_ji", "eps_ij", "eps_ji", "gam_ij",
            "gam_ji", "strength", "work", "nx", "ny", "dh", "dl", "de0_ij", "de0_ji")
DRIVER_M = ("G", "D", "Y0", "H", "fcrit", "sigma_c", "sigma_t", "sigma_crit", "h_break",
            "mu", "bondable", "sigma_bond", "h_bond", "v_bond", "weld_factor", "overlap_frac")


# --------------------------------------------------------------------------------------------
# stage groups: the interface the engine's step calls (engine.stepper), one call per group
# between two ghost exchanges. The arguments are the driver tuples A (DRIVER_A order),
# P (DRIVER_P order), C = (row_ptr, col_pair, col_side), M (DRIVER_M order, material table)
# and B = (box, px, py); per-automaton stages run over the owned automata 0..n_owned-1,
# per-pair stages over every local pair. Inside a group the pair stage and the per-automaton
# stage that follows it are pipelined (see CHUNK above); the results are bitwise those of
# the stage kernels above called one after the other (tests/mca/test_mca_determinism.py,
# tests/mca/test_mca_kernels_reference.py).
@njit(cache=True, error_model="numpy", inline="always")
def _stage_tuples(A, P, C, M):
    """The per-stage argument tuples (the argument lists of the stage kernels) of the driver
    tuples: KA (a, without the box), KB (b), KC (c), KD (d), KE (e), KF (f), KG (d'),
    KI (g). Inlined into its callers (numba IR): returning these eight tuples from a call
    took numba 17-19 s to compile, each caller building what it uses ~1 s."""
    (gid, x, y, vx, vy, theta, omega, mass, inertia, mat, coupled, sxx, syy, sxy, szz,
     smean, sint, smean_acc, eps_p, fx_ext, fy_ext, tq_ext, dsm, wsum, rsm, rM, fx, fy, tq,
     xb, yb) = A
    (pi, pj, state, q_ij, q_ji, q0_ij, q0_ji, r_prev, sig_ij, sig_ji, tau_ij, tau_ji, S,
     w_ij, w_ji, eps_ij, eps_ji, gam_ij, gam_ji, strength, work, nx, ny, dh, dl,
     de0_ij, de0_ji) = P
    row_ptr, col_pair, col_side = C
    (mG, mD, mY0, mH, mfc, msc, mst, mscr, mhb, mmu, mbond, msb, mhbd, mvb, mweld,
     movl) = M
    KA = (pi, pj, gid, state, q_ij, q_ji, q0_ij, q0_ji, r_prev, sig_ij, sig_ji, tau_ij,
          tau_ji, work, eps_ij, eps_ji, gam_ij, gam_ji, strength, x, y, vx, vy, omega, mat,
          mG, movl, nx, ny, dh, dl, de0_ij, de0_ji)
    KB = (row_ptr, col_pair, col_side, state, w_ij, w_ji, de0_ij, de0_ji, mat, mG, mD, dsm,
          wsum)
    KC = (pi, pj, state, q_ij, q_ji, dh, dl, sig_ij, sig_ji, tau_ij, tau_ji, eps_ij, eps_ji,
          gam_ij, gam_ji, work, S, mat, mG, mD, mmu, dsm)
    KD = (row_ptr, col_pair, col_side, state, nx, ny, w_ij, w_ji, sig_ij, sig_ji, tau_ij,
          tau_ji, mat, mG, mD, mY0, mH, dsm, sxx, syy, sxy, szz, smean, sint, smean_acc, eps_p,
          rsm, rM)
    KE = (pi, pj, state, r_prev, q0_ij, q0_ji, dl, sig_ij, sig_ji, tau_ij, tau_ji, strength,
          work, mat, mfc, msc, mst, mscr, mhb, mmu, mbond, msb, mhbd, mvb, mweld, sxx, syy,
          sxy, szz)
    KF = (row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji, sig_ij, sig_ji, tau_ij,
          tau_ji, fx_ext, fy_ext, tq_ext, fx, fy, tq)
    KG = (pi, pj, state, rsm, rM, sig_ij, sig_ji, tau_ij, tau_ji)
    KI = (coupled, mass, inertia, x, y, vx, vy, theta, omega, xb, yb)
    return KA, KB, KC, KD, KE, KF, KG, KI


@njit(cache=True, error_model="numpy")
def stage_kinematics_mean(A, P, C, M, B, dt, n_owned):
    """(a) + (b). Returns the overlapping pair with the smallest (gid_i, gid_j), or -1 (the
    caller reports it after the step: the collective sequence goes on)."""
    box, px, py = B
    KA, KB, KC, KD, KE, KF, KG, KI = _stage_tuples(A, P, C, M)
    KA = KA + (box,)
    npair = P[0].shape[0]
    buf = np.empty(_A_SLOTS * _SLOT)
    bad = -1
    a = 0
    for lo in range(0, npair, PIPE):
        hi = min(lo + PIPE, npair)
        bad = _kinematics_range(lo, hi, bad, KA, px, py, dt, buf)
        # (b) of the automata whose pairs are all through (a)
        a = _mean_stress_rows(a, n_owned, hi, KB)
    _mean_stress_rows(a, n_owned, npair, KB)
    return bad


@njit(cache=True, error_model="numpy")
def stage_pair_stress(A, P, C, M, n_owned):
    """(c) over every local pair + (d) over the owned automata (needs the ghosts' dsm)."""
    KA, KB, KC, KD, KE, KF, KG, KI = _stage_tuples(A, P, C, M)
    npair = P[0].shape[0]
    cbuf = np.empty(_C_SLOTS * _SLOT)
    dbuf = np.empty(_D_SLOTS * _DSLOT)
    a = 0
    for lo in range(0, npair, PIPE):
        hi = min(lo + PIPE, npair)
        _update_range(lo, hi, KC, cbuf)
        # (d) of the automata whose pairs are all through (c)
        a = _stress_range(a, n_owned, hi, KD, dbuf)
    _stress_range(a, n_owned, npair, KD, dbuf)


@njit(cache=True, error_model="numpy")
def stage_pair_stress_forces(A, P, C, M, n_owned):
    """(c) over every local pair + (d) and (f) over the owned automata, for steps in which no
    automaton can yield (``can_yield(M[2])`` false) and no link can break or weld
    (``links_can_change(M[4], M[10])`` false): then (d) changes no pair half, the ghost
    return (d') is a no-op and stage (e) does nothing, so the exchange of the Love stresses
    between stage_pair_stress and stage_fracture_forces is not needed and this one call
    replaces both (bitwise the same results)."""
    KA, KB, KC, KD, KE, KF, KG, KI = _stage_tuples(A, P, C, M)
    npair = P[0].shape[0]
    cbuf = np.empty(_C_SLOTS * _SLOT)
    dbuf = np.empty(_D_SLOTS * _DSLOT)
    a = 0
    for lo in range(0, npair, PIPE):
        hi = min(lo + PIPE, npair)
        _update_range(lo, hi, KC, cbuf)
        a = _stress_force_range(a, n_owned, hi, KD, KF, dbuf)
    _stress_force_range(a, n_owned, npair, KD, KF, dbuf)


@njit(cache=True, error_model="numpy")
def stage_fracture_forces(A, P, C, M, dt, n_owned, links_change, events):
    """(d') ghost return (when there are ghosts) + (e) fracture and bonding (when
    ``links_change``: some material has a criterion or bonds) + (f) forces of the owned
    automata. ``events`` (2,) int64 accumulates (links broken, links welded) among the pairs
    this rank accounts for (owner of the smaller gid: summed over ranks, each event counts
    once). Returns (n_broken, n_bonded) of the local pairs (both copies of a pair across a
    strip edge count)."""
    KA, KB, KC, KD, KE, KF, KG, KI = _stage_tuples(A, P, C, M)
    gid, pi, pj, state = A[0], P[0], P[1], P[2]
    npair = pi.shape[0]
    ghosts = n_owned < A[1].shape[0]
    nb = 0
    nw = 0
    if not (links_change or ghosts):
        _force_rows(0, n_owned, npair, KF)
        return nb, nw
    before = state.copy() if links_change else state
    a = 0
    for lo in range(0, npair, PIPE):
        hi = min(lo + PIPE, npair)
        if ghosts:
            _ghost_return_range(lo, hi, n_owned, KG)
        if links_change:
            b, w = _fracture_range(lo, hi, KE, dt)
            nb += b
            nw += w
        # (f) of the automata whose pairs are all through (d') and (e)
        a = _force_rows(a, n_owned, hi, KF)
    _force_rows(a, n_owned, npair, KF)
    if nb or nw:
        eb, ew = count_link_events_kernel(before, state, pi, pj, gid, n_owned)
        events[0] += eb
        events[1] += ew
    return nb, nw


@njit(cache=True, error_model="numpy")
def stage_integrate(A, dt, advance_coupled, n_owned):
    """(g) leapfrog of the owned automata; returns their kinetic energy at t^n (product
    form, see integrate_kernel)."""
    (gid, x, y, vx, vy, theta, omega, mass, inertia, mat, coupled, sxx, syy, sxy, szz,
     smean, sint, smean_acc, eps_p, fx_ext, fy_ext, tq_ext, dsm, wsum, rsm, rM, fx, fy, tq,
     xb, yb) = A
    n = n_owned
    return integrate_kernel(coupled[:n], mass[:n], inertia[:n], fx[:n], fy[:n], tq[:n],
                            x[:n], y[:n], vx[:n], vy[:n], theta[:n], omega[:n], dt,
                            advance_coupled)


@njit(cache=True)
def stage_max_disp2(A, n_owned):
    """Largest squared displacement of an owned automaton since the last neighbour build."""
    x, y, xb, yb = A[1], A[2], A[29], A[30]
    n = n_owned
    return max_disp2_kernel(x[:n], y[:n], xb[:n], yb[:n])


@njit(cache=True, error_model="numpy")
def _fracture_forces_integrate(A, P, C, M, dt, advance_coupled, links_change):
    """Serial driver: (e) pipelined with (f) + (g) + the displacement check over all automata
    (every automaton has a row). Returns (n_broken, n_bonded, ke at t^n, max |R - R_b|^2)."""
    KA, KB, KC, KD, KE, KF, KG, KI = _stage_tuples(A, P, C, M)
    n = A[1].shape[0]
    npair = P[0].shape[0]
    nb = 0
    nw = 0
    ke = 0.0
    m2 = 0.0
    a = 0
    if links_change:
        for lo in range(0, npair, PIPE):
            hi = min(lo + PIPE, npair)
            b, w = _fracture_range(lo, hi, KE, dt)
            nb += b
            nw += w
            a, ke, m2 = _force_integrate_rows(a, n, hi, ke, m2, KF, KI, dt, advance_coupled)
    a, ke, m2 = _force_integrate_rows(a, n, npair, ke, m2, KF, KI, dt, advance_coupled)
    return nb, nw, ke, m2


# --------------------------------------------------------------------------------------------
# serial multi-step driver: the stage groups, called in the order of MCASystem.step(); used
# to avoid Python call overhead in long serial runs.
@njit(cache=True, error_model="numpy")
def run_steps_kernel(nsteps, dt, advance_coupled, half_skin2, check_rebuild, box, px, py,
                     A, P, C, M, ke_trace, ee_trace):
    """Run up to ``nsteps`` steps. Before each step, if ``check_rebuild`` and the maximum
    displacement since the last rebuild exceeds half the skin, return STATUS_REBUILD (1)
    without stepping. Returns (steps_done, status, bad_pair, n_broken, n_bonded);
    status 2 = overlap (the step was not completed). ``ke_trace``/``ee_trace`` (length >=
    nsteps, or 0 to skip) receive the kinetic energy at t^n and the pair work after each step.
    The last element of the returned tuple is the kinetic energy at t^n of the last step.
    """
    x, y, xb, yb = A[1], A[2], A[29], A[30]
    state, work = P[2], P[20]
    row_ptr = C[0]
    n = x.shape[0]
    B = (box, px, py)
    links_change = links_can_change(M[4], M[10])
    # elastic steps (nothing yields, breaks or welds) run the engine's sequence of groups
    # (engine.stages.step_mca): (c) (d) (f) in one pass, then (g) and the displacement check
    # over the contiguous automaton arrays (bitwise the general sequence; a one-pass driver
    # of (c), (d), (f), (g) measured ~8 % slower on one core at 1e6 automata, 2026-12-18)
    elastic = not links_change and not can_yield(M[2])
    ntr = ke_trace.shape[0]
    nbt = 0
    nwt = 0
    ke = np.nan
    m2 = max_disp2_kernel(x, y, xb, yb) if check_rebuild != 0 else 0.0
    for step in range(nsteps):
        if check_rebuild != 0 and m2 > half_skin2:
            return step, 1, -1, nbt, nwt, ke
        bad = stage_kinematics_mean(A, P, C, M, B, dt, n)
        if bad >= 0:
            return step, 2, bad, nbt, nwt, ke
        if elastic:
            stage_pair_stress_forces(A, P, C, M, n)
            ke = stage_integrate(A, dt, advance_coupled, n)
            m2 = stage_max_disp2(A, n) if check_rebuild != 0 else 0.0
        else:
            stage_pair_stress(A, P, C, M, n)
            nb, nw, ke, m2 = _fracture_forces_integrate(A, P, C, M, dt, advance_coupled,
                                                        links_change)
            nbt += nb
            nwt += nw
        if step < ntr:
            ke_trace[step] = ke
            ee_trace[step] = pair_energy_kernel(state, work)
    return nsteps, 0, -1, nbt, nwt, ke
