#!/usr/bin/env python
"""Lamb's problem with devito: 2D elastic velocity-stress on a staggered grid (Virieux,
second order in space and time), free surface by stress imaging. Run by
tools/speed_accuracy.py with the python of a separate devito venv (/work/venv-devito):

    /work/venv-devito/bin/python tools/devito_lamb.py '{"h": 1e-3, ...}' OUT.npz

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
    kw = dict(grid=grid, space_order=2, time_order=1, dtype=np.float64)
    vx, vz = TimeFunction(name="vx", **kw), TimeFunction(name="vz", **kw)
    txx, tzz, txz = (TimeFunction(name=n, **kw) for n in ("txx", "tzz", "txz"))
    # load: p_i(t) = w_i s(t); s sampled at the stress levels t_n = n dt
    w = Function(name="w", dimensions=(x,), shape=(nx,), dtype=np.float64)
    i0 = int(round((src - xl) / h))
    w.data[:] = 0.0
    w.data[i0 - 1:i0 + 2] = [0.5 * load, load, 0.5 * load]
    s = Function(name="s", dimensions=(tt,), shape=(nt + 2,), dtype=np.float64)
    tn = np.arange(nt + 2) * dt
    arg = (np.pi * f0 * (tn - delay)) ** 2
    s.data[:] = (1 - 2 * arg) * np.exp(-arg)
    recs = []
    for k, rx in enumerate(p["receivers"]):
        r = Function(name=f"recv{k}", dimensions=(tt,), shape=(nt + 2,), dtype=np.float64)
        recs.append((int(round((rx - xl) / h)), r))
    b = dt / (rho * h)
    eqs = [
        Eq(vx.forward, vx + b * (txx[t, x + 1, z] - txx + txz[t, x, z + 1] - txz)),
        Eq(vz.forward, vz + b * (txz - txz[t, x - 1, z] + tzz - tzz[t, x, z - 1])),
    ]
    a = dt / h
    exx = vx.forward - vx.forward.subs(x, x - 1)                      # h dvx/dx
    ezz = vz.forward.subs(z, z + 1) - vz.forward                      # h dvz/dz
    eqs += [
        Eq(txx.forward, txx + a * ((lam + 2 * mu) * exx + lam * ezz)),
        Eq(tzz.forward, tzz + a * (lam * exx + (lam + 2 * mu) * ezz)),
        Eq(txz.forward, txz + a * mu * (vx.forward - vx.forward.subs(z, z - 1)
                                         + vz.forward.subs(x, x + 1) - vz.forward)),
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
             wall=t2 - t1, compile=t1 - t0, points=nx * (nz - 1), steps=nt, dt=dt)


if __name__ == "__main__":
    main()
