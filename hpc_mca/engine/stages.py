"""The compiled step: the stages of one coupled time step, and K steps of them in one call.

One step of a rank (docs/theory.md#grid-layout-and-cycle, #movable-cellular-automata, #the-coupled-step), with the exchanges that separate the stages
on more than one rank (engine.stepper calls the stages and the exchanges one by one there;
on one rank :func:`run_block` runs K whole steps in one compiled call, the exchanges being
empty or a copy of the periodic seam):

====  =====================================================  ===============================
      stage                                                   exchange after it (P > 1)
====  =====================================================  ===============================
S0    :func:`drive_coupled`: coupled automata <- grid nodes  kinematics of ghost automata
S1    pair damping (``[materials] pair_damping``)            velocities of ghost automata
S2    :func:`mca_boundary_forces` + stage (a) + (b)          dsm, wsum
S3    stage (c) + (d)                                        stresses
S4    stage (d') (e) (f), :func:`mca_integrate`              forces of coupled ghosts
S5    :func:`grid_nodes`: coupling forces, boundaries,       ghost node columns
      node update, damping layers
S6    :func:`grid_zones`: stresses, stable step              the reduction (dt, flags)
====  =====================================================  ===============================

Arguments are tuples of arrays ("bundles"), built once by the parts of the model and rebuilt
only when their arrays change (a neighbour rebuild, a column hand-over):

* ``GRID`` = grid.part.GridArrays.bundle(); ``GNUM`` = (mats, (cq, cl, kappa));
* ``GBC`` grid boundaries (grid.boundary); ``H`` histories (engine.histories);
* ``MCA`` = (A, P, C, M, B) of mca.kernels' stage groups, ``MX`` = (damp, n_owned,
  links_change, advance_coupled, damped, events (2,) int64);
* ``MBC`` automata boundaries (mca.boundary), ``ABS`` damping layers (engine.absorbers),
  ``BAND`` interface band (coupling.band), ``CPL`` coupling tables (coupling.interface);
* ``SENS`` sensors (engine.sensors).

The clock ``clk`` (float64, the ``C_*`` entries below) holds time, step, the step sizes and
the bookkeeping the blocks share with Python. Nothing here calls MPI or does I/O.
"""
import math

import numpy as np

from hpc_mca.coupling.band import damp_band_kernel
from hpc_mca.coupling.kernels import drive_kernel, gather_forces_kernel
from hpc_mca.engine.absorbers import damp_automata_kernel, damp_nodes_kernel
from hpc_mca.engine.histories import history_value
from hpc_mca.grid import layout as L
from hpc_mca.grid.halo import pack_halo, unpack_halo
from hpc_mca.grid.kernels import (load_interface_nodes_kernel, node_update_kernel,
                                  sample_part_kernel, unload_interface_nodes_kernel,
                                  zone_energy_kernel, zone_update_kernel)
from hpc_mca.grid.linear import part_zone_update
from hpc_mca.jit import njit
from hpc_mca.mca import kernels as MK
from hpc_mca.mca.damping import pair_damping_kernel

# the automaton fields the compiled exchanges pack, by their place in mca.kernels.DRIVER_A
assert MK.DRIVER_A[1:7] == ("x", "y", "vx", "vy", "theta", "omega")
assert MK.DRIVER_A[11:17] == ("sxx", "syy", "sxy", "szz", "smean", "sint")
assert MK.DRIVER_A[22:28] == ("dsm", "wsum", "rsm", "rM", "fx", "fy")

# --- the clock ---------------------------------------------------------------------------------
C_T, C_STEP, C_DT_PREV, C_DT_STABLE, C_COURANT, C_DT_MCA, C_END, C_NSTEPS = 0, 1, 2, 3, 4, 5, 6, 7
C_DT_GRID0, C_COLLAPSED, C_WORK, C_STOP_TIME, C_KE_LAST, C_E_EVERY, C_S_EVERY = \
    8, 9, 10, 11, 12, 13, 14
C_MD2_LIMIT, C_STOP_STEP = 15, 16
# the energy test's state (engine.runner: the energies at the checks, global sums): the
# energy present at the start (NaN until the first check), the largest |total| and |work|
# seen, the round-off floor of the scale and the growth limit (fractions of the scale)
C_E0, C_E_MAX, C_W_MAX, C_E_FLOOR, C_E_LIMIT = 17, 18, 19, 20, 21
C_N = 22

# a grid whose stable step fell below this fraction of the initial one for this many steps is
# too distorted for a Lagrangian grid (zones sheared into needles): the run stops
DT_COLLAPSE_FRACTION = 0.1
DT_COLLAPSE_STEPS = 50

# status of a block (why it returned)
ST_DONE = 0          # K steps, or the run's end
ST_ENERGY = 1        # an energy check is due in Python (staged path): energies in the report
ST_REBUILD = 2       # the automata's neighbour lists are stale: rebuild before the next step
ST_ZONE = 3          # a zone inverted or turned non-finite
ST_OVERLAP = 4       # two automata overlap beyond the material's limit
ST_COLLAPSE = 5      # the grid's stable step collapsed
ST_SAMPLES = 6       # the sample buffer is full, or a sample that needs Python was taken
ST_STOP = 7          # the clock reached its stop time or stop step
ST_ENERGY_FAILED = 8  # the energy test of the last record failed (report[R_E_FAIL] says how)

# report of a block (float64 array), filled by run_block / step_core
R_STATUS, R_DT_LOCAL, R_ZONE_CODE, R_ZONE_P, R_ZONE_K, R_ZONE_J, R_BAD_PAIR = 0, 1, 2, 3, 4, 5, 6
R_KE, R_IE, R_MD2, R_NSAMPLES, R_DTMIN_P, R_DTMIN_K, R_DTMIN_J = 7, 8, 9, 10, 11, 12, 13
R_NENERGY, R_E_FAIL = 14, 15
R_N = 16

# outcome of the energy test (energy_check)
E_OK, E_NONFINITE, E_GROWTH = 0, 1, 2
# an energy record (the rows of a block's energy buffer): step n and t^n of the checked
# state, kinetic and internal energy, external work (global, J/m)
E_STEP, E_T, E_KE, E_IE, E_W = 0, 1, 2, 3, 4
E_NF = 5


@njit(cache=True)
def next_dt(clk):
    """(dt, dt_v) of the next step: dt = C min(dt_stable, substeps dt_mca), clipped to the
    end time; dt_v = the mean of the two half steps around the velocities (s)."""
    dt = clk[C_COURANT] * min(clk[C_DT_STABLE], clk[C_DT_MCA])
    remaining = clk[C_END] - clk[C_T]
    if remaining < dt * (1.0 + 1e-9):
        dt = remaining
    dt_v = dt if clk[C_DT_PREV] < 0.0 else 0.5 * (clk[C_DT_PREV] + dt)
    return dt, dt_v


@njit(cache=True)
def finished(clk):
    if clk[C_STEP] >= clk[C_NSTEPS]:
        return True
    return clk[C_T] >= clk[C_END] * (1.0 - 1e-12)


@njit(cache=True)
def close_step(clk, dt, dt_stable):
    """Advance the clock past a step of size dt; dt_stable: the new (global) stable step.
    Returns True when the grid's stable step has stayed collapsed for DT_COLLAPSE_STEPS."""
    clk[C_T] += dt
    clk[C_STEP] += 1.0
    clk[C_DT_PREV] = dt
    clk[C_DT_STABLE] = dt_stable
    if dt_stable < DT_COLLAPSE_FRACTION * clk[C_DT_GRID0]:
        clk[C_COLLAPSED] += 1.0
        return clk[C_COLLAPSED] >= DT_COLLAPSE_STEPS
    clk[C_COLLAPSED] = 0.0
    return False


# --- the energy test ---------------------------------------------------------------------------
@njit(cache=True)
def energy_check(clk, ke, ie, w, test):
    """The blow-up test on the global energies of a check (J/m): kinetic ke and internal ie
    at t^n, external work w. Updates the test's state in clk (C_E0, C_E_MAX, C_W_MAX).
    Returns E_NONFINITE for a non-finite total, E_GROWTH when ``test`` and the energy
    created (total less work less the energy at the start) exceeds C_E_LIMIT x the scale
    (the largest |total|, |work| seen, at least C_E_FLOOR), else E_OK."""
    total = ke + ie
    if not math.isfinite(total):
        return E_NONFINITE
    clk[C_E_MAX] = max(clk[C_E_MAX], abs(total))
    clk[C_W_MAX] = max(clk[C_W_MAX], abs(w))
    if math.isnan(clk[C_E0]):
        clk[C_E0] = total - w            # energy present at the start (initial fields)
    created = total - w - clk[C_E0]
    scale = max(clk[C_E_MAX], clk[C_W_MAX], clk[C_E_FLOOR])
    if test and clk[C_STEP] > 1 and scale > 0 and created > clk[C_E_LIMIT] * scale:
        return E_GROWTH
    return E_OK


@njit(cache=True)
def record_energy(clk, erec, report, ke, ie, w):
    """Record the global energies of the check step just closed (its n and t^n) in the
    block's buffer erec (cap, E_NF) and test them (energy_check; the outcome in
    report[R_E_FAIL]). Returns True when the block must end: the test failed or the buffer
    is full."""
    k = int(report[R_NENERGY])
    erec[k, E_STEP] = clk[C_STEP] - 1.0
    erec[k, E_T] = clk[C_T] - clk[C_DT_PREV]
    erec[k, E_KE] = ke
    erec[k, E_IE] = ie
    erec[k, E_W] = w
    report[R_NENERGY] = k + 1
    code = energy_check(clk, ke, ie, w, True)
    report[R_E_FAIL] = code
    return code != E_OK or k + 1 >= erec.shape[0]


# --- grid views ------------------------------------------------------------------------------
@njit(cache=True)
def part_view(flat, off, nf, nl, ny1):
    return flat[off:off + nf * nl * ny1].reshape((nf, nl, ny1))


@njit(cache=True)
def _views(GRID, p):
    nodes, zones, fext, bc_val, bc_flag, fcpl, fcpl_ext, ptab, pgeo, off = GRID
    nl = ptab[p, L.P_NOWN] + 2
    ny = ptab[p, L.P_NY]
    return (part_view(nodes, off[p, 0], L.NODE_NF, nl, ny + 1),
            part_view(zones, off[p, 1], L.ZONE_NW, nl - 1, ny),
            part_view(fext, off[p, 2], 2, nl, ny + 1),
            part_view(bc_val, off[p, 2], 2, nl, ny + 1),
            part_view(bc_flag, off[p, 2], 2, nl, ny + 1),
            part_view(fcpl, off[p, 2], 2, nl, ny + 1),
            part_view(fcpl_ext, off[p, 2], 2, nl, ny + 1))


# --- S0: coupled automata driven by the interface nodes -------------------------------------------
@njit(cache=True)
def drive_coupled(GRID, CPL, A):
    """R^n, V^{n-1/2} of the owned coupled automata from their interface nodes; returns their
    translational kinetic energy (already held by the nodes' masses), J/m."""
    ptab, pgeo = GRID[7], GRID[8]
    d_ptr, ai, lli, lr, lc, rli, rr, rc, xi = CPL[0], CPL[1], CPL[2], CPL[3], CPL[4], \
        CPL[5], CPL[6], CPL[7], CPL[8]
    x, y, vx, vy, mass = A[1], A[2], A[3], A[4], A[7]
    ke = 0.0
    for p in range(ptab.shape[0]):
        lo, hi = d_ptr[p], d_ptr[p + 1]
        if hi <= lo:
            continue
        nodes = _views(GRID, p)[0]
        ke += drive_kernel(nodes, pgeo[p, L.G_X0], pgeo[p, L.G_Y0], pgeo[p, L.G_H],
                           ai[lo:hi], lli[lo:hi], lr[lo:hi], lc[lo:hi], rli[lo:hi],
                           rr[lo:hi], rc[lo:hi], xi[lo:hi], x, y, vx, vy, mass)
    return ke


# --- S2 (first half): loads on the automata ---------------------------------------------------------
@njit(cache=True)
def mca_boundary_forces(MBC, H, A, t):
    """External forces of the traction boundaries at t^n (s) on the owned automata, and the
    velocities t^{n-1/2} the work bookkeeping needs (mca.boundary)."""
    (vel_idx, vel_comp, vel_hist, trac_idx, trac_comp, trac_hist, trac_len, prescribed,
     vel_vold, trac_vold, trac_force) = MBC
    vx, vy, coupled, fx_ext, fy_ext = A[3], A[4], A[10], A[19], A[20]
    for e in range(vel_idx.shape[0]):
        i = vel_idx[e]
        vel_vold[e] = vx[i] if vel_comp[e] == 0 else vy[i]
    if trac_idx.shape[0] == 0:
        return
    fx_ext[:] = 0.0
    fy_ext[:] = 0.0
    for e in range(trac_idx.shape[0]):
        i = trac_idx[e]
        force = history_value(H, trac_hist[e], t) * trac_len[e]
        if trac_comp[e] == 0:
            fx_ext[i] += force
            trac_vold[e] = vx[i]
        else:
            fy_ext[i] += force
            trac_vold[e] = vy[i]
        # the work on coupled automata is counted by their grid nodes
        trac_force[e] = force if coupled[i] == 0 else 0.0


@njit(cache=True)
def mca_boundary_velocities(MBC, H, A, t_half, dt):
    """Prescribed velocities at t^{n+1/2} after the leapfrog update (positions moved with
    them); returns the work of the tractions and of the boundary reactions, J/m."""
    (vel_idx, vel_comp, vel_hist, trac_idx, trac_comp, trac_hist, trac_len, prescribed,
     vel_vold, trac_vold, trac_force) = MBC
    x, y, vx, vy, mass = A[1], A[2], A[3], A[4], A[7]
    work = 0.0
    for e in range(trac_idx.shape[0]):
        i = trac_idx[e]
        v_new = vx[i] if trac_comp[e] == 0 else vy[i]
        work += trac_force[e] * 0.5 * (trac_vold[e] + v_new) * dt
    for e in range(vel_idx.shape[0]):
        i = vel_idx[e]
        v = history_value(H, vel_hist[e], t_half)
        if vel_comp[e] == 0:
            work += mass[i] * (v - vx[i]) * 0.5 * (vel_vold[e] + v)
            x[i] += dt * (v - vx[i])
            vx[i] = v
        else:
            work += mass[i] * (v - vy[i]) * 0.5 * (vel_vold[e] + v)
            y[i] += dt * (v - vy[i])
            vy[i] = v
    return work


@njit(cache=True)
def pair_damping(MCA, MX, dt):
    """Pair damping of the owned automata (mca.damping)."""
    A, P, C = MCA[0], MCA[1], MCA[2]
    pair_damping_kernel(MX[1], C[0], C[1], C[2], P[0], P[1], P[2], A[9], MX[0], A[7], A[10],
                        A[3], A[4], dt)


# --- S4 (second half): leapfrog of the automata, damping layers, boundaries -----------------------
@njit(cache=True)
def _vref(ABS, H, t):
    vh = ABS[5]
    out = np.zeros((vh.shape[0], 2))
    for k in range(vh.shape[0]):
        out[k, 0] = history_value(H, vh[k, 0], t)
        out[k, 1] = history_value(H, vh[k, 1], t)
    return out


@njit(cache=True)
def mca_integrate(MCA, MX, MBC, ABS, BAND, H, dt, t):
    """(g) with the damping layers and the interface band around it and the prescribed
    velocities after it. Returns (kinetic energy at t^n, work of boundaries and layers J/m,
    largest squared displacement since the last neighbour build m^2)."""
    A = MCA[0]
    n = MX[1]
    x, y, vx, vy, mass, coupled = A[1], A[2], A[3], A[4], A[7], A[10]
    n_layers = ABS[0].shape[0]
    vmca = ABS[9]
    if n_layers:
        for i in range(n):
            vmca[i, 0] = vx[i]
            vmca[i, 1] = vy[i]
    b_idx, b_foot, b_alpha, b_vold = BAND
    for k in range(b_idx.shape[0]):
        b_vold[k, 0] = vx[b_idx[k]]
        b_vold[k, 1] = vy[b_idx[k]]
    ke = MK.stage_integrate(A, dt, MX[3], n)
    work = 0.0
    prescribed = MBC[7]
    if n_layers:
        vref = _vref(ABS, H, t + 0.5 * dt)
        work += damp_automata_kernel(n, x, y, vx, vy, vmca[:, 0], vmca[:, 1], mass, coupled,
                                     prescribed, ABS[0], ABS[1], ABS[2], ABS[3], ABS[4], vref,
                                     dt)
    if b_idx.shape[0]:
        work += damp_band_kernel(b_idx, b_foot, b_alpha, x, y, vx, vy, b_vold[:, 0],
                                 b_vold[:, 1], mass, prescribed, dt)
    work += mca_boundary_velocities(MBC, H, A, t + 0.5 * dt, dt)
    md2 = MK.stage_max_disp2(A, n)
    return ke, work, md2


@njit(cache=True)
def mca_elastic_energy(MCA, n_owned):
    """Pair work of the active pairs this rank owns (owner of the smaller-gid member), J/m."""
    P = MCA[1]
    pi, state, work = P[0], P[2], P[20]
    e = 0.0
    for p in range(pi.shape[0]):
        if pi[p] < n_owned and state[p] >= 0:
            e += work[p]
    return e


# --- S5: grid nodes --------------------------------------------------------------------------------
@njit(cache=True)
def coupling_forces(GRID, CPL, A):
    """Force of the coupled automata on the owned interface nodes (into fcpl, fcpl_ext)."""
    ptab = GRID[7]
    g_ptr, g_li, g_row, g_ai, g_w = CPL[9], CPL[10], CPL[11], CPL[12], CPL[13]
    fx, fy, fx_ext, fy_ext = A[26], A[27], A[19], A[20]
    for p in range(ptab.shape[0]):
        if ptab[p, L.P_NOWN] == 0:
            continue
        v = _views(GRID, p)
        lo, hi = g_ptr[p], g_ptr[p + 1]
        gather_forces_kernel(g_li[lo:hi], g_row[lo:hi], g_ai[lo:hi], g_w[lo:hi], fx, fy,
                             fx_ext, fy_ext, v[5], v[6])


@njit(cache=True)
def grid_nodes(GRID, GBC, H, CPL, ABS, t, dt_v, dt):
    """Boundary values, the coupling force, node velocities and displacements, damping
    layers, on every owned node. Returns (kinetic energy at t^n, external work), J/m."""
    ptab, pgeo = GRID[7], GRID[8]
    vel_tab, vel_hist, trac_tab, trac_hist, trac_len, part_rows, has_trac = GBC
    i_ptr, i_li, i_row, i_vold = CPL[14], CPL[15], CPL[16], CPL[17]
    n_layers = ABS[0].shape[0]
    bands, vgrid, vgrid_off = ABS[6], ABS[7], ABS[8]
    vref = _vref(ABS, H, t + 0.5 * dt)
    ke = 0.0
    work = 0.0
    for p in range(ptab.shape[0]):
        n = ptab[p, L.P_NOWN]
        if n == 0:
            continue
        nodes, zones, fext, bc_val, bc_flag, fcpl, fcpl_ext = _views(GRID, p)
        # damping layers: keep v^{n-1/2} of the rows they reach
        if n_layers:
            for b in range(bands.shape[0]):
                if bands[b, 0] != p:
                    continue
                j0, j1 = bands[b, 1], bands[b, 2]
                vo = part_view(vgrid, vgrid_off[b], 2, n + 2, j1 - j0)
                for c in range(2):
                    for i in range(n + 2):
                        for j in range(j0, j1):
                            vo[c, i, j - j0] = nodes[L.N_VX + c, i, j]
        # boundary values: tractions at t^n, prescribed velocities at t^{n+1/2}
        for e in range(part_rows[0, p], part_rows[0, p + 1]):
            bc_val[vel_tab[e, 3], vel_tab[e, 1], vel_tab[e, 2]] = \
                history_value(H, vel_hist[e], t + 0.5 * dt)
        if has_trac[p]:
            fext[...] = 0.0
            for e in range(part_rows[1, p], part_rows[1, p + 1]):
                fext[trac_tab[e, 3], trac_tab[e, 1], trac_tab[e, 2]] += \
                    history_value(H, trac_hist[e], t) * trac_len[e]
        lo, hi = i_ptr[p], i_ptr[p + 1]
        if hi > lo:
            # the coupling force is internal to the body: into the node forces, its work
            # kept out of the external work
            load_interface_nodes_kernel(i_li[lo:hi], i_row[lo:hi], fext, fcpl, fcpl_ext,
                                        nodes, not has_trac[p], i_vold[lo:hi])
        k, w = node_update_kernel(nodes, zones, fext, bc_flag, bc_val, 1, 1 + n, dt_v, dt)
        if hi > lo:
            w -= unload_interface_nodes_kernel(i_li[lo:hi], i_row[lo:hi], fext, fcpl,
                                               fcpl_ext, nodes, i_vold[lo:hi], dt_v)
        ke += k
        work += w
        if n_layers:
            h = pgeo[p, L.G_H]
            x_first = pgeo[p, L.G_X0] + ptab[p, L.P_START] * h
            for b in range(bands.shape[0]):
                if bands[b, 0] != p:
                    continue
                j0, j1 = bands[b, 1], bands[b, 2]
                vo = part_view(vgrid, vgrid_off[b], 2, n + 2, j1 - j0)
                work += damp_nodes_kernel(nodes, vo, bc_flag, 1, 1 + n, j0, j1, x_first,
                                          pgeo[p, L.G_Y0], h, ABS[0], ABS[1], ABS[2], ABS[3],
                                          ABS[4], vref, dt_v, dt)
    return ke, work


@njit(cache=True)
def grid_internal_energy(GRID):
    """Internal energy of the owned zones, J/m."""
    ptab = GRID[7]
    e = 0.0
    for p in range(ptab.shape[0]):
        n = ptab[p, L.P_NOWN]
        if n == 0:
            continue
        e += zone_energy_kernel(_views(GRID, p)[1], 1, 1 + n)
    return e


@njit(cache=True)
def halo_self(GRID):
    """Ghost node columns of the parts that wrap onto themselves (periodic, one rank)."""
    ptab = GRID[7]
    for p in range(ptab.shape[0]):
        n = ptab[p, L.P_NOWN]
        if n == 0 or ptab[p, L.P_PERIODIC] == 0 or n != ptab[p, L.P_NCOLS]:
            continue
        nodes = _views(GRID, p)[0]
        nodes[:, 0, :] = nodes[:, n, :]
        nodes[:, n + 1, :] = nodes[:, 1, :]


# --- S6: grid zones ----------------------------------------------------------------------------------
@njit(cache=True)
def grid_zones(GRID, GNUM, dt, err, report):
    """Stress update of every local zone; returns the smallest stable step (before the
    Courant factor), s. The first failing zone goes to report[R_ZONE_*] (code, part, k, j),
    the zone of the smallest step to report[R_DTMIN_*]."""
    ptab, pgeo = GRID[7], GRID[8]
    mats, gopt = GNUM
    dt_min = np.inf
    report[R_ZONE_CODE] = 0.0
    for p in range(ptab.shape[0]):
        if ptab[p, L.P_NOWN] == 0:
            continue
        v = _views(GRID, p)
        err[:] = 0
        if ptab[p, L.P_LIN_K1] > ptab[p, L.P_LIN_K0]:     # a part with linear zones
            d = part_zone_update(v[0], v[1], mats, pgeo[p, L.G_H], dt, gopt, ptab[p], err)
        else:
            d = zone_update_kernel(v[0], v[1], mats, pgeo[p, L.G_H], dt, gopt[0], gopt[1],
                                   gopt[2], err)
        if d < dt_min:
            dt_min = d
            report[R_DTMIN_P] = p
            report[R_DTMIN_K] = err[3]
            report[R_DTMIN_J] = err[4]
        if err[0] != L.ERR_NONE and report[R_ZONE_CODE] == 0.0:
            report[R_ZONE_CODE] = err[0]
            report[R_ZONE_P] = p
            report[R_ZONE_K] = err[1]
            report[R_ZONE_J] = err[2]
    return dt_min


# --- column hand-over ---------------------------------------------------------------------------
# FOL (float64 (5,)): this rank's grid strip [lo, hi) (m), the strips' first edge and the
# period of the domain (m; 0: not periodic), the hand-over hysteresis (zones)
FOL_LO, FOL_HI, FOL_X0, FOL_PERIOD, FOL_HYST = 0, 1, 2, 3, 4


@njit(cache=True)
def _strip_distance(x, lo, hi, x0, period):
    """Distance along x from x (m) to the strip [lo, hi), periodic aware (as
    Decomposition._distance), m."""
    if period <= 0.0:
        return max(lo - x, x - hi, 0.0)
    xw = x0 + np.mod(x - x0, period)
    d = max(lo - xw, xw - hi, 0.0)
    d = min(d, max(lo - (xw - period), (xw - period) - hi, 0.0))
    return min(d, max(lo - (xw + period), (xw + period) - hi, 0.0))


@njit(cache=True)
def columns_may_move(GRID, FOL):
    """Whether grid.solver.Grid.follow_positions might hand a column of this rank over
    now: a periodic part's first or last owned column (the hand-over takes columns from
    the ends only) has its centre more than the hysteresis outside this rank's strip, less
    1e-6 zone. follow_positions computes the same distance with numpy (its mean of the
    node displacements may differ in the last bits, far below 1e-6 zone) and also asks
    that the column lands on the neighbour: so the flag is never False where
    follow_positions moves one, and the steps where no rank says True can skip it."""
    nodes, ptab, pgeo, off = GRID[0], GRID[7], GRID[8], GRID[9]
    for p in range(ptab.shape[0]):
        n = ptab[p, L.P_NOWN]
        if ptab[p, L.P_PERIODIC] == 0 or n < 2:
            continue
        ny1 = ptab[p, L.P_NY] + 1
        nd = part_view(nodes, off[p, 0], L.NODE_NF, n + 2, ny1)
        h = pgeo[p, L.G_H]
        for i in (1, n):
            c = pgeo[p, L.G_X0] + (ptab[p, L.P_START] + i - 1) * h + \
                np.mean(nd[L.N_DX, i, :])
            if _strip_distance(c, FOL[FOL_LO], FOL[FOL_HI], FOL[FOL_X0],
                               FOL[FOL_PERIOD]) > (FOL[FOL_HYST] - 1e-6) * h:
                return True
    return False


# --- sensors -------------------------------------------------------------------------------------
@njit(cache=True)
def sample_sensors(GRID, SENS, A, out):
    """out (n_sensors, 4) <- v_x, v_y, stress intensity, pressure of the sensors held here,
    NaN for the others (grid sensors: node nearest and zone containing; automata sensors:
    the nearest automaton)."""
    g_tab, m_idx = SENS
    out[:] = np.nan
    vx, vy, sint, smean = A[3], A[4], A[16], A[15]
    for s in range(g_tab.shape[0]):
        p = g_tab[s, 0]
        if p >= 0:
            v = _views(GRID, p)
            sample_part_kernel(v[0], v[1], g_tab[s, 1], g_tab[s, 2], g_tab[s, 3], g_tab[s, 4],
                               out[s])
        k = m_idx[s]
        if k >= 0:
            out[s, 0] = vx[k]
            out[s, 1] = vy[k]
            out[s, 2] = sint[k]
            out[s, 3] = -smean[k]


@njit(cache=True)
def ordered_sum(keys, values):
    """Sum of values in ascending key order (stable): the one summation order of the friction
    terms whatever the rank count."""
    order = np.argsort(keys, kind="mergesort")
    s = 0.0
    for k in range(order.shape[0]):
        s += values[order[k]]
    return s


@njit(cache=True)
def segment_sums(segment, order, values, m):
    """Per segment 0..m-1, the sum of values[order[k]] over k in turn where
    segment[order[k]] is that segment (``order`` groups the segments, each in ascending key
    order: ordered_sum of every segment at once), (m,)."""
    out = np.zeros(m)
    for k in range(order.shape[0]):
        o = order[k]
        out[segment[o]] += values[o]
    return out


@njit(cache=True)
def friction_terms(FR, MCA, n_owned):
    """(keys, F_x terms, F_y terms) of the pairs across the contact (engine.friction); FR =
    (contact side of the local automata (n_local,) int8: the automata's ``contact_side``
    field, 1 above the contact surface at the start, 0 below, -1 elsewhere; number of
    automata of the job)."""
    A, P = MCA[0], MCA[1]
    return contact_terms(FR[0], FR[1], A[0], P[0], P[1], P[2], n_owned, P[8], P[9], P[10],
                         P[11], P[21], P[22], P[12])


@njit(cache=True)
def contact_terms(side, n_total, gid, pi, pj, state, n_owned, sig_ij, sig_ji, tau_ij, tau_ji,
                  nx, ny, S):
    """Per owned active pair (i < n_owned, state >= 0) whose members started on opposite
    sides of the contact surface, the force on the upper member: (key, F_x, F_y) arrays, N/m,
    key = min gid * n_total + max gid (n_total: automata of the job), so that the terms can be
    summed in one global order. side : by local index, 1 above, 0 below, -1 outside the
    contact block."""
    m = 0
    key = np.empty(pi.shape[0], dtype=np.int64)
    fx = np.empty(pi.shape[0])
    fy = np.empty(pi.shape[0])
    for k in range(pi.shape[0]):
        i = pi[k]
        if i >= n_owned or state[k] < 0:
            continue
        gi = gid[i]
        gj = gid[pj[k]]
        si = side[i]
        sj = side[pj[k]]
        if si < 0 or sj < 0 or si == sj:
            continue
        sh = 0.5 * (sig_ij[k] + sig_ji[k])
        th = 0.5 * (tau_ij[k] + tau_ji[k])
        sign = 1.0 if si == 1 else -1.0          # +F on i if i is the upper one
        key[m] = min(gi, gj) * n_total + max(gi, gj)
        fx[m] = sign * S[k] * (sh * nx[k] - th * ny[k])
        fy[m] = sign * S[k] * (sh * ny[k] + th * nx[k])
        m += 1
    return key[:m], fx[:m], fy[:m]


@njit(cache=True)
def _elastic_step(MCA, MX):
    """True if no automaton can yield and no link can break or weld: then one call,
    MK.stage_pair_stress_forces, does stages (c) (d) (f) (bitwise those of
    stage_pair_stress + stage_fracture_forces; (d') and (e) are no-ops)."""
    return not MX[2] and not MK.can_yield(MCA[3][2])


# --- one whole step and K of them (one rank) ------------------------------------------------------
@njit(cache=True)
def step_mca(GRID, CPL, MCA, MX, MBC, ABS, BAND, H, dt, t, report):
    """S0-S4 on one rank with no ghosts (all of the automata's step). Returns (kinetic energy
    of the automata at t^n less the coupled automata's share, work J/m, md2)."""
    A, P, C, M, B = MCA
    n = MX[1]
    ke_c = drive_coupled(GRID, CPL, A)
    if MX[4]:
        pair_damping(MCA, MX, dt)
    mca_boundary_forces(MBC, H, A, t)
    bad = MK.stage_kinematics_mean(A, P, C, M, B, dt, n)
    if bad >= 0 and report[R_BAD_PAIR] < 0:
        report[R_BAD_PAIR] = bad
    if _elastic_step(MCA, MX):
        MK.stage_pair_stress_forces(A, P, C, M, n)
    else:
        MK.stage_pair_stress(A, P, C, M, n)
        MK.stage_fracture_forces(A, P, C, M, dt, n, MX[2], MX[5])
    ke, work, md2 = mca_integrate(MCA, MX, MBC, ABS, BAND, H, dt, t)
    return ke - ke_c, work, md2


@njit(cache=True)
def run_block(K, clk, report, err, GRID, GNUM, GBC, H, CPL, ABS, has_mca, MCA, MX, MBC, BAND,
              SENS, FR, samples, s_t, s_step, s_dt, s_fric, erec):
    """Up to K whole steps on one rank (no ghosts; periodic seams are copied). Stops early
    after a step that needs Python (see ST_*; the status is report[R_STATUS]). Sensor samples
    go to samples (cap, n_sensors, 4), s_t, s_step, s_dt (the step that ends at the sample:
    its velocities belong to s_t - s_dt / 2), and the friction measures of each sample
    (friction force, normal force, links broken, links welded) to s_fric (cap, 4); at most
    ``cap`` samples per block. The energies of every check step go to erec (cap_e, E_NF) and
    are tested there (record_energy). Returns the number of steps taken."""
    report[R_STATUS] = ST_DONE
    report[R_BAD_PAIR] = -1.0
    report[R_NSAMPLES] = 0.0
    report[R_NENERGY] = 0.0
    cap = samples.shape[0]
    n_owned = MX[1]
    A = MCA[0]
    done = 0
    while done < K:
        if finished(clk):
            break
        dt, dt_v = next_dt(clk)
        t = clk[C_T]
        step = clk[C_STEP]
        check = step % clk[C_E_EVERY] == 0.0
        ke_m = 0.0
        ie = 0.0
        md2 = 0.0
        if has_mca:
            ke_m, w_m, md2 = step_mca(GRID, CPL, MCA, MX, MBC, ABS, BAND, H, dt, t, report)
            clk[C_WORK] += w_m
            if check:
                ie += mca_elastic_energy(MCA, n_owned)
            coupling_forces(GRID, CPL, A)
        ke_g, w_g = grid_nodes(GRID, GBC, H, CPL, ABS, t, dt_v, dt)
        clk[C_WORK] += w_g
        clk[C_KE_LAST] = ke_g + ke_m
        if check:
            ie += grid_internal_energy(GRID)
        halo_self(GRID)
        dt_local = grid_zones(GRID, GNUM, dt, err, report)
        done += 1
        collapsed = close_step(clk, dt, dt_local)
        report[R_DT_LOCAL] = dt_local
        report[R_MD2] = md2
        if report[R_ZONE_CODE] != 0.0:
            report[R_STATUS] = ST_ZONE
            break
        if report[R_BAD_PAIR] >= 0:
            report[R_STATUS] = ST_OVERLAP
            break
        if collapsed:
            report[R_STATUS] = ST_COLLAPSE
            break
        if clk[C_STEP] % clk[C_S_EVERY] == 0.0:
            k = int(report[R_NSAMPLES])
            sample_sensors(GRID, SENS, A, samples[k])
            s_t[k] = clk[C_T]
            s_step[k] = clk[C_STEP]
            s_dt[k] = clk[C_DT_PREV]
            if FR[1] > 0:
                keys, fx, fy = friction_terms(FR, MCA, n_owned)
                s_fric[k, 0] = -ordered_sum(keys, fx)
                s_fric[k, 1] = ordered_sum(keys, fy)
                s_fric[k, 2] = MX[5][0]
                s_fric[k, 3] = MX[5][1]
            report[R_NSAMPLES] = k + 1
            if k + 1 >= cap:
                report[R_STATUS] = ST_SAMPLES
                break
        if check:
            report[R_KE] = ke_g + ke_m
            report[R_IE] = ie
            if record_energy(clk, erec, report, ke_g + ke_m, ie, clk[C_WORK]):
                report[R_STATUS] = ST_ENERGY_FAILED if report[R_E_FAIL] != E_OK \
                    else ST_SAMPLES
                break
        if md2 / clk[C_MD2_LIMIT] > 1.0:
            report[R_STATUS] = ST_REBUILD
            break
        if clk[C_T] >= clk[C_STOP_TIME] * (1.0 - 1e-12) or clk[C_STEP] >= clk[C_STOP_STEP]:
            report[R_STATUS] = ST_STOP
            break
    return done


# --- the stages on several ranks: unpack + stage + pack in one call per exchange ------------------
# An exchange descriptor X = (idx, sendbuf, recvbuf, first): the local indices of the
# automata to send (all neighbours, in order), the packed buffers of the persistent messages,
# and the first ghost index (ghosts are stored contiguously after the owned automata, in
# neighbour order). Empty arrays when the rank has no neighbours.
# The staged_* calls and pack_kinematics are inlined (numba IR) into the compiled several-rank
# block, which calls each once per step: its cold compilation ~48 -> ~35 s per process, the
# same step (the staged path of the stepper calls them from Python as before).
@njit(cache=True)
def _kin_fields(A):
    return (A[1], A[2], A[3], A[4], A[6], A[5])          # x, y, vx, vy, omega, theta


@njit(cache=True)
def _dsm_fields(A):
    return (A[22], A[23])                                 # dsm, wsum


@njit(cache=True)
def _stress_fields(A):
    return (A[11], A[12], A[13], A[14], A[15], A[16], A[24], A[25])   # sxx .. smean sint rsm rM


@njit(cache=True)
def _force_fields(A):
    return (A[26], A[27])                                 # fx, fy


@njit(cache=True)
def _vel_fields(A):
    return (A[3], A[4])                                   # vx, vy


@njit(cache=True)
def _pack(fields, X):
    idx, buf = X[0], X[1]
    for c in range(len(fields)):
        f = fields[c]
        for k in range(idx.shape[0]):
            buf[k, c] = f[idx[k]]


@njit(cache=True)
def _unpack(fields, X):
    buf, first = X[2], X[3]
    for c in range(len(fields)):
        f = fields[c]
        for k in range(buf.shape[0]):
            f[first + k] = buf[k, c]


@njit(cache=True, inline="always")
def pack_kinematics(MCA, XK):
    _pack(_kin_fields(MCA[0]), XK)


@njit(cache=True, inline="always")
def staged_damping(MCA, MX, XK, XV, dt):
    """Unpack the ghosts' kinematics, pair damping, pack the damped velocities."""
    _unpack(_kin_fields(MCA[0]), XK)
    pair_damping(MCA, MX, dt)
    _pack(_vel_fields(MCA[0]), XV)


@njit(cache=True, inline="always")
def staged_kinematics(MCA, MX, MBC, H, XIN, XD, dt, t, damped):
    """Unpack the ghosts' kinematics (or damped velocities), boundary forces, stages (a)
    and (b), pack dsm and wsum. Returns the overlapping pair or -1."""
    A, P, C, M, B = MCA
    if damped:
        _unpack(_vel_fields(A), XIN)
    else:
        _unpack(_kin_fields(A), XIN)
    mca_boundary_forces(MBC, H, A, t)
    bad = MK.stage_kinematics_mean(A, P, C, M, B, dt, MX[1])
    _pack(_dsm_fields(A), XD)
    return bad


@njit(cache=True, inline="always")
def staged_pair_stress(MCA, MX, XD, XS):
    """Unpack dsm and wsum, stages (c) and (d) (and (f) in elastic steps, see
    _elastic_step), pack the stresses."""
    A, P, C, M, B = MCA
    _unpack(_dsm_fields(A), XD)
    if _elastic_step(MCA, MX):
        MK.stage_pair_stress_forces(A, P, C, M, MX[1])     # (f) done here too
    else:
        MK.stage_pair_stress(A, P, C, M, MX[1])
    _pack(_stress_fields(A), XS)


@njit(cache=True, inline="always")
def staged_finish(MCA, MX, MBC, ABS, BAND, H, XS, XF, dt, t):
    """Unpack the stresses, stages (d') (e) (f), the leapfrog with layers and boundaries,
    pack the forces. Returns (ke, work, md2) as mca_integrate."""
    A, P, C, M, B = MCA
    _unpack(_stress_fields(A), XS)
    if not _elastic_step(MCA, MX):     # else staged_pair_stress computed the forces
        MK.stage_fracture_forces(A, P, C, M, dt, MX[1], MX[2], MX[5])
    _pack(_force_fields(A), XF)
    return mca_integrate(MCA, MX, MBC, ABS, BAND, H, dt, t)


@njit(cache=True, inline="always")
def staged_nodes(GRID, GBC, H, CPL, ABS, MCA, XF, XH, t, dt_v, dt, coupled):
    """Unpack the ghosts' forces, the coupling forces, the node update, pack the ghost node
    columns. Returns (ke, work) as grid_nodes."""
    nodes, ptab, off = GRID[0], GRID[7], GRID[9]
    if coupled:
        A = MCA[0]
        _unpack(_force_fields(A), XF)
        coupling_forces(GRID, CPL, A)
    ke, work = grid_nodes(GRID, GBC, H, CPL, ABS, t, dt_v, dt)
    pack_halo(nodes, ptab, off, XH[0], XH[1])
    return ke, work


@njit(cache=True, inline="always")
def staged_zones(GRID, GNUM, XH, dt, err, report):
    """Unpack the ghost node columns (and copy the periodic seams held here), the zones."""
    nodes, ptab, off = GRID[0], GRID[7], GRID[9]
    unpack_halo(XH[3], ptab, off, XH[2], nodes)
    halo_self(GRID)
    return grid_zones(GRID, GNUM, dt, err, report)
