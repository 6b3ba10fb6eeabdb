"""Linear-elastic grid zones (``model = "linear"`` on a grid block): the far field.

A region that stays linear elastic and small-strain does not need the Wilkins zone's
finite-strain machinery. A linear zone keeps its reference square (side h) for good:

* strain from the node displacements u^{n+1} with the reference gradient operator,
  du/dx = (u2 + u3 - u1 - u4) / 2h, du/dy = (u3 + u4 - u1 - u2) / 2h (corners 1..4
  counter-clockwise from the lower left), no area update, no Jaumann rotation, no yield
  (radial return), no artificial viscosity;
* stress in total form, sigma = lambda tr(eps) I + 2 G eps (plane strain; stored as the
  deviator s_xx, s_yy, s_xy, s_zz and the pressure P = -K tr(eps) like every grid zone), so
  it cannot drift;
* corner forces f_a = -sigma . B_a with the fixed B_a = dA/dx_a = (h/2)(-+1, -+1), in the
  node arrays' convention, so the node update, the boundaries, the damping layers and the
  coupling to automata and to Lagrangian zones are those of every grid zone;
* an hourglass **stiffness** H (g = sum_a Gamma_a u_a, energy 1/2 H |g|^2, Gamma =
  (1, -1, 1, -1)) tuned so that the Rayleigh wave's second-order phase error vanishes
  (H / G = a(nu) - b(nu) C^2 at dt = C h / c_p: :func:`tuned_stiffness`, coefficients from
  :mod:`hpc_mca.grid.dispersion`); with it the surface wave's phase error falls from
  -0.11 % to below 0.001 % at 51 zones per S wavelength (Courant 0.5), plane P and S waves
  lose their extra error off the grid axes (S at 45 degrees -0.13 % -> -0.02 %), and the
  stable step stays h / c_p;
* the ``[grid] hourglass`` viscosity (Flanagan-Belytschko, (kappa/4) rho c_p h) as in the
  Lagrangian zones, optional.

Range of validity (checked every step in every linear zone, at no extra cost: the kernel has
the displacement gradient in hand). Against Wilkins' hypoelastic zone with the Jaumann rate,
sigma' = C : D + W sigma - sigma W, the linear zone neglects, to second order in
g = max |du_i/dx_j| (strain and rotation together): (i) the quadratic part of the rate of
deformation, -1/2 C : sym(grad u grad u), at most 2 M g^2 in any stress component
(M = lambda + 2 G, nu >= 0), and (ii) the rotation of the stress with the material,
1/2 (W sigma - sigma W), at most 2 G g^2. So a linear zone's stress is within
3 M g^2 of the Lagrangian zone's along a deformation path: at the limit g <= GRADIENT_LIMIT
= 1e-3 that is 3e-6 M (0.85 MPa in steel), 0.3 % of the largest stress the limit admits
(M g). A zone beyond it stops the run (ERR_LINEAR_RANGE), as does one whose stress
intensity exceeds the material's yield stress (ERR_LINEAR_YIELD: a linear zone cannot
yield); the message names the zone. ``tests/test_grid_linear.py`` checks the bound (the
difference to the Wilkins zone under homogeneous deformations scales as g^2 and stays below
3 M g^2) and the stop.

A grid part (a rectangle of touching grid blocks) holds its linear zones as one rectangle,
its columns [P_LIN_K0, P_LIN_K1) and rows [P_LIN_J0, P_LIN_J1) (global zone indices of the
part, :mod:`hpc_mca.grid.layout`); :func:`part_zone_update` updates a part: the linear
rectangle with :func:`linear_zone_kernel`, the rest (up to four rectangles) with the
Wilkins kernel on views. No MPI, no I/O here.
"""
import math

import numpy as np

from hpc_mca.grid.kernels import zone_update_range
from hpc_mca.grid.layout import (
    ERR_NONE, ERR_NONFINITE, M_CP, M_G, M_K, M_RHO, M_Y0, N_DX, N_DY, N_VX, N_VY, P_LIN_J0,
    P_LIN_J1, P_LIN_K0, P_LIN_K1, P_NXZ, P_PERIODIC, P_START, Z_EINT, Z_F0, Z_MAT, Z_P,
    Z_SXX, Z_SXY, Z_SYY, Z_SZZ,
)
from hpc_mca.jit import njit

MODELS = ("lagrangian", "linear")
"""Zone models of a grid block: Wilkins' finite-strain Lagrangian zone, or this module's."""

ERR_LINEAR_RANGE = 3
"""Error code: a linear zone's displacement gradient exceeds GRADIENT_LIMIT."""
ERR_LINEAR_YIELD = 4
"""Error code: a linear zone's stress intensity exceeds the yield stress."""

GRADIENT_LIMIT = 1.0e-3
"""Largest |du_i/dx_j| (strain or rotation) a linear zone accepts (see the module text)."""

# H / G = a(nu) - b(nu) C^2, from hpc_mca.grid.dispersion.tuned_coefficients
# (tuned_coefficients(nu) gives each row; tests/test_grid_linear.py rechecks nu = 0.3);
# linear interpolation in nu.
_TUNED = np.array([
    (-0.9500, 0.19457, 0.02644),
    (-0.4500, 0.27291, 0.04802),
    (+0.0000, 0.4220, 0.0881),
    (+0.2000, 0.5408, 0.1036),
    (+0.3000, 0.6189, 0.0991),
    (+0.4000, 0.7116, 0.0724),
    (+0.4900, 0.8082, 0.0104),
])
_NU, _A, _B = _TUNED[:, 0].copy(), _TUNED[:, 1].copy(), _TUNED[:, 2].copy()


@njit(cache=True)
def tuned_stiffness(g, bulk, courant):
    """Hourglass stiffness H (Pa) of a linear zone of shear modulus g and bulk modulus bulk
    (plane strain, Pa) stepped at dt = courant h / c_p: H = g (a(nu) - b(nu) courant^2)."""
    nu = (3.0 * bulk - 2.0 * g) / (2.0 * (3.0 * bulk + g))
    return g * (np.interp(nu, _NU, _A) - np.interp(nu, _NU, _B) * courant * courant)


@njit(cache=True)
def linear_zone_kernel(nodes, zones, mats, h, dt, kappa, k0, k1, j0, j1, err):
    """Update the linear zones k0 <= k < k1, j0 <= j < j1 (local indices) to t^{n+1}.

    nodes : (NODE_NF, nnl, ny+1), displacements at t^{n+1}, velocities at t^{n+1/2}.
    zones : (ZONE_NW, nnl-1, ny), stress, internal energy and corner forces written.
    mats : material table; h : zone size (m); dt : step t^n -> t^{n+1} (s); kappa : the
    hourglass viscosity coefficient. err : int64 (5,), as for the Wilkins kernel: (code, k,
    j) of the first bad zone (ERR_LINEAR_RANGE, ERR_LINEAR_YIELD, ERR_NONFINITE), and
    err[3], err[4] the zone of the smallest stable step.

    Returns the smallest stable step h / c_p over the zones (s), +inf if none is active.
    Internal energy: the work of the mid-step stress, sigma(u^{n+1/2}) : eps(u^{n+1} - u^n),
    plus the hourglass stiffness's and viscosity's, so that with the leapfrog kinetic energy
    it is the energy the scheme conserves.
    """
    nm = mats.shape[0]
    lam_m = np.empty(nm)
    g_m = np.empty(nm)
    k_m = np.empty(nm)
    hs_m = np.empty(nm)
    hv_m = np.empty(nm)
    y2_m = np.empty(nm)
    dt_m = np.empty(nm)
    for m in range(nm):
        g = mats[m, M_G]
        bulk = mats[m, M_K]
        cp = mats[m, M_CP]
        g_m[m] = g
        k_m[m] = bulk
        lam_m[m] = bulk - 2.0 * g / 3.0
        hs_m[m] = tuned_stiffness(g, bulk, dt * cp / h)
        hv_m[m] = 0.25 * kappa * mats[m, M_RHO] * cp * h
        y2_m[m] = mats[m, M_Y0] * mats[m, M_Y0]
        dt_m[m] = h / cp
    inv2h = 0.5 / h
    hh = 0.5 * h
    area = h * h
    half_dt = 0.5 * dt
    dt_min = np.inf
    for k in range(k0, k1):
        for j in range(j0, j1):
            mf = zones[Z_MAT, k, j]
            if mf < 0.0:
                continue
            mi = int(mf)
            lam = lam_m[mi]
            g = g_m[mi]
            ux1 = nodes[N_DX, k, j]
            uy1 = nodes[N_DY, k, j]
            ux2 = nodes[N_DX, k + 1, j]
            uy2 = nodes[N_DY, k + 1, j]
            ux3 = nodes[N_DX, k + 1, j + 1]
            uy3 = nodes[N_DY, k + 1, j + 1]
            ux4 = nodes[N_DX, k, j + 1]
            uy4 = nodes[N_DY, k, j + 1]
            vx1 = nodes[N_VX, k, j]
            vy1 = nodes[N_VY, k, j]
            vx2 = nodes[N_VX, k + 1, j]
            vy2 = nodes[N_VY, k + 1, j]
            vx3 = nodes[N_VX, k + 1, j + 1]
            vy3 = nodes[N_VY, k + 1, j + 1]
            vx4 = nodes[N_VX, k, j + 1]
            vy4 = nodes[N_VY, k, j + 1]
            # displacement gradient at t^{n+1} and velocity gradient at t^{n+1/2}
            dudx = (ux2 + ux3 - ux1 - ux4) * inv2h
            dudy = (ux3 + ux4 - ux1 - ux2) * inv2h
            dvdx = (uy2 + uy3 - uy1 - uy4) * inv2h
            dvdy = (uy3 + uy4 - uy1 - uy2) * inv2h
            rxx = (vx2 + vx3 - vx1 - vx4) * inv2h
            rxy = (vx3 + vx4 - vx1 - vx2) * inv2h
            ryx = (vy2 + vy3 - vy1 - vy4) * inv2h
            ryy = (vy3 + vy4 - vy1 - vy2) * inv2h
            tr = dudx + dvdy
            txx = lam * tr + 2.0 * g * dudx
            tyy = lam * tr + 2.0 * g * dvdy
            txy = g * (dudy + dvdx)
            rtr = rxx + ryy
            rgam = rxy + ryx
            # work of the mid-step stress sigma(u^{n+1} - dt/2 v^{n+1/2})
            power = ((txx - half_dt * (lam * rtr + 2.0 * g * rxx)) * rxx
                     + (tyy - half_dt * (lam * rtr + 2.0 * g * ryy)) * ryy
                     + (txy - half_dt * g * rgam) * rgam) * area
            # hourglass: stiffness on g = Gamma . u, viscosity on Gamma . v
            gx = ux1 - ux2 + ux3 - ux4
            gy = uy1 - uy2 + uy3 - uy4
            rgx = vx1 - vx2 + vx3 - vx4
            rgy = vy1 - vy2 + vy3 - vy4
            hs = hs_m[mi]
            hv = hv_m[mi]
            power += hs * ((gx - half_dt * rgx) * rgx + (gy - half_dt * rgy) * rgy)
            power += hv * (rgx * rgx + rgy * rgy)
            hfx = hs * gx + hv * rgx
            hfy = hs * gy + hv * rgy
            third = tr / 3.0
            sxx = 2.0 * g * (dudx - third)
            syy = 2.0 * g * (dvdy - third)
            szz = -2.0 * g * third
            e_int = zones[Z_EINT, k, j] + power * dt
            zones[Z_SXX, k, j] = sxx
            zones[Z_SYY, k, j] = syy
            zones[Z_SXY, k, j] = txy
            zones[Z_SZZ, k, j] = szz
            zones[Z_P, k, j] = -k_m[mi] * tr
            zones[Z_EINT, k, j] = e_int
            # corner forces -sigma . B_a, B = (h/2) (-1,-1), (1,-1), (1,1), (-1,1)
            zones[Z_F0 + 0, k, j] = hh * (txx + txy) - hfx
            zones[Z_F0 + 1, k, j] = hh * (txy + tyy) - hfy
            zones[Z_F0 + 2, k, j] = -hh * (txx - txy) + hfx
            zones[Z_F0 + 3, k, j] = -hh * (txy - tyy) + hfy
            zones[Z_F0 + 4, k, j] = -hh * (txx + txy) - hfx
            zones[Z_F0 + 5, k, j] = -hh * (txy + tyy) - hfy
            zones[Z_F0 + 6, k, j] = hh * (txx - txy) + hfx
            zones[Z_F0 + 7, k, j] = hh * (txy - tyy) + hfy
            # range of validity: small strain and rotation, elastic
            gmax = max(max(abs(dudx), abs(dudy)), max(abs(dvdx), abs(dvdy)))
            if err[0] == ERR_NONE:
                code = ERR_NONE
                if not (gmax == gmax and e_int == e_int):
                    code = ERR_NONFINITE
                elif gmax > GRADIENT_LIMIT:
                    code = ERR_LINEAR_RANGE
                elif 1.5 * (sxx * sxx + syy * syy + szz * szz) + 3.0 * txy * txy > y2_m[mi]:
                    code = ERR_LINEAR_YIELD
                if code != ERR_NONE:
                    err[0] = code
                    err[1] = k
                    err[2] = j
            if dt_m[mi] < dt_min:
                dt_min = dt_m[mi]
                err[3] = k
                err[4] = j
    return dt_min


@njit(cache=True)
def local_linear_rect(prow, nzl, ny):
    """(k0, k1, j0, j1): the part's linear zones in local zone indices (k1 <= k0: none).

    prow : the part's row of the part table (layout.P_*); nzl : local zone columns;
    the local zone k is the global column P_START - 1 + k of the part."""
    j0 = max(prow[P_LIN_J0], 0)
    j1 = min(prow[P_LIN_J1], ny)
    if prow[P_LIN_K1] <= prow[P_LIN_K0] or j1 <= j0:
        return 0, 0, 0, 0
    if prow[P_PERIODIC] != 0:          # a periodic part's linear zones span its width
        return 0, nzl, j0, j1
    first = prow[P_START] - 1
    k0 = max(prow[P_LIN_K0] - first, 0)
    k1 = min(prow[P_LIN_K1] - first, nzl)
    if k1 <= k0:
        return 0, 0, 0, 0
    return k0, k1, j0, j1


@njit(cache=True)
def _lagrangian_rect(nodes, zones, mats, h, dt, gopt, a, b, c, d, err, sub, dt_min):
    """Wilkins update of the zones [a, b) x [c, d); merges its error and stable step into
    err and returns the new smallest step."""
    if b <= a or d <= c:
        return dt_min
    sub[:] = 0
    dd = zone_update_range(nodes, zones, mats, h, dt, gopt[0], gopt[1], gopt[2], sub, a, b,
                           c, d)
    if sub[0] != ERR_NONE and err[0] == ERR_NONE:
        err[0] = sub[0]
        err[1] = sub[1]
        err[2] = sub[2]
    if dd < dt_min:
        dt_min = dd
        err[3] = sub[3]
        err[4] = sub[4]
    return dt_min


@njit(cache=True)
def part_zone_update(nodes, zones, mats, h, dt, gopt, prow, err):
    """Stress update of every local zone of a part with linear zones (engine.stages
    grid_zones calls it instead of the Wilkins kernel when the part has any): the linear
    rectangle with :func:`linear_zone_kernel`, the Lagrangian rest - the full-height strips
    left and right of it and the pieces below and above it - with the Wilkins kernel.
    Same arguments, error array and return value as the Wilkins kernel; gopt = (C_Q, C_L,
    kappa)."""
    nzl, ny = zones.shape[1], zones.shape[2]
    k0, k1, j0, j1 = local_linear_rect(prow, nzl, ny)
    err[:] = 0
    sub = np.zeros(5, dtype=np.int64)
    if k1 <= k0:
        return _lagrangian_rect(nodes, zones, mats, h, dt, gopt, 0, nzl, 0, ny, err, sub,
                                np.inf)
    dt_min = _lagrangian_rect(nodes, zones, mats, h, dt, gopt, 0, k0, 0, ny, err, sub, np.inf)
    dt_min = _lagrangian_rect(nodes, zones, mats, h, dt, gopt, k0, k1, 0, j0, err, sub, dt_min)
    sub[:] = 0
    dl = linear_zone_kernel(nodes, zones, mats, h, dt, gopt[2], k0, k1, j0, j1, sub)
    if sub[0] != ERR_NONE and err[0] == ERR_NONE:
        err[0] = sub[0]
        err[1] = sub[1]
        err[2] = sub[2]
    if dl < dt_min:
        dt_min = dl
        err[3] = sub[3]
        err[4] = sub[4]
    dt_min = _lagrangian_rect(nodes, zones, mats, h, dt, gopt, k0, k1, j1, ny, err, sub, dt_min)
    dt_min = _lagrangian_rect(nodes, zones, mats, h, dt, gopt, k1, nzl, 0, ny, err, sub, dt_min)
    return dt_min


def error_text(code):
    """What a linear-zone error code means, for the run's stop message (None: not ours)."""
    if code == ERR_LINEAR_RANGE:
        return (f"linear zone beyond its small-strain range (|du_i/dx_j| > "
                f"{GRADIENT_LIMIT:g}, strain or rotation)")
    if code == ERR_LINEAR_YIELD:
        return "linear zone above the yield stress (a linear zone cannot yield)"
    return None
