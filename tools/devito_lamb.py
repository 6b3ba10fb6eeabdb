#!/usr/bin/env python
"""Lamb's problem with devito: 2D elastic velocity-stress on a staggered grid (Virieux,
second order in time, second or fourth order in space), free surface by stress imaging.
Run by tools/speed_accuracy.py with the python of a separate devito venv (its path from
``--devito-python`` or $DEVITO_PYTHON; devito is not a dependency of hpc_mca):

    $DEVITO_PYTHON tools/devito_lamb.py '{"h": 1e-3, "space_order": 4, ...}' OUT.npz

``space_order`` 2 (default): the two-point staggered differences; 4: the four-point ones,
(9/8)(f_{i+1} - f_i) - (1/24)(f_{i+2} - f_{i-1}), in the interior, and the two-point ones
for the vertical derivatives in the three rows at the free surface (jd <= 2), whose
four-point stencils would reach above the image row (a common reduced-order surface
closure; it keeps the scheme's order in the body and is stable at the same Courant
number, c_p dt / h = 0.5 < 6 / (7 sqrt 2)).

Receivers must lie on surface grid points x_l + k h (within 1e-6 h): one that does not
stops the run with an error (exit status 2) instead of being moved to the nearest point.

The parameters (JSON, SI units; see :func:`main`) are the same problem as the hpc_mca jobs
of tools/speed_accuracy.py: domain [xl, xr] x [-depth, 0], Ricker line load over
[src - h, src + h] split 1/4-1/2-1/4 over three surface points, surface receivers.
No hpc_mca import here (the devito venv has only devito, numpy, scipy).

Staggering (z down, surface z = 0, h the grid step, devito z-row jd <-> depth (jd - 1) h):
  vz, tau_xz at (x_i, z_j): vz and tau_xz lie ON the free surface (row jd = 1);
  vx at (x_{i+1/2}, z_{j+1/2}); tau_xx, tau_zz at (x_i, z_{j+1/2}).
Free surface ("image" / stress imaging, Levander 1988, in the vz-tau_xz-on-surface
arrangement): tau_xz = 0 on the surface row; the tau_zz row h/2 above the surface (jd = 0) is
the odd image of the row h/2 below, shifted by the load: (tau_zz(-h/2) + tau_zz(+h/2))/2 =
-p(x, t), so the surface vz node feels 2 (tau_zz(h/2) + p)/h over its half cell: the load is
a vertical force density 2 p/h on the surface nodes (p_i = LOAD x {1/2, 1, 1/2} x ricker on
the three nodes around the source, total force 2 h LOAD). No ghost velocity is needed. The
vertical surface velocity is sampled exactly on the surface at the velocity half steps.
The other sides are left as the grid ends (zero stress/velocity halo); the domain is sized
so that their echoes arrive after the records end, as in the hpc_mca jobs.
"""
import json
import os
import sys
import time


def fail(msg):
    """A bad parameter: one line on stderr, exit status 2."""
    print(f"devito_lamb: {msg}", file=sys.stderr)
    sys.exit(2)


def main():
    p = json.loads(sys.argv[1])
    out = sys.argv[2]
    os.environ.setdefault("DEVITO_LANGUAGE", "openmp")
    os.environ.setdefault("OMP_NUM_THREADS", str(p.get("threads", 2)))
    os.environ.setdefault("DEVITO_LOGGING", "ERROR")
    import numpy as np
    from devito import Eq, Function, Grid, Operator, TimeFunction, configuration

    configuration["log-level"] = "ERROR"
    h = float(p["h"])
    rho, cp, cs = float(p["rho"]), float(p["cp"]), float(p["cs"])
    mu = rho * cs * cs
    lam = rho * cp * cp - 2 * mu
    f0, delay, load = float(p["f0"]), float(p["delay"]), float(p["load"])
    xl, xr, depth = float(p["xl"]), float(p["xr"]), float(p["depth"])
    src = float(p["src_x"])
    end = float(p["end"])
    dt = float(p.get("courant", 0.5)) * h / cp       # stable below h/(sqrt(2) c_p)
    nt = int(np.ceil(end / dt))
    nx = int(round((xr - xl) / h)) + 1
    nz = int(round(depth / h)) + 2                   # + the image row above the surface
    grid = Grid(shape=(nx, nz), extent=((nx - 1) * h, (nz - 1) * h), dtype=np.float64)
    x, z = grid.dimensions
    t = grid.stepping_dim
    tt = grid.time_dim
    order = int(p.get("space_order", 2))
    if order not in (2, 4):
        fail(f"space_order = {order}: must be 2 or 4")
    kw = dict(grid=grid, space_order=order, time_order=1, dtype=np.float64)
    vx, vz = TimeFunction(name="vx", **kw), TimeFunction(name="vz", **kw)
    txx, tzz, txz = (TimeFunction(name=n, **kw) for n in ("txx", "tzz", "txz"))
    # load: p_i(t) = w_i s(t); s sampled at the stress levels t_n = n dt
    w = Function(name="w", dimensions=(x,), shape=(nx,), dtype=np.float64)
    q0 = (src - xl) / h
    if abs(q0 - round(q0)) > 1e-6 or not 1 <= round(q0) < nx - 1:
        fail(f"src_x = {src!r} m is not on an inner surface grid point x_l + k h "
             f"(x_l = {xl!r} m, h = {h!r} m)")
    i0 = int(round(q0))
    w.data[:] = 0.0
    w.data[i0 - 1:i0 + 2] = [0.5 * load, load, 0.5 * load]
    s = Function(name="s", dimensions=(tt,), shape=(nt + 2,), dtype=np.float64)
    tn = np.arange(nt + 2) * dt
    arg = (np.pi * f0 * (tn - delay)) ** 2
    s.data[:] = (1 - 2 * arg) * np.exp(-arg)
    recs = []
    for k, rx in enumerate(p["receivers"]):
        q = (rx - xl) / h
        if abs(q - round(q)) > 1e-6 or not 0 <= round(q) < nx:
            fail(f"receiver x = {rx!r} m is not on a surface grid point "
                     f"x_l + k h (x_l = {xl!r} m, h = {h!r} m): put receivers on the grid")
        r = Function(name=f"recv{k}", dimensions=(tt,), shape=(nt + 2,), dtype=np.float64)
        recs.append((int(round(q)), r))
    # staggered differences (times h): fwd at i + 1/2 from f_i, f_{i+1}; bwd at i - 1/2
    if order == 2:
        def fwd(f, d):
            return f.subs(d, d + 1) - f

        def bwd(f, d):
            return f - f.subs(d, d - 1)
        fwd_z, bwd_z = fwd, bwd
    else:
        c1, c2 = 9.0 / 8.0, 1.0 / 24.0

        def fwd(f, d):
            return c1 * (f.subs(d, d + 1) - f) - c2 * (f.subs(d, d + 2) - f.subs(d, d - 1))

        def bwd(f, d):
            return c1 * (f - f.subs(d, d - 1)) - c2 * (f.subs(d, d + 1) - f.subs(d, d - 2))
        # rows jd <= 2 (at the free surface): the two-point vertical differences
        m4 = Function(name="m4", dimensions=(z,), shape=(nz,), dtype=np.float64)
        m4.data[:] = 1.0
        m4.data[:3] = 0.0

        def fwd_z(f, d):
            return m4 * fwd(f, d) + (1 - m4) * (f.subs(d, d + 1) - f)

        def bwd_z(f, d):
            return m4 * bwd(f, d) + (1 - m4) * (f - f.subs(d, d - 1))
    b = dt / (rho * h)
    eqs = [
        Eq(vx.forward, vx + b * (fwd(txx, x) + fwd_z(txz, z))),
        Eq(vz.forward, vz + b * (bwd(txz, x) + bwd_z(tzz, z))),
    ]
    a = dt / h
    exx = bwd(vx.forward, x)                                          # h dvx/dx
    ezz = fwd_z(vz.forward, z)                                        # h dvz/dz
    eqs += [
        Eq(txx.forward, txx + a * ((lam + 2 * mu) * exx + lam * ezz)),
        Eq(tzz.forward, tzz + a * (lam * exx + (lam + 2 * mu) * ezz)),
        Eq(txz.forward, txz + a * mu * (bwd_z(vx.forward, z) + fwd(vz.forward, x))),
        Eq(txz[t + 1, x, 1], 0.0),                                    # free surface
        Eq(tzz[t + 1, x, 0], -tzz[t + 1, x, 1] - 2.0 * w * s[tt + 1]),  # image row
    ]
    eqs += [Eq(r[tt + 1], vz[t + 1, ix, 1]) for ix, r in recs]
    t0 = time.perf_counter()
    op = Operator(eqs)
    op.cfunction                                                      # compile now
    t1 = time.perf_counter()
    op.apply(time_m=0, time_M=nt - 1)
    t2 = time.perf_counter()
    # r[n + 1] = v^{n + 1/2}: at (n + 1/2) dt; y up: v_y = -v_z
    times = (np.arange(1, nt + 1) - 0.5) * dt
    rec = np.array([-r.data[1:nt + 1] for _, r in recs])
    np.savez(out, t=times, vy=rec, receivers=np.array(p["receivers"], float),
             wall=t2 - t1, compile=t1 - t0, points=nx * (nz - 1), steps=nt, dt=dt,
             space_order=order)


if __name__ == "__main__":
    main()
