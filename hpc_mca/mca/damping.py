"""Pair damping of automata: viscous damping of the relative velocity of linked pairs.

For each linked pair (a, b) whose materials are both damped, the pair exchanges the impulse

    J_ab = beta dt / 4  m_ab (v_b - v_a),    m_ab = 2 m_a m_b / (m_a + m_b),
    beta = min(beta_a, beta_b)  (material key ``pair_damping``, 1/s),

+J on a, -J on b, from the velocities at the start of the step (Jacobi). Momentum is
conserved exactly, kinetic energy only decreases, and the damping is Galilean invariant
(a body sliding as a whole is untouched). On a uniform lattice it is a discrete Laplacian of
the velocity: a mode of wavenumber k is damped at ~ beta (k d)^2 / 4 for k d << 1 and at up to
~2 beta (square lattice) at the lattice cut-off. That is what the grid's artificial viscosity
does to its shortest waves, so the automata's bulk can be given the same sink for the
lattice-scale vibration a sliding contact radiates (which nothing else removes from a closed
box of automata: it stays as "heat"). Stable for beta dt <= 1 on a square lattice (2/3 on a
hexagonal one); the engine requires beta dt <= 0.5. Pairs with a coupled member are skipped
(its velocity belongs to the grid).
"""
import numpy as np

from hpc_mca.jit import njit

STABLE_BETA_DT = 0.5


@njit(cache=True)
def set_relaxed_velocity(i, vx1, vy1, vx_old, vy_old, x, y, vx, vy, mass, prescribed, dt):
    """Give automaton i the relaxed velocity (vx1, vy1) after its leapfrog update and move it
    with it, keeping the components that ``prescribed`` (n, 2) holds (a boundary sets them);
    vx_old, vy_old: its velocity before the update. Returns the work of the relaxation,
    J/m: impulse times mid-step velocity, the bookkeeping of the boundary reactions, exact for
    leapfrog. Shared by the damping layers (engine.absorbers) and the interface band
    (coupling.band)."""
    vx0 = vx[i]
    vy0 = vy[i]
    if prescribed[i, 0] != 0:
        vx1 = vx0
    if prescribed[i, 1] != 0:
        vy1 = vy0
    vx[i] = vx1
    vy[i] = vy1
    x[i] += dt * (vx1 - vx0)
    y[i] += dt * (vy1 - vy0)
    return mass[i] * ((vx1 - vx0) * 0.5 * (vx_old + vx1) + (vy1 - vy0) * 0.5 * (vy_old + vy1))


@njit(cache=True)
def pair_damping_kernel(n_owned, row_ptr, col_pair, col_side, pi, pj, state, mat, damp,
                        mass, coupled, vx, vy, dt):
    """Damp vx, vy (m/s) of owned automata 0..n_owned-1 in place; partners may be ghosts
    (their velocities must be current). Rows are sorted by partner gid, so the sum order
    does not depend on the decomposition."""
    vx0 = vx.copy()
    vy0 = vy.copy()
    for a in range(n_owned):
        if coupled[a] != 0:
            continue
        ba = damp[mat[a]]
        if ba <= 0.0:
            continue
        jx = 0.0
        jy = 0.0
        for k in range(row_ptr[a], row_ptr[a + 1]):
            p = col_pair[k]
            if state[p] != 1:
                continue
            b = pj[p] if col_side[k] == 0 else pi[p]
            if coupled[b] != 0:
                continue
            beta = min(ba, damp[mat[b]])
            if beta <= 0.0:
                continue
            c = 0.25 * beta * dt * 2.0 * mass[a] * mass[b] / (mass[a] + mass[b])
            jx += c * (vx0[b] - vx0[a])
            jy += c * (vy0[b] - vy0[a])
        vx[a] = vx0[a] + jx / mass[a]
        vy[a] = vy0[a] + jy / mass[a]


def apply_pair_damping(system, n_owned, dt):
    """Pair damping of an :class:`~hpc_mca.mca.system.MCASystem` (owned automata first)."""
    a, p, mt = system.a, system.p, system.mt
    pair_damping_kernel(n_owned, system.row_ptr, system.col_pair, system.col_side, p["i"],
                        p["j"], p["state"], a["mat"], mt.damp, a["mass"], a["coupled"],
                        a["vx"], a["vy"], dt)


def has_damping(mt):
    return bool(np.any(mt.damp > 0.0))
