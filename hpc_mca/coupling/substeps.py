"""Sub-cycled automata at a grid interface (``[mca] substeps = N``): the interface nodes take
the automata's sub-steps (impulse multiple time stepping, r-RESPA).

One grid step dt = N dts (docs/theory.md#the-coupled-step set the problem; this is our scheme):

* the grid's force on an interface node at t^n, F_g (the corner forces of its zones at
  sigma^n and the grid tractions at t^n), acts as one impulse dt_v F_g at t^n, exactly as on
  every other grid node;
* the automata take N sub-steps of dts. At sub-step k the force of the coupled automata on
  the node, F_m^k = sum_c w_c F_c (t^n + k dts) (gathered in gid order, tractions on the
  coupled automata included), acts on the node (mass M = 1/4 sum m_zone + sum w m_c) as the
  impulse dts F_m^k at that instant, while its reaction acts on the free automata in the
  same sub-step; the node then drifts dts with its new velocity, and the coupled automata
  follow it (the one on the node, those between two nodes by linear interpolation);
* the grid zones are updated with the node's mean velocity over the step,
  (X^{n+1} - X^n)/dt, which is what its displacement did. The node's own velocity at the
  end of the step (of its last drift) is the state the next step continues from; the
  coupled automaton on the node keeps it (its vx, vy), so it is checkpointed, migrates
  with the automaton and a restart continues bitwise.

So every impulse of the automata reaches the grid at the time it acts, and the automata see
the interface node respond to them with its mass within the grid step. The previous
scheme (the coupled automata moved with V^{n-1/2} through the step, the grid got the mean
of the sub-step forces) delayed the automata's force on the grid by (N - 1)/(2N) dt, which
tripled the interface reflection, gained 1e-3 of the energy per crossing that did not come
back, and was unstable from white noise already at the default Courant factor
(tests/test_substeps.py takes it apart cause by cause).

This module holds the tables (built from the coupling table and the local arrays, cached
until either changes) and the compiled loops; :meth:`hpc_mca.engine.stepper.Stepper.
_mca_substeps` runs the sub-steps and the exchanges between them. Nothing here calls MPI.
"""
import numpy as np

from hpc_mca.coupling.interface import CouplingError
from hpc_mca.engine.histories import history_value
from hpc_mca.engine.stages import mca_elastic_energy, step_mca
from hpc_mca.grid import layout as L
from hpc_mca.jit import njit


class SubstepTables:
    """Index tables of the sub-stepped interface of one rank.

    Interface nodes (the owned ones, in the order of the coupling bundle's i_* tables):
    ``q_part, q_li, q_row`` (part, local column, row), ``q_auto`` (local index of the coupled
    automaton on the node, owned), ``q_ptr`` (nq + 1) first entry of each node's force
    gather in the bundle's g_ai / g_w, ``q_presc`` (nq, 2) int8 prescribed velocity
    components, ``q_vhist`` (nq, 2) their history ids, ``trac`` (node, component, history,
    length) rows of the grid tractions on the nodes.
    Coupled automata between two nodes (owned, xi > 0): ``f_ai``, ``f_la``, ``f_ra`` (local
    index of the automata on their left and right node, owned or ghost), ``f_xi``,
    ``f_sx`` (m: the right node's reference x seen from this automaton minus that of the
    automaton on it, a period across a periodic seam).
    """

    def __init__(self, coupling, solver, mca, gbc):
        t = coupling.t
        cpl = coupling.bundle(solver, mca)
        a = mca.sys.a
        n_own = mca.n_owned
        gids = a["gid"]
        geoms = coupling.geoms
        # local index of the gids the tables need (the coupled automata, owned or ghost)
        want = np.flatnonzero(a["coupled"] != 0)
        local = dict(zip(gids[want].tolist(), want.tolist()))
        on_node = {}
        for g, p, lc, lr, xi in zip(t["gid"].tolist(), t["part"].tolist(), t["lc"].tolist(),
                                    t["lr"].tolist(), t["xi"].tolist()):
            if xi == 0.0:
                on_node.setdefault((p, int(geoms[p].wrap(lc)), lr), g)
        i_ptr, i_li, i_row = cpl[14], cpl[15], cpl[16]
        g_ptr, g_li, g_row = cpl[9], cpl[10], cpl[11]
        q_part, q_li, q_row, q_auto, q_ptr = [], [], [], [], [0]
        for p, gpart in enumerate(solver.parts):
            e = int(g_ptr[p])
            for k in range(int(i_ptr[p]), int(i_ptr[p + 1])):
                li, row = int(i_li[k]), int(i_row[k])
                col = int(gpart.local_to_global_col(li))
                g = on_node.get((p, col, row))
                ai = local.get(g, -1) if g is not None else -1
                if ai < 0 or ai >= n_own:
                    raise CouplingError(
                        f"mca.substeps: interface node (i={col}, j={row}) of grid part {p} "
                        "has no coupled automaton on it on its rank (needed to carry its "
                        "velocity between steps)")
                q_part.append(p)
                q_li.append(li)
                q_row.append(row)
                q_auto.append(ai)
                while e < int(g_ptr[p + 1]) and (int(g_li[e]), int(g_row[e])) == (li, row):
                    e += 1
                q_ptr.append(e)
        ints = np.int64
        self.q_part = np.array(q_part, ints)
        self.q_li = np.array(q_li, ints)
        self.q_row = np.array(q_row, ints)
        self.q_auto = np.array(q_auto, ints)
        self.q_ptr = np.array(q_ptr, ints)
        self.g_ai = cpl[12]
        self.g_w = cpl[13]
        nq = len(q_auto)
        # prescribed velocities and tractions of the grid on the interface nodes
        where = {(p, li, r): k for k, (p, li, r) in enumerate(zip(q_part, q_li, q_row))}
        vel_tab, vel_hist, trac_tab, trac_hist, trac_len = gbc[:5]
        self.q_presc = np.zeros((nq, 2), np.int8)
        self.q_vhist = np.full((nq, 2), -1, ints)
        for row, hid in zip(vel_tab.tolist(), vel_hist.tolist()):
            k = where.get((row[0], row[1], row[2]))
            if k is not None:
                self.q_presc[k, row[3]] = 1
                self.q_vhist[k, row[3]] = hid
        tr = [(where[(r[0], r[1], r[2])], r[3], hid, ln)
              for r, hid, ln in zip(trac_tab.tolist(), trac_hist.tolist(), trac_len.tolist())
              if (r[0], r[1], r[2]) in where]
        self.t_node = np.array([x[0] for x in tr], ints)
        self.t_comp = np.array([x[1] for x in tr], ints)
        self.t_hist = np.array([x[2] for x in tr], ints)
        self.t_len = np.array([x[3] for x in tr], np.float64)
        # coupled automata between two nodes
        d_ptr, d_ai, d_lli, d_lr, d_lc, d_rli, d_rr, d_rc, d_xi = cpl[:9]
        f_ai, f_la, f_ra, f_xi, f_sx = [], [], [], [], []
        for p in range(len(solver.parts)):
            g = geoms[p]
            for k in range(int(d_ptr[p]), int(d_ptr[p + 1])):
                if d_xi[k] == 0.0:
                    continue
                lcol, rcol = int(g.wrap(int(d_lc[k]))), int(g.wrap(int(d_rc[k])))
                la = local.get(on_node.get((p, lcol, int(d_lr[k]))), -1)
                ra = local.get(on_node.get((p, rcol, int(d_rr[k]))), -1)
                if la < 0 or ra < 0:
                    raise CouplingError(
                        f"mca.substeps: coupled automaton {int(gids[d_ai[k]])} does not hold "
                        "the automata on its two interface nodes (ghost layer too thin)")
                f_ai.append(int(d_ai[k]))
                f_la.append(la)
                f_ra.append(ra)
                f_xi.append(float(d_xi[k]))
                f_sx.append((int(d_rc[k]) - rcol) * g.h if g.periodic else 0.0)
        self.f_ai = np.array(f_ai, ints)
        self.f_la = np.array(f_la, ints)
        self.f_ra = np.array(f_ra, ints)
        self.f_xi = np.array(f_xi, np.float64)
        self.f_sx = np.array(f_sx, np.float64)
        self.coupled_owned = np.flatnonzero(a["coupled"][:n_own] != 0).astype(ints)
        self.by_part = [(p, np.flatnonzero(self.q_part == p)) for p in range(len(solver.parts))
                        if np.any(self.q_part == p)]

    @property
    def n_nodes(self):
        return len(self.q_auto)


# --------------------------------------------------------------------------------------------
# compiled loops
# --------------------------------------------------------------------------------------------
@njit(cache=True)
def grid_node_forces(nodes, zones, li, row, out):
    """out[k] = force of the zones around node (li[k], row[k]) at t^n (their corner forces),
    N/m, gathered in the order of grid.kernels.node_update_kernel."""
    nzl, ny = zones.shape[1], zones.shape[2]
    for k in range(li.shape[0]):
        i = li[k]
        j = row[k]
        fx = 0.0
        fy = 0.0
        if j - 1 >= 0:
            if i - 1 >= 0 and zones[L.Z_MAT, i - 1, j - 1] >= 0.0:
                fx += zones[L.Z_F0 + 4, i - 1, j - 1]
                fy += zones[L.Z_F0 + 5, i - 1, j - 1]
            if i < nzl and zones[L.Z_MAT, i, j - 1] >= 0.0:
                fx += zones[L.Z_F0 + 6, i, j - 1]
                fy += zones[L.Z_F0 + 7, i, j - 1]
        if j < ny:
            if i - 1 >= 0 and zones[L.Z_MAT, i - 1, j] >= 0.0:
                fx += zones[L.Z_F0 + 2, i - 1, j]
                fy += zones[L.Z_F0 + 3, i - 1, j]
            if i < nzl and zones[L.Z_MAT, i, j] >= 0.0:
                fx += zones[L.Z_F0 + 0, i, j]
                fy += zones[L.Z_F0 + 1, i, j]
        out[k, 0] = fx
        out[k, 1] = fy


@njit(cache=True)
def node_tractions(H, t_node, t_comp, t_hist, t_len, t, out):
    """out[node, comp] += the grid tractions at time t (s) on the interface nodes, N/m (in the
    order of the boundary table, as engine.stages.grid_nodes sums them)."""
    for e in range(t_node.shape[0]):
        out[t_node[e], t_comp[e]] += history_value(H, t_hist[e], t) * t_len[e]


@njit(cache=True)
def gather_node_forces(q_ptr, g_ai, g_w, fx, fy, out):
    """out[q] = sum of w F over the coupled automata attached to interface node q, in the
    order of the entries (node, gid), N/m."""
    for q in range(q_ptr.shape[0] - 1):
        sx = 0.0
        sy = 0.0
        for e in range(q_ptr[q], q_ptr[q + 1]):
            i = g_ai[e]
            sx += g_w[e] * fx[i]
            sy += g_w[e] * fy[i]
        out[q, 0] = sx
        out[q, 1] = sy


@njit(cache=True)
def kick_nodes(q_auto, mass, f_slow, dt_slow, f_fast, dt_fast, presc, v_bc, x, y, vx, vy):
    """Velocity of interface node q (held by its on-node automaton q_auto[q]) after the
    impulses dt_slow f_slow + dt_fast f_fast (mass[q], kg/m); prescribed components take
    v_bc. The automaton has already moved by dt_fast times its old velocity (the sub-step's
    kinematic advance of coupled automata), so it moves by the velocity change as well."""
    for q in range(q_auto.shape[0]):
        i = q_auto[q]
        m = mass[q]
        for c in range(2):
            v0 = vx[i] if c == 0 else vy[i]
            if presc[q, c] != 0:
                v1 = v_bc[q, c]
            else:
                v1 = v0 + (dt_slow * f_slow[q, c] + dt_fast * f_fast[q, c]) / m
            if c == 0:
                vx[i] = v1
                x[i] += dt_fast * (v1 - v0)
            else:
                vy[i] = v1
                y[i] += dt_fast * (v1 - v0)


@njit(cache=True)
def interpolate_between_nodes(f_ai, f_la, f_ra, f_xi, f_sx, x, y, vx, vy):
    """Coupled automata between two interface nodes: position and velocity by linear
    interpolation between the automata on the nodes (f_sx: period shift of the right one)."""
    for k in range(f_ai.shape[0]):
        i = f_ai[k]
        a = f_la[k]
        b = f_ra[k]
        xi = f_xi[k]
        w = 1.0 - xi
        x[i] = w * x[a] + xi * (x[b] + f_sx[k])
        y[i] = w * y[a] + xi * y[b]
        vx[i] = w * vx[a] + xi * vx[b]
        vy[i] = w * vy[a] + xi * vy[b]


@njit(cache=True)
def take(idx, fx, fy, out):
    """out[k] = (fx, fy)[idx[k]]."""
    for k in range(idx.shape[0]):
        out[k, 0] = fx[idx[k]]
        out[k, 1] = fy[idx[k]]


@njit(cache=True)
def load_work(idx, f_load, v_before, vx, vy, dts):
    """Work of the loads f_load (n, 2) on the automata idx over their sub-step, J/m:
    dts f . (v_before + v_after)/2, v_after their present velocities (the leapfrog work of
    an impulse); v_before <- v_after for the next sub-step."""
    w = 0.0
    for k in range(idx.shape[0]):
        i = idx[k]
        w += dts * (f_load[k, 0] * 0.5 * (v_before[k, 0] + vx[i])
                    + f_load[k, 1] * 0.5 * (v_before[k, 1] + vy[i]))
        v_before[k, 0] = vx[i]
        v_before[k, 1] = vy[i]
    return w


@njit(cache=True)
def coupled_kinetic_energy(idx, mass, vx, vy):
    """1/2 sum m V^2 of the automata idx (the coupled ones: their nodes hold it), J/m, with
    the arithmetic of mca.kernels.integrate_kernel."""
    ke = 0.0
    for k in range(idx.shape[0]):
        i = idx[k]
        ke += 0.5 * mass[i] * (vx[i] * vx[i] + vy[i] * vy[i])
    return ke


@njit(cache=True)
def returned_forces(q_auto, q_ptr, g_ai, g_w, mass, v_grid, f_grid, x_end, x_start, dt,
                    dt_v, fx, fy):
    """Forces the coupled automata return to the grid after the sub-steps: the automaton on
    node q gets what makes the node's leapfrog update give its mean velocity over the step,
    v = (x_end - x_start)/dt (the other automata attached to it, already holding their
    external force only, count with their weights); v_grid : the node's stored velocity,
    f_grid : its zone forces and tractions at t^n."""
    for q in range(q_auto.shape[0]):
        i = q_auto[q]
        for c in range(2):
            vbar = (x_end[q, c] - x_start[q, c]) / dt
            total = mass[q] * (vbar - v_grid[q, c]) / dt_v - f_grid[q, c]
            other = 0.0
            for e in range(q_ptr[q], q_ptr[q + 1]):
                j = g_ai[e]
                if j != i:
                    other += g_w[e] * (fx[j] if c == 0 else fy[j])
            if c == 0:
                fx[i] = total - other
            else:
                fy[i] = total - other


@njit(cache=True)
def run_substeps(s0, n_sub, dts, t, dt_v, check, md2_limit, GRID, CPL0, MCA, MX, MBC, ABS,
                 BAND, H, report, q_auto, q_ptr, g_ai, g_w, q_presc, f_ai, f_la, f_ra, f_xi,
                 f_sx, coupled_owned, mass, f_grid, v_bc, f_fast, v_before, f_load, v_kick,
                 out):
    """Sub-steps s0 .. n_sub - 1 of one grid step on one rank (no ghosts), compiled: the
    loop of Stepper._mca_substeps without its exchanges, the automata's stages being
    engine.stages.step_mca with an empty coupling table (CPL0: it drives nothing). Returns
    the sub-step to continue from (n_sub when done; earlier when the neighbour lists went
    stale: Python redistributes first). v_before, f_load (n_coupled, 2): the coupled
    automata's velocities before the last kick and their loads then; v_kick (nq, 2) gets
    the nodes' velocities after the kick at t^n. out: [kinetic energy at t^n of the free
    automata, work (added), md2, elastic energy at t^n (check steps), work of the loads on
    the coupled automata (added)]."""
    A = MCA[0]
    x, y, vx, vy, am = A[1], A[2], A[3], A[4], A[7]
    fx_ext, fy_ext, fx, fy = A[19], A[20], A[26], A[27]
    for s in range(s0, n_sub):
        interpolate_between_nodes(f_ai, f_la, f_ra, f_xi, f_sx, x, y, vx, vy)
        if s > 0:
            out[4] += load_work(coupled_owned, f_load, v_before, vx, vy, dts)
        else:
            take(coupled_owned, vx, vy, v_before)
        ke_c = coupled_kinetic_energy(coupled_owned, am, vx, vy) if s == 0 else 0.0
        ke, w, md2 = step_mca(GRID, CPL0, MCA, MX, MBC, ABS, BAND, H, dts, t + s * dts,
                              report)
        out[1] += w
        out[2] = md2
        if s == 0:
            out[0] = ke - ke_c
            if check:
                out[3] = mca_elastic_energy(MCA, MX[1])
        take(coupled_owned, fx_ext, fy_ext, f_load)
        gather_node_forces(q_ptr, g_ai, g_w, fx, fy, f_fast)
        kick_nodes(q_auto, mass, f_grid, dt_v if s == 0 else 0.0, f_fast, dts, q_presc, v_bc,
                   x, y, vx, vy)
        if s == 0:
            take(q_auto, vx, vy, v_kick)
        if s < n_sub - 1 and md2 / md2_limit > 1.0:
            return s + 1
    interpolate_between_nodes(f_ai, f_la, f_ra, f_xi, f_sx, x, y, vx, vy)
    out[4] += load_work(coupled_owned, f_load, v_before, vx, vy, dts)
    return n_sub


def node_state(solver, tabs):
    """(mass (nq,), velocity (nq, 2)) of the interface nodes from the grid arrays."""
    mass = np.empty(tabs.n_nodes)
    vel = np.empty((tabs.n_nodes, 2))
    for p, sel in tabs.by_part:
        nodes = solver.parts[p].nodes
        li, r = tabs.q_li[sel], tabs.q_row[sel]
        mass[sel] = nodes[L.N_MASS, li, r]
        vel[sel, 0] = nodes[L.N_VX, li, r]
        vel[sel, 1] = nodes[L.N_VY, li, r]
    return mass, vel


def grid_forces(solver, tabs, H, t):
    """((nq, 2) force of the grid on the interface nodes at t^n: zone corner forces plus the
    grid tractions at t (s); (nq, 2) those tractions alone), N/m."""
    out = np.zeros((tabs.n_nodes, 2))
    for p, sel in tabs.by_part:
        part = solver.parts[p]
        f = np.zeros((len(sel), 2))
        grid_node_forces(part.nodes, part.zones, tabs.q_li[sel], tabs.q_row[sel], f)
        out[sel] = f
    trac = np.zeros((tabs.n_nodes, 2))
    node_tractions(H, tabs.t_node, tabs.t_comp, tabs.t_hist, tabs.t_len, t, trac)
    return out + trac, trac


def prescribed_values(tabs, H, t_half):
    """(nq, 2) prescribed velocities of the interface nodes at t^{n+1/2} (0 where free)."""
    out = np.zeros((tabs.n_nodes, 2))
    for q, c in zip(*np.nonzero(tabs.q_presc)):
        out[q, c] = history_value(H, tabs.q_vhist[q, c], t_half)
    return out
