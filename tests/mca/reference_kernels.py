"""The scalar formulation of the MCA stage kernels, kept as the test oracle.

This is the plain one-pair-at-a-time (and one-automaton-at-a-time) code of the stages
(a)-(g) as it was before the kernels of :mod:`hpc_mca.mca.kernels` were rewritten into
chunked, vectorisable loops. tests/mca/test_mca_kernels_reference.py steps systems with both
and requires bitwise equal results: the rewrite must keep every floating-point operation, its
operands and its order.

One difference of convention: here stage (a) writes the current centre distance to ``rcur``
and stage (c) copies it to ``r_prev``; the rewritten stage (a) stores it in ``r_prev``
directly. After a whole step both leave r_prev = r^n.
"""
import numpy as np
from numba import njit


@njit(cache=True)
def von_mises(sxx, syy, szz, sxy):
    """Stress intensity sqrt(1/2[(sxx-syy)^2+(syy-szz)^2+(szz-sxx)^2] + 3 sxy^2)."""
    a = sxx - syy
    b = syy - szz
    c = szz - sxx
    return np.sqrt(0.5 * (a * a + b * b + c * c) + 3.0 * sxy * sxy)


@njit(cache=True)
def pair_kinematics_kernel(pi, pj, gid, state, q_ij, q_ji, q0_ij, q0_ji, r_prev,
                           sig_ij, sig_ji, tau_ij, tau_ji, work, eps_ij, eps_ji, gam_ij,
                           gam_ji, strength, x, y, vx, vy, omega, mat, mat_G, mat_overlap,
                           box, px, py, dt,
                           nx, ny, rcur, dh, dl, de0_ij, de0_ji):
    """Stage (a). Reads positions R^n, velocities V^{n-1/2}, omega^{n-1/2} of both members.

    Writes n, r, dh = r^n - r^{n-1}, dl (1.3 kinematics, rotation included), the elastic
    partition de0 (scheme E step 1); switches NEAR -> CONTACT on touch (h < 0; q set to q0 and
    r_prev to q0_ij + q0_ji so the first increment is the overlap) and CONTACT -> NEAR on
    separation (sigma = tau = 0). A new contact starts without history (accumulated pair
    strains and work zeroed, strength 1), so nothing depends on when a NEAR candidate was
    created by a neighbour rebuild. Returns the index of the overlapping pair with the smallest
    (gid_i, gid_j), or -1.
    """
    npair = pi.shape[0]
    bad = -1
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
    per = px != 0 or py != 0
    for p in range(npair):
        i = np.uint64(pi[p])
        j = np.uint64(pj[p])
        st = state[p]
        q0i = q0_ij[p]
        q0j = q0_ji[p]
        mi = np.uint64(mat[i])
        mj = np.uint64(mat[j])
        dx = x[j] - x[i]
        dy = y[j] - y[i]
        # minimum image, the arithmetic of min_image()
        k0 = 0.0
        k1 = 0.0
        if per:
            s0 = I0 * dx + I1 * dy
            s1 = I2 * dx + I3 * dy
            if px != 0:
                k0 = np.floor(s0 + 0.5)
            if py != 0:
                k1 = np.floor(s1 + 0.5)
            dx = dx - (H0 * k0 + H1 * k1)
            dy = dy - (H2 * k0 + H3 * k1)
        r = np.sqrt(dx * dx + dy * dy)
        if r > 0.0:
            ex = dx / r
            ey = dy / r
        else:
            ex = 1.0
            ey = 0.0
        r0 = q0i + q0j
        lim = 0.5 * (mat_overlap[mi] + mat_overlap[mj]) * r0
        h = r - r0
        nx[p] = ex
        ny[p] = ey
        rcur[p] = r
        if r < lim:
            if bad < 0:
                bad = p
            else:
                gb = gid[pi[bad]]
                if gid[i] < gb or (gid[i] == gb and gid[j] < gid[pj[bad]]):
                    bad = p
        if st == -1:
            if h < 0.0:
                # NEAR -> CONTACT: the new contact starts without history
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
                r_prev[p] = r0
            else:
                dh[p] = 0.0
                dl[p] = 0.0
                de0_ij[p] = 0.0
                de0_ji[p] = 0.0
                continue
        elif st == 0 and h >= 0.0:
            # CONTACT -> NEAR
            state[p] = -1
            sig_ij[p] = 0.0
            sig_ji[p] = 0.0
            tau_ij[p] = 0.0
            tau_ji[p] = 0.0
            work[p] = 0.0
            dh[p] = 0.0
            dl[p] = 0.0
            de0_ij[p] = 0.0
            de0_ji[p] = 0.0
            continue
        qi = q_ij[p]
        qj = q_ji[p]
        dhp = r - r_prev[p]
        dvx = vx[j] - vx[i] - (D0 * k0 + D1 * k1)
        dvy = vy[j] - vy[i] - (D2 * k0 + D3 * k1)
        # t = e_z x n = (-n_y, n_x)
        dlp = ((dvx * (-ey) + dvy * ex) - (omega[i] * qi + omega[j] * qj)) * dt
        gi = mat_G[mi]
        gj = mat_G[mj]
        e0 = 2.0 * gj * dhp / (2.0 * gi * qj + 2.0 * gj * qi)
        e1 = (dhp - qi * e0) / qj
        dh[p] = dhp
        dl[p] = dlp
        de0_ij[p] = e0
        de0_ji[p] = e1
    return bad


@njit(cache=True)
def mean_stress_kernel(row_ptr, col_pair, col_side, state, w_ij, w_ji, de0_ij, de0_ji,
                       mat, mat_G, mat_D, dsm, wsum):
    """Stage (b). d(sigma_mean)_i = 2 G_i sum_c w_ic de0_ic / (3 - D_i (1 + W_i)).

    Reads de0 of all pairs of i (so pairs with ghost partners must have been through (a)).
    """
    n = row_ptr.shape[0] - 1
    for a in range(n):
        s = 0.0
        W = 0.0
        for k in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
            p = np.uint64(col_pair[k])
            if state[p] < 0:
                continue
            if col_side[k] == 0:
                w = w_ij[p]
                s += w * de0_ij[p]
            else:
                w = w_ji[p]
                s += w * de0_ji[p]
            W += w
        m = np.uint64(mat[a])
        dsm[a] = 2.0 * mat_G[m] * s / (3.0 - mat_D[m] * (1.0 + W))
        wsum[a] = W


@njit(cache=True)
def pair_update_kernel(pi, pj, state, q_ij, q_ji, r_prev, rcur, dh, dl,
                       sig_ij, sig_ji, tau_ij, tau_ji, eps_ij, eps_ji, gam_ij, gam_ji,
                       work, S, mat, mat_G, mat_D, mat_mu, dsm):
    """Stage (c). Equal-force split (1.3) with this step's d(sigma_mean) of both members,
    incremental Hooke law (1.2), q update, contact rules for unlinked contacts (sigma <= 0,
    |tau| <= mu |sigma| on both halves), trapezoidal work of the pair force, r_prev <- r.
    """
    npair = pi.shape[0]
    for p in range(npair):
        st = state[p]
        rc = rcur[p]
        if st >= 0:
            i = np.uint64(pi[p])
            j = np.uint64(pj[p])
            mi = np.uint64(mat[i])
            mj = np.uint64(mat[j])
            gi = mat_G[mi]
            gj = mat_G[mj]
            di = mat_D[mi] * dsm[i]
            dj = mat_D[mj] * dsm[j]
            qi = q_ij[p]
            qj = q_ji[p]
            dhp = dh[p]
            dlp = dl[p]
            sij0 = sig_ij[p]
            sji0 = sig_ji[p]
            tij0 = tau_ij[p]
            tji0 = tau_ji[p]
            ei = eps_ij[p]
            ej = eps_ji[p]
            ggi = gam_ij[p]
            ggj = gam_ji[p]
            wk = work[p]
            sp = S[p]
            den = 2.0 * gi * qj + 2.0 * gj * qi
            s_old = 0.5 * (sij0 + sji0)
            t_old = 0.5 * (tij0 + tji0)
            dei = (2.0 * gj * dhp + qj * (sji0 - sij0 + dj - di)) / den
            dej = (dhp - qi * dei) / qj
            dgi = (2.0 * gj * dlp + qj * (tji0 - tij0)) / den
            dgj = (dlp - qi * dgi) / qj
            sij = sij0 + 2.0 * gi * dei + di
            sji = sji0 + 2.0 * gj * dej + dj
            tij = tij0 + 2.0 * gi * dgi
            tji = tji0 + 2.0 * gj * dgj
            if st == 0:
                mu = 0.5 * (mat_mu[mi] + mat_mu[mj])
                if sij > 0.0:
                    sij = 0.0
                if sji > 0.0:
                    sji = 0.0
                lim = -mu * sij
                if tij > lim:
                    tij = lim
                elif tij < -lim:
                    tij = -lim
                lim = -mu * sji
                if tji > lim:
                    tji = lim
                elif tji < -lim:
                    tji = -lim
            q_ij[p] = qi * (1.0 + dei)
            q_ji[p] = qj * (1.0 + dej)
            eps_ij[p] = ei + dei
            eps_ji[p] = ej + dej
            gam_ij[p] = ggi + dgi
            gam_ji[p] = ggj + dgj
            sig_ij[p] = sij
            sig_ji[p] = sji
            tau_ij[p] = tij
            tau_ji[p] = tji
            work[p] = wk + sp * (0.5 * (s_old + 0.5 * (sij + sji)) * dhp
                                 + 0.5 * (t_old + 0.5 * (tij + tji)) * dlp)
        r_prev[p] = rc


@njit(cache=True)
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
    n = row_ptr.shape[0] - 1
    for a in range(n):
        lo = np.uint64(row_ptr[a])
        hi = np.uint64(row_ptr[a + 1])
        axx = 0.0
        ayy = 0.0
        axy = 0.0
        ayx = 0.0
        fxx = 0.0
        fyy = 0.0
        fxy = 0.0
        for k in range(lo, hi):
            p = np.uint64(col_pair[k])
            if state[p] < 0:
                continue
            ex = nx[p]
            ey = ny[p]
            # n_ji = -n_ij and t_ji = -t_ij: n n and n t products are side independent
            tx = -ey
            ty = ex
            if col_side[k] == 0:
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
        m = np.uint64(mat[a])
        da = dsm[a]
        bxy = 0.5 * (axy + ayx)
        zz = szz[a] + mat_D[m] * da
        smean_acc[a] += da
        sm = (axx + ayy + zz) / 3.0
        si = von_mises(axx, ayy, zz, bxy)
        Y = mat_Y0[m] + mat_H[m] * eps_p[a]
        rsm[a] = sm
        rM[a] = 1.0
        if si > Y:
            Hm = mat_H[m]
            dep = (si - Y) / (3.0 * mat_G[m] + Hm)
            M = (Y + Hm * dep) / si
            rM[a] = M
            for k in range(lo, hi):
                p = np.uint64(col_pair[k])
                if state[p] < 0:
                    continue
                if col_side[k] == 0:
                    sig_ij[p] = sm + M * (sig_ij[p] - sm)
                    tau_ij[p] = M * tau_ij[p]
                else:
                    sig_ji[p] = sm + M * (sig_ji[p] - sm)
                    tau_ji[p] = M * tau_ji[p]
            # Love sum of the corrected halves: s_m A + M (sigma - s_m A), A = sum w n n
            axx = sm * fxx + M * (axx - sm * fxx)
            ayy = sm * fyy + M * (ayy - sm * fyy)
            bxy = sm * fxy + M * (bxy - sm * fxy)
            zz = sm + M * (zz - sm)
            eps_p[a] += dep
            sm = (axx + ayy + zz) / 3.0
            si = von_mises(axx, ayy, zz, bxy)
        sxx[a] = axx
        syy[a] = ayy
        sxy[a] = bxy
        szz[a] = zz
        smean[a] = sm
        sint[a] = si


@njit(cache=True)
def ghost_return_kernel(pi, pj, state, n_owned, rsm, rM, sig_ij, sig_ji, tau_ij, tau_ji):
    """MPI helper for stage (d): apply the plastic return of ghost automata (local index >=
    n_owned, rsm/rM received from their owners) to the ghosts' halves of local pairs, with
    the same arithmetic as ``automaton_stress_kernel`` (bitwise identical to the owner's)."""
    for p in range(pi.shape[0]):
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


@njit(cache=True)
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


@njit(cache=True)
def fracture_bonding_kernel(pi, pj, state, rcur, q0_ij, q0_ji, dl, sig_ij, sig_ji,
                            tau_ij, tau_ji, strength, work, mat,
                            mat_fcrit, mat_sc, mat_st, mat_scrit, mat_hbreak, mat_mu,
                            mat_bond, mat_sbond, mat_hbond, mat_vbond, mat_weld,
                            sxx, syy, sxy, szz, dt):
    """Stage (e). Linked pairs: criterion of either member's material on the symmetric pair
    stress 1/2(sigma^i + sigma^j) (Love stresses after (d)); a broken pair becomes a contact
    if h < 0 (tension dropped, Coulomb applied) else NEAR. Contacts present at entry of two
    bondable materials link when (-sigma_hat >= sigma_bond or h <= -h_bond) and
    |dl|/dt <= v_bond (thresholds: mean of the two materials).
    Returns (n_broken, n_bonded).
    """
    nb = 0
    nw = 0
    # nothing can break or bond without a criterion or a bondable material
    active = False
    for m in range(mat_fcrit.shape[0]):
        if mat_fcrit[m] != 0 or mat_bond[m] != 0:
            active = True
    if not active:
        return nb, nw
    for p in range(pi.shape[0]):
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
            h = rcur[p] - (q0_ij[p] + q0_ji[p])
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
            h = rcur[p] - (q0_ij[p] + q0_ji[p])
            sb = 0.5 * (mat_sbond[mi] + mat_sbond[mj])
            hb = 0.5 * (mat_hbond[mi] + mat_hbond[mj])
            vb = 0.5 * (mat_vbond[mi] + mat_vbond[mj])
            shat = 0.5 * (sig_ij[p] + sig_ji[p])
            if (-shat >= sb or h <= -hb) and abs(dl[p]) <= vb * dt:
                state[p] = 1
                strength[p] = min(mat_weld[mi], mat_weld[mj])
                nw += 1
    return nb, nw


@njit(cache=True)
def force_kernel(row_ptr, col_pair, col_side, state, nx, ny, S, q_ij, q_ji,
                 sig_ij, sig_ji, tau_ij, tau_ji, fx_ext, fy_ext, tq_ext, fx, fy, tq):
    """Stage (f). F_i = sum_c S (sigma_hat n_ic + tau_hat t_ic) + F_ext,
    T_i = sum_c q_ic S tau_hat + T_ext, sigma_hat/tau_hat = pair averages of the halves.
    """
    n = row_ptr.shape[0] - 1
    for a in range(n):
        fxa = 0.0
        fya = 0.0
        ta = 0.0
        for k in range(np.uint64(row_ptr[a]), np.uint64(row_ptr[a + 1])):
            p = np.uint64(col_pair[k])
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


@njit(cache=True)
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
