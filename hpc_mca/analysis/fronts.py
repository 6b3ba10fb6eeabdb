"""Wave fronts of a surface line load on a half-plane, from the analytic speeds (Lamb's problem).

A load on the top surface at x_s, peaking at t_0 (the Ricker or Gaussian delay), sends out:

* the P front, a half circle of radius c_p (t - t_0) around the source;
* the S front, a half circle of radius c_s (t - t_0);
* the head (von Schmidt) wave: the straight S front that the P wave grazing along the free
  surface sheds, from the surface point x_s ± c_p (t - t_0) to its tangent point on the S
  circle, at the angle acos(c_s / c_p) below the surface seen from the source;
* the Rayleigh wave on the surface at x_s ± c_R (t - t_0).

:func:`surface_sources` finds the loads of a job; :func:`draw_fronts` draws and labels the
fronts on a map (axes in a length unit of factor ``fac`` m).
"""
import math

import numpy as np

__all__ = ["surface_sources", "front_geometry", "draw_fronts"]


def surface_sources(job):
    """[(x_s m, y_s m, t_0 s, material), ...]: the traction loads on a segment of the top
    side with a pulse history (ricker or gaussian), at the segment's middle, t_0 its delay."""
    out = []
    x0, x1, y0, y1 = job.bounds
    for b in job.boundaries:
        if b.side != "top" or b.type != "traction":
            continue
        h = b.ty if b.ty is not None else b.tx
        if h is None or h.kind not in ("ricker", "gaussian"):
            continue
        if b.b - b.a > 0.5 * (x1 - x0):
            continue                                 # a distributed load: no point source
        xs = 0.5 * (b.a + b.b)
        block = next((bl for bl in job.blocks if bl.x0 <= xs <= bl.x1 and
                      abs(bl.y1 - y1) < 1e-9 * (y1 - y0)), job.blocks[0])
        out.append((xs, y1, float(h.param("delay")), job.material(block.material)))
    return out


def front_geometry(xs, ys, tau, cp, cs):
    """The fronts at ``tau`` = t - t_0 > 0 s: {"P": radius, "S": radius, "R": (x_left,
    x_right), "head": [((x0, y0), (x1, y1)) left and right]} (m)."""
    from hpc_mca.analysis.lamb import rayleigh_speed

    cr = rayleigh_speed(cp, cs)
    rs = cs * tau
    phi = math.acos(cs / cp)                       # tangent point seen from the source
    head = []
    for sgn in (-1.0, 1.0):
        head.append(((xs + sgn * cp * tau, ys),
                     (xs + sgn * rs * math.cos(phi), ys - rs * math.sin(phi))))
    return {"P": cp * tau, "S": rs, "R": (xs - cr * tau, xs + cr * tau), "head": head}


def draw_fronts(ax, job, t, fac=1.0, colour="k"):
    """Draw and label the fronts of every surface source of ``job`` at time ``t`` (s) on
    ``ax`` (axes in units of ``fac`` m). Returns the number of sources drawn."""
    n = 0
    for xs, ys, t0, mat in surface_sources(job):
        tau = t - t0
        if not tau > 0:
            continue
        g = front_geometry(xs, ys, tau, mat.cp, mat.cs)
        th = np.linspace(math.pi, 2 * math.pi, 181)
        kw = dict(color=colour, lw=0.9, ls="--", alpha=0.9, zorder=5)
        for key in ("P", "S"):
            r = g[key]
            ax.plot((xs + r * np.cos(th)) / fac, (ys + r * np.sin(th)) / fac, **kw)
            # label below the source, where the front is straight down
            ax.annotate(key, ((xs) / fac, (ys - r) / fac), xytext=(4, -2),
                        textcoords="offset points", fontsize=9, fontweight="bold",
                        color=colour, zorder=6, va="top")
        for (a, b) in g["head"]:
            ax.plot([a[0] / fac, b[0] / fac], [a[1] / fac, b[1] / fac], color=colour, lw=0.9,
                    ls=":", zorder=5)
        a, b = g["head"][1]
        ax.annotate("head", (0.5 * (a[0] + b[0]) / fac, 0.5 * (a[1] + b[1]) / fac),
                    xytext=(4, 0), textcoords="offset points", fontsize=8, color=colour,
                    zorder=6)
        for xr in g["R"]:
            ax.plot([xr / fac], [ys / fac], marker="v", ms=7, color=colour, zorder=6,
                    clip_on=False)
            ax.annotate("R", (xr / fac, ys / fac), xytext=(7, -4), textcoords="offset points",
                        ha="left", va="top", fontsize=9, fontweight="bold", color=colour,
                        zorder=6)
        ax.plot([xs / fac], [ys / fac], marker="*", ms=10, color="gold", mec="k", zorder=7,
                clip_on=False)
        n += 1
    return n
