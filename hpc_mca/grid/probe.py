"""Point sensors in grid parts: which node and zone a sensor reads (engine.sensors maps them).

A sensor is fixed to the material (Lagrangian): it reads the velocity of the node nearest
to its reference position and the stress of the zone containing it. Quantities:
v_x, v_y (m/s), stress intensity (von Mises equivalent, Pa) and pressure P = -sigma_mean
(Pa, without artificial viscosity).
"""
import math

import numpy as np

from hpc_mca.grid import layout as L

QUANTITIES = ("vx", "vy", "stress_intensity", "pressure")


def locate(geoms, x, y):
    """(part index, node column, node row, zone column, zone row) of a point, or None."""
    for g in geoms:
        h = g.h
        tol = 1e-9 * h
        if not (g.x0 - tol <= x <= g.x0 + g.nxz * h + tol and
                g.y0 - tol <= y <= g.y0 + g.ny * h + tol):
            continue
        fi = (x - g.x0) / h
        fj = (y - g.y0) / h
        i = int(round(fi))
        j = int(round(fj))
        k = min(max(int(math.floor(fi)), 0), g.nxz - 1)
        l = min(max(int(math.floor(fj)), 0), g.ny - 1)
        if g.material_at(k, l) < 0:
            continue
        return g.index, g.wrap(i), j, k, l
    return None


def stress_intensity(sxx, syy, szz, sxy):
    """von Mises equivalent of a plane-strain stress (any common shape), Pa."""
    return np.sqrt(0.5 * ((sxx - syy) ** 2 + (syy - szz) ** 2 + (szz - sxx) ** 2)
                   + 3.0 * sxy ** 2)
